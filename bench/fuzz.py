"""``planegeom fuzz``: every plane-only refiner on random, degenerate and hostile problems.

Counts what must never happen: a NaN or infinite pose, a matrix that is not a rotation, an exception,
and a problem whose result depends on its batch (each chunk is refined as one batch, then again in
the reverse order split into batches of random sizes, and a sample of its problems alone; every
result is compared byte for byte). Statuses are counted too. Problems come in families
(``FAMILIES``), drawn per problem from ``numpy.random.default_rng([seed, chunk])``:

* random: ``random_pairs`` with random knobs (0 to 20 matches, 0 to 100 % wrong, up to 20 deg / 0.5 m
  plane noise, any rotation, initial pose up to 90 deg / 3 m off);
* degenerate: normals of rank 1 and rank 2, one plane repeated, repeated matches, zero matches, one
  match, offsets of 10^3 to 10^8 m and of 10^-8 to 10^-3 m, rotations within 0.1 deg of 180 deg (and
  initial poses half a turn off);
* hostile: every match wrong, planes seen from behind in view 2 (normals reversed), and finite
  extremes: axis-aligned normals with signed zeros, offsets from 10^-6 to 10^6 m in one problem, an
  initial pose half a turn and 10^6 m off.

The vectorised analytic refiners of the core (``planegeom.refiners.analytic``) run on ``problems``
problems, the others (per-problem solvers, learned heads) on ``slow_problems``. The learned heads
take at most 50 matches; no family makes more.

A long run can keep a checkpoint (``run_fuzz(checkpoint=...)``, ``planegeom fuzz --checkpoint``): after
every chunk the counts so far and the run's settings are written to it atomically (JSON, never a
results record), and a run given an existing checkpoint continues after its last chunk, refusing one
written with other settings. Chunks depend only on (seed, chunk), so a resumed run counts exactly what
an uninterrupted one does (the per-refiner seconds aside).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.files import write_text
from planegeom.synth import RandomPairsConfig, random_pairs

from .memory import plane_only_refiners

__all__ = ["FAMILIES", "make_problems", "run_fuzz", "format_fuzz", "fuzz_headline", "is_fast"]


def _unit(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _problem(n1, d1, n2, d2, R0, t0, matches=None):
    m = np.stack([np.arange(len(d1))] * 2, axis=1) if matches is None else matches
    return pg.PairProblem(pg.PlaneSet(n1, d1), pg.PlaneSet(n2, d2), m, pg.Pose(R0, t0))


def _rotation(rng, angle_deg=None):
    angle = np.radians(rng.uniform(0, 180) if angle_deg is None else angle_deg)
    return Rotation.from_rotvec(_unit(rng, 1)[0] * angle).as_matrix()


def _exact(rng, n1, R, t, scale=1.0):
    """Offsets for view-1 normals n1 under (R, t), every view-2 offset at least 0.1 scale: (d1, n2, d2)."""
    n2 = n1 @ R.T
    d1 = scale * rng.uniform(0.5, 5.0, len(n1))
    d1 = np.maximum(d1, 0.1 * scale - n2 @ t)
    return d1, n2, d1 + n2 @ t


def _near(rng, R, t, deg=10.0, m=0.5):
    return _rotation(rng, rng.uniform(0, deg)) @ R, t + rng.normal(0, m, 3)


def _random(rng):
    cfg = RandomPairsConfig(num_planes=int(rng.integers(0, 21)), max_rotation_deg=float(rng.uniform(0, 180)),
                            translation_std_m=float(rng.uniform(0, 3)), normal_noise_deg=float(rng.choice([0, rng.uniform(0, 20)])),
                            offset_noise_m=float(rng.choice([0, rng.uniform(0, 0.5)])), outlier_ratio=float(rng.uniform(0, 1)),
                            init_rot_noise_deg=float(rng.uniform(0, 90)), init_trans_noise_m=float(rng.uniform(0, 3)))
    return random_pairs(1, cfg, seed=int(rng.integers(2**32))).problems()[0]


def _rank(rng, rank):
    M = int(rng.integers(1, 10))
    basis = _unit(rng, rank)
    coef = rng.standard_normal((M, rank)) if rank > 1 else rng.choice([-1.0, 1.0], (M, 1))
    n1 = coef @ basis
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    R, t = _rotation(rng), rng.normal(0, 1.5, 3)
    d1, n2, d2 = _exact(rng, n1, R, t)
    return _problem(n1, d1, n2, d2, *_near(rng, R, t))


def _repeated_plane(rng):
    R, t = _rotation(rng), rng.normal(0, 1.5, 3)
    n1 = np.repeat(_unit(rng, 1), int(rng.integers(2, 8)), axis=0)
    d1, n2, d2 = _exact(rng, n1, R, t)
    d1[:], d2[:] = d1[0], d2[0]
    return _problem(n1, d1, n2, d2, *_near(rng, R, t))


def _repeated_matches(rng):
    p = _random(rng)
    if p.num_matches == 0:
        return p
    idx = rng.integers(0, p.num_matches, int(rng.integers(p.num_matches, 2 * p.num_matches + 1)))
    return dataclasses.replace(p, matches=p.matches[idx][:50])


def _matches(count):
    def make(rng):
        p = _random(rng)
        while p.num_matches < count:
            p = _random(rng)
        return dataclasses.replace(p, matches=p.matches[:count])
    return make


def _scaled(lo, hi):
    def make(rng):
        scale = 10.0 ** rng.uniform(lo, hi)
        M = int(rng.integers(1, 12))
        R, t = _rotation(rng), scale * rng.normal(0, 1.5, 3)
        n1 = _unit(rng, M)
        d1, n2, d2 = _exact(rng, n1, R, t, scale)
        R0, t0 = _near(rng, R, t, 10.0, 0.3 * scale)
        return _problem(n1, d1, n2, d2, R0, t0)
    return make


def _half_turn(rng):
    M = int(rng.integers(0, 12))
    R, t = _rotation(rng, 180.0 - rng.uniform(0, 0.1)), rng.normal(0, 1.5, 3)
    n1 = _unit(rng, M)
    d1, n2, d2 = _exact(rng, n1, R, t)
    R0, t0 = (_rotation(rng, 180.0 - rng.uniform(0, 0.1)) @ R, t) if rng.random() < 0.5 else _near(rng, R, t)
    return _problem(n1, d1, n2, d2, R0, t0)


def _all_wrong(rng):
    M = int(rng.integers(1, 20))
    return _problem(_unit(rng, M), rng.uniform(0.5, 5, M), _unit(rng, M), rng.uniform(0.5, 5, M), _rotation(rng),
                    rng.normal(0, 2, 3))


def _behind(rng):
    p = _random(rng)
    return dataclasses.replace(p, planes2=pg.PlaneSet(-p.planes2.normals, p.planes2.offsets))


def _extremes(rng):
    M = int(rng.integers(1, 12))
    axes = np.eye(3)[rng.integers(0, 3, M)] * rng.choice([-1.0, 1.0], (M, 1))
    axes[axes == 0] = rng.choice([0.0, -0.0], int((axes == 0).sum()))
    n2 = np.eye(3)[rng.integers(0, 3, M)] * rng.choice([-1.0, 1.0], (M, 1))
    d1, d2 = 10.0 ** rng.uniform(-6, 6, M), 10.0 ** rng.uniform(-6, 6, M)
    R0 = np.diag([1.0, -1.0, -1.0])[rng.permutation(3)] if rng.random() < 0.5 else np.diag([1.0, -1.0, -1.0])
    if np.linalg.det(R0) < 0:
        R0 = -R0
    return _problem(axes, d1, n2, d2, R0, rng.choice([-1.0, 1.0], 3) * 1e6)


#: family -> (kind, generator of one PairProblem from a numpy Generator)
FAMILIES = {
    "random": ("random", _random),
    "rank-1 normals": ("degenerate", lambda rng: _rank(rng, 1)),
    "rank-2 normals": ("degenerate", lambda rng: _rank(rng, 2)),
    "repeated plane": ("degenerate", _repeated_plane),
    "repeated matches": ("degenerate", _repeated_matches),
    "zero matches": ("degenerate", _matches(0)),
    "one match": ("degenerate", _matches(1)),
    "huge offsets": ("degenerate", _scaled(3, 8)),
    "tiny offsets": ("degenerate", _scaled(-8, -3)),
    "near half turn": ("degenerate", _half_turn),
    "all wrong": ("hostile", _all_wrong),
    "seen from behind": ("hostile", _behind),
    "finite extremes": ("hostile", _extremes),
}


def make_problems(seed: int, chunk: int, size: int) -> list[tuple[str, pg.PairProblem]]:
    """``size`` (family, problem) pairs of chunk ``chunk``; half random, half the other families in turn."""
    rng = np.random.default_rng([seed, chunk])
    names = list(FAMILIES)
    out = []
    for i in range(size):
        name = "random" if rng.random() < 0.5 else names[1 + int(rng.integers(len(names) - 1))]
        out.append((name, FAMILIES[name][1](rng)))
    return out


def _bytes(r: pg.RefineResult):
    return r.pose.R.tobytes() + r.pose.t.tobytes() + r.status.encode()


def _is_rotation(R: np.ndarray) -> bool:
    return bool(np.abs(R.T @ R - np.eye(3)).max() <= 1e-6 and np.linalg.det(R) > 0)


class _Tally:
    """The counts of one refiner, filled chunk by chunk."""

    def __init__(self, name: str):
        self.refiner = pg.refiners.get(name)
        self.counts, self.statuses, self.exceptions = Counter(), Counter(), Counter()
        self.examples: dict = {}
        self.problems = 0
        self.seconds = 0.0

    def run(self, items, seed: int, chunk: int, single_every: int, recheck: bool = True) -> None:
        """Refine one chunk as a batch, again reversed in batches of random sizes (when ``recheck``), a sample
        alone; count."""
        start = time.perf_counter()
        refiner, batch = self.refiner, [p for _, p in items]
        where = lambda i: {"family": items[i][0], "seed": seed, "chunk": chunk, "index": i}
        try:
            results = refiner.refine_batch(batch)
        except Exception:  # find the problems that raise, one at a time
            results = []
            for i, p in enumerate(batch):
                try:
                    results.append(refiner.refine(p))
                except Exception as exc:
                    key = f"{type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''}"
                    self.exceptions[key] += 1
                    self.examples.setdefault(key, where(i))
                    results.append(None)
        rng = np.random.default_rng([seed, chunk, 1])
        ok = [i for i in range(len(batch))[::-1] if results[i] is not None] if recheck else []
        again, a = {}, 0
        while a < len(ok):
            part = ok[a:a + int(rng.integers(1, max(2, len(ok) // 4)))]
            again.update(zip(part, refiner.refine_batch([batch[i] for i in part])))
            a += len(part)
        for i, r in enumerate(results):
            if r is None:
                continue
            self.statuses[r.status] += 1
            if not (np.all(np.isfinite(r.pose.R)) and np.all(np.isfinite(r.pose.t))):
                self._count("nan", where(i))
            elif not _is_rotation(r.pose.R):
                self._count("non-rotation", where(i))
            mismatch = recheck and _bytes(again[i]) != _bytes(r)
            if i % single_every == 0:
                self.counts["compared alone"] += 1
                mismatch |= _bytes(refiner.refine(batch[i])) != _bytes(r)
            self.counts["compared"] += recheck or i % single_every == 0
            if mismatch:
                self._count("batch mismatch", where(i))
        self.problems += len(batch)
        self.seconds += time.perf_counter() - start

    def state(self) -> dict:
        """The tally as plain data (``restore`` reads it back)."""
        return {"counts": dict(self.counts), "statuses": dict(self.statuses), "exceptions": dict(self.exceptions),
                "examples": self.examples, "problems": self.problems, "seconds": self.seconds}

    def restore(self, state: dict) -> None:
        self.counts, self.statuses = Counter(state["counts"]), Counter(state["statuses"])
        self.exceptions, self.examples = Counter(state["exceptions"]), dict(state["examples"])
        self.problems, self.seconds = int(state["problems"]), float(state["seconds"])

    def _count(self, key, example):
        self.counts[key] += 1
        self.examples.setdefault(key, example)

    def report(self) -> dict:
        return {"problems": self.problems, "nan": self.counts["nan"], "non_rotation": self.counts["non-rotation"],
                "exceptions": sum(self.exceptions.values()), "exception_types": dict(self.exceptions),
                "batch_mismatch": self.counts["batch mismatch"], "compared": self.counts["compared"],
                "compared_alone": self.counts["compared alone"], "statuses": dict(sorted(self.statuses.items())),
                "examples": self.examples, "seconds": round(self.seconds, 1)}


def is_fast(name: str) -> bool:
    """A vectorised analytic refiner of the core (runs on the full ``problems`` count)."""
    return pg.refiners.refiner_class(name).__module__ == "planegeom.refiners.analytic"


def _read_checkpoint(path: Path, settings: dict) -> dict | None:
    """The checkpoint at ``path`` when it exists (ValueError when it is not one or has other settings)."""
    if not path.exists():
        return None
    try:
        state = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"checkpoint: {path} is not a fuzz checkpoint ({exc})") from None
    if not isinstance(state, dict) or state.get("kind") != "planegeom fuzz checkpoint":
        raise ValueError(f"checkpoint: {path} is not a fuzz checkpoint")
    if state.get("settings") != settings:
        raise ValueError(f"checkpoint: {path} was written by a run with other settings ({state.get('settings')}); "
                         f"give another path or the same settings ({settings})")
    return state


def run_fuzz(problems: int, slow_problems: int | None = None, refiners=None, seed: int = 0, chunk_size: int = 512,
             single_every: int = 64, recheck_every: int = 1, progress: bool = True, checkpoint=None) -> dict:
    """{"problems", "slow_problems", "seed", "families", "refiners": {name: counts}}: the chunks are drawn
    once and every refiner still short of its count refines each; every ``recheck_every``-th chunk is
    refined again in other batches (all of them by default), every ``single_every``-th problem alone.
    ``checkpoint``: a path to keep the progress at and continue from (module docstring)."""
    slow_problems = min(problems, 10_000) if slow_problems is None else slow_problems
    names = list(refiners) if refiners else plane_only_refiners()
    target = {name: problems if is_fast(name) else slow_problems for name in names}
    tallies = {name: _Tally(name) for name in names}
    done, chunk = 0, 0
    settings = {"problems": problems, "slow_problems": slow_problems, "refiners": names, "seed": seed,
                "chunk_size": chunk_size, "single_every": single_every, "recheck_every": recheck_every}
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        state = _read_checkpoint(checkpoint, settings)
        if state is not None:
            done, chunk = int(state["done"]), int(state["chunk"])
            for name, tally in tallies.items():
                tally.restore(state["tallies"][name])
    while done < max(target.values()):
        size = min(chunk_size, max(target.values()) - done)
        items = make_problems(seed, chunk, size)
        for name, tally in tallies.items():
            if tally.problems < target[name]:
                tally.run(items[:target[name] - tally.problems], seed, chunk, single_every, chunk % recheck_every == 0)
        done += size
        chunk += 1
        if checkpoint is not None:
            write_text(checkpoint, json.dumps({"kind": "planegeom fuzz checkpoint", "settings": settings, "done": done,
                                               "chunk": chunk, "tallies": {n: t.state() for n, t in tallies.items()}}),
                       name="checkpoint")
        if progress:
            print(f"\rfuzz: {done:,} of {max(target.values()):,} problems", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    return {"problems": problems, "slow_problems": slow_problems, "seed": seed, "chunk_size": chunk_size,
            "single_every": single_every, "recheck_every": recheck_every, "families": {k: v[0] for k, v in FAMILIES.items()},
            "refiners": {name: tally.report() for name, tally in tallies.items()}}


def format_fuzz(report: dict) -> str:
    rows = report["refiners"]
    width = max([len("refiner")] + [len(n) for n in rows])
    head = (f"{'refiner'.ljust(width)} | {'problems':>9} | {'NaN':>4} | {'non-rot':>7} | {'exceptions':>10} | "
            f"{'batch-dependent':>15} | {'of compared':>11} | statuses")
    lines = [f"planegeom fuzz: seed {report['seed']}; families: " + ", ".join(f"{k} ({v})" for k, v in report["families"].items()),
             head, "-" * len(head)]
    for name, r in rows.items():
        statuses = ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
        lines.append(f"{name.ljust(width)} | {r['problems']:>9,} | {r['nan']:>4} | {r['non_rotation']:>7} | "
                     f"{r['exceptions']:>10} | {r['batch_mismatch']:>15} | {r['compared']:>11,} | {statuses}")
    for name, r in rows.items():
        for key, n in r["exception_types"].items():
            lines.append(f"  {name}: {n} x {key} (first: {r['examples'][key]})")
        for key in ("nan", "non-rotation", "batch mismatch"):
            if key in r["examples"]:
                lines.append(f"  {name}: {key}, first at {r['examples'][key]}")
    return "\n".join(lines)


def fuzz_headline(report: dict) -> dict[str, str]:
    rows = report["refiners"].values()
    total = {k: sum(r[k] for r in rows) for k in ("nan", "non_rotation", "exceptions", "batch_mismatch")}
    return {"refiners": str(len(report["refiners"])),
            "problems": f"{report['problems']:,} fast, {report['slow_problems']:,} others",
            "NaN / non-rotation / exceptions / batch mismatches": "{nan} / {non_rotation} / {exceptions} / {batch_mismatch}".format(**total)}
