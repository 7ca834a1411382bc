"""Every registered refiner side by side on a synthetic benchmark set, in the paper's table layout.

The set is generated from a preset (``planegeom.synth``; by default the first 100 pairs of
``mp3d-like`` with 640 x 480 images, so that pixel-based refiners run too) or read from a file
written by ``planegeom generate``. Each refiner that the problems can serve runs on every pair;
refiners marked ``slow`` (the SparsePlanes replicas, seconds per pair) run on the first
``slow_pairs`` pairs only, and the table says how many pairs each row has. Time per pair: refiners
that vectorise over pairs (no extra requirements, not slow) run one ``refine_batch`` over the whole
set and every pair gets the batch time divided by the number of pairs; the others run pair by pair
and the column is the median of their per-pair wall times. Then ``nume-ref-1`` and
``sparseplanes-exact`` are compared on the same pairs (speed ratio of their median times, accuracy).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

import planegeom as pg
import planegeom.synth

from .options import build_options
from .paper import SECTIONS, paper_pose_rows

__all__ = ["CompareConfig", "MethodRun", "Case", "RANDOM_PROBLEMS", "run_compare", "format_compare",
           "compare_headline", "compare_report", "render_extra_missing", "run_method"]


@dataclass(frozen=True)
class CompareConfig:
    """What ``planegeom compare`` runs: ``pairs`` pairs of ``preset`` from ``seed`` (images when ``rgb``;
    "random": random plane pairs, ``RANDOM_PROBLEMS``), or of the file ``data`` (a synthetic set, a
    ``planegeom-observations/1`` file or a SparsePlanes / PlaneFormers JSON; ``bench.pair_files``);
    ``slow_pairs`` pairs for slow refiners; ``methods`` (None: all registered)."""

    preset: str = "mp3d-like"
    pairs: int = 100
    seed: int = 0
    rgb: bool = True
    slow_pairs: int = 5
    methods: tuple[str, ...] | None = None
    data: str | None = None
    workers: int = 1


@dataclass(frozen=True)
class MethodRun:
    """One refiner's results: summary over ``pairs`` pairs (None when skipped), per-pair errors and
    times, statuses, ``note`` (why it was skipped or restricted) and, when asked for, the results."""

    name: str
    summary: pg.PoseSummary | None
    rot_err_deg: np.ndarray
    trans_err_m: np.ndarray
    seconds: np.ndarray
    statuses: dict
    note: str = ""
    results: list | None = None

    @property
    def pairs(self) -> int:
        return int(self.rot_err_deg.size)

    @property
    def median_ms(self) -> float:
        return float(1e3 * np.median(self.seconds)) if self.seconds.size else float("nan")


#: ``planegeom compare --preset random``: random plane pairs (no rendering; ``planegeom.synth.random_pairs``),
#: 6 correspondences, 3 deg / 5 cm plane noise, 20 % of the matches wrong, an initial pose off by about
#: 10 deg / 0.5 m.
RANDOM_PROBLEMS = pg.synth.RandomPairsConfig(num_planes=6, normal_noise_deg=3.0, offset_noise_m=0.05, outlier_ratio=0.2)


@dataclass(frozen=True, eq=False)
class Case:
    """One pair of a comparison: the problem a refiner sees, the ground-truth pose, and a note on how
    the problem was made (printed under the table) when it came from a plane-observation file."""

    problem: pg.PairProblem
    pose: pg.Pose
    note: str = ""


def render_extra_missing() -> str | None:
    """The package of the ``render`` extra (Open3D, numba) that cannot be imported here, or None (imports
    them: generating the scenes needs them anyway)."""
    import importlib

    for name in ("open3d", "numba"):
        try:
            importlib.import_module(name)
        except ImportError:   # not installed, or (Open3D) a system library it needs is missing
            return name
    return None


def _items(config: CompareConfig):
    """(cases, family) of the set the config names."""
    if config.data:
        from .pair_files import load_cases

        return load_cases(config.data, config.pairs)
    if config.preset == "random":
        P = pg.synth.random_pairs(config.pairs, RANDOM_PROBLEMS, seed=config.seed)
        return [Case(p, pg.Pose(R, t)) for p, R, t in zip(P.problems(), P.R_gt, P.t_gt)], None
    missing = render_extra_missing()
    if missing:
        raise ValueError(f"preset: the synthetic scenes of {config.preset!r} need {missing!r}: pip install "
                         "'planegeom[render]' (or run on random plane pairs: --preset random)")
    from planegeom.synth import generate, get_preset

    preset = get_preset(config.preset).replace(rgb=config.rgb)
    items = generate(preset, config.pairs, config.seed, workers=config.workers)
    return [Case(it.problem, it.gt.pose) for it in items], preset.family


def run_method(name: str, items, *, slow_pairs: int = 5, options=(), keep_results: bool = False) -> MethodRun:
    """Run the refiner ``name`` (with ``options``, (dotted key, value) overrides) on ``items`` (``Case``s); a refiner the problems
    cannot serve, or that is unavailable here, is skipped with the reason in ``note``; a slow replica
    runs on the first ``slow_pairs``. ``keep_results``: the ``RefineResult``s go into ``results``."""
    cls = pg.refiners.refiner_class(name)
    missing = sorted({m for it in items for m in cls.missing(it.problem)})
    empty = np.zeros(0)
    if missing:
        return MethodRun(name, None, empty, empty, empty, {}, f"skipped: the problems have no {', '.join(missing)}")
    reason = cls.unavailable()
    if reason:  # e.g. a learned refiner without trained weights
        return MethodRun(name, None, empty, empty, empty, {}, f"unavailable: {reason}")
    refiner = cls(build_options(cls.Options, options))
    serve = getattr(refiner, "unavailable_for", None)  # learned refiners: weights per dataset family
    reasons = [serve(f) for f in sorted({it.problem.template_set for it in items})] if serve else []
    if any(reasons):
        return MethodRun(name, None, empty, empty, empty, {}, f"unavailable: {next(r for r in reasons if r)}")
    note = ""
    if cls.slow and slow_pairs < len(items):
        items = items[:slow_pairs]
        note = f"slow replica: first {len(items)} pairs"
    problems = [it.problem for it in items]
    if cls.requires or cls.slow:
        results = [refiner.refine_batch([p])[0] for p in problems]
    else:
        results = refiner.refine_batch(problems)
    R = np.stack([r.pose.R for r in results])
    t = np.stack([r.pose.t for r in results])
    R_gt = np.stack([it.pose.R for it in items])
    t_gt = np.stack([it.pose.t for it in items])
    rot, trans = pg.rotation_error_deg(R, R_gt), pg.translation_error_m(t, t_gt)
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    return MethodRun(name, pg.pose_summary(rot, trans), rot, trans, np.array([r.wall_time_s for r in results]),
                     statuses, note, results if keep_results else None)


def run_compare(config: CompareConfig = CompareConfig(), *, progress: bool = False):
    """Generate (or load) the set and run every refiner; returns (items, runs, set seconds, family). Every
    refiner name is checked before the set is made; ``progress`` shows a bar on stderr."""
    from tqdm import tqdm

    names = list(config.methods) if config.methods else sorted(pg.refiners.names(), key=lambda n: (n != "initial", n))
    for name in names:
        pg.refiners.refiner_class(name)   # ValueError naming the known refiners, before anything runs
    start = time.perf_counter()
    items, family = _items(config)
    set_seconds = time.perf_counter() - start
    runs = []
    with tqdm(names, desc="compare", unit="refiner", disable=not progress, file=sys.stderr, leave=False) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            runs.append(run_method(name, items, slow_pairs=config.slow_pairs))
    return items, runs, set_seconds, family


def _side_by_side(runs: dict) -> str | None:
    fast, exact = runs.get("nume-ref-1"), runs.get("sparseplanes-exact")
    if fast is None or exact is None or exact.summary is None or fast.summary is None:
        return None
    n = exact.pairs
    f_ms = 1e3 * np.median(fast.seconds[:n])
    e_ms = exact.median_ms
    return (f"nume-ref-1 vs sparseplanes-exact on the same {n} pairs: median {f_ms:.1f} ms vs {e_ms:.1f} ms per pair "
            f"({e_ms / f_ms:.0f}x faster); rotation median {np.median(fast.rot_err_deg[:n]):.2f} vs "
            f"{np.median(exact.rot_err_deg):.2f} deg, mean {np.mean(fast.rot_err_deg[:n]):.2f} vs "
            f"{np.mean(exact.rot_err_deg):.2f} deg; translation median {np.median(fast.trans_err_m[:n]):.3f} vs "
            f"{np.median(exact.trans_err_m):.3f} m, mean {np.mean(fast.trans_err_m[:n]):.3f} vs "
            f"{np.mean(exact.trans_err_m):.3f} m")


def compare_headline(config: CompareConfig, items, runs) -> dict[str, str]:
    """The results-record headline: the set, the initial pose, and the best translation and rotation medians."""
    done = [r for r in runs if r.summary is not None]
    out = {"pairs": str(len(items))}
    if not done:
        return out
    init = next((r for r in done if r.name == "initial"), None)
    if init is not None:
        out["initial"] = f"{init.summary.trans_median_m:.2f} m / {init.summary.rot_median_deg:.2f} deg"
    bt = min(done, key=lambda r: r.summary.trans_median_m)
    br = min(done, key=lambda r: r.summary.rot_median_deg)
    out["best translation median"] = f"{bt.summary.trans_median_m:.2f} m ({bt.name})"
    out["best rotation median"] = f"{br.summary.rot_median_deg:.2f} deg ({br.name})"
    return out


def compare_report(config: CompareConfig, runs) -> dict:
    """The full report of a comparison: the config and, per refiner, its summary, note, statuses and
    per-pair errors."""
    import dataclasses

    return {"config": dataclasses.asdict(config),
            "methods": {r.name: {"summary": None if r.summary is None else dataclasses.asdict(r.summary),
                                 "note": r.note, "statuses": r.statuses, "median_ms": r.median_ms,
                                 "rot_err_deg": r.rot_err_deg.tolist(), "trans_err_m": r.trans_err_m.tolist()}
                        for r in runs}}


def format_compare(config: CompareConfig, items, runs, set_seconds: float, family: str | None = None) -> str:
    if config.data:
        source = config.data
    elif config.preset == "random":
        source = f"random plane pairs (seed {config.seed})"
    else:
        source = f"{config.preset} (seed {config.seed}{', with images' if config.rgb else ''})"
    title = (f"planegeom {pg.__version__}: {len(items)} pairs of {source}, set ready in {set_seconds:.1f} s; "
             f"errors against the ground-truth cam2_from_cam1")
    done = [r for r in runs if r.summary is not None]
    rows = [(r.name, r.summary) for r in done]
    ms = {r.name: f"{r.median_ms:.2f}" for r in done}
    pairs = {r.name: str(r.pairs) for r in done}
    lines = [pg.format_pose_table(rows, title=title, extra_columns={"ms/pair": ms, "pairs": pairs})]
    for note in sorted({getattr(it, "note", "") for it in items} - {""}):
        lines.append(f"  data: {note}")
    for r in runs:
        if r.note:
            lines.append(f"  {r.name}: {r.note}")
    odd = {r.name: {k: v for k, v in r.statuses.items() if k != "ok"} for r in done}
    odd = {k: v for k, v in odd.items() if v}
    if odd:
        lines.append("  statuses other than ok: " + "; ".join(f"{k} {v}" for k, v in odd.items()))
    line = _side_by_side({r.name: r for r in runs})
    if line:
        lines.append("  " + line)
    if family is not None:
        lines.append(pg.format_pose_table(paper_pose_rows("cam_pose", family),
                                          title=f"For reference, the paper's {SECTIONS[family]} rows (real data, tab:cam_pose):"))
    return "\n".join(lines)
