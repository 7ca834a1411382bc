"""Micro-benchmark of the core: pairs per second on batches of random pairs, on one core.

Stages, each timed over ``repeats`` rounds on the same batch (median and best reported; ``pairs`` problems of
``planes`` correspondences, 40 % of them wrong, 3 deg / 5 cm plane noise):

* the public functions one by one: ``warp_planes``, ``one_plane_hypothesis`` (M per pair),
  ``plane_costs`` (M + 1 hypotheses x M correspondences), the soft-inlier scores, each ``fuse_*``;
* the one-plane pipeline per fusion rule: ``warp_planes`` plus the ``oneplane_ransac`` driver
  (hypotheses + costs + scores + fusion in one call), and the same steps as chained public calls;
* the closed form: ``relpose_rotation_from_normals`` + ``relpose_translation_from_offsets``.

The process is pinned to one CPU (``os.sched_setaffinity``) and BLAS pools are limited to one
thread where threadpool controls exist, so the numbers are single-core.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

import planegeom as pg
import planegeom.synth

__all__ = ["run_core_throughput", "format_report", "headline", "TARGETS"]

#: Targets of the foundation issue, pairs per second on one core.
TARGETS = {"oneplane pipeline (each fusion)": 200_000, "closed form (rotation + translation)": 100_000}


def _pin_one_core() -> str:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return "not pinned (sched_setaffinity unavailable)"


def _malloc_settings() -> str:
    # glibc returns freed memory at the top of the heap to the system, so numpy's large temporaries are
    # page-faulted in again on every call; raising these thresholds avoids that (reported, never set here).
    names = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")
    found = [f"{k}={os.environ[k]}" for k in names if k in os.environ]
    return ", ".join(found) if found else "glibc defaults"


def _times(stages: dict, repeats: int) -> dict:
    """(median, best) wall time of each stage over ``repeats`` rounds after one warm-up round.

    Rounds visit every stage in turn, so a slow phase of a shared machine hits all stages alike
    instead of whichever stage happened to run then.
    """
    for fn in stages.values():
        fn()
    times = {name: [] for name in stages}
    for _ in range(repeats):
        for name, fn in stages.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: (float(np.median(t)), float(np.min(t))) for name, t in times.items()}


def run_core_throughput(pairs: int = 10_000, planes: int = 8, repeats: int = 7, seed: int = 0) -> dict:
    """Run the micro-benchmark; returns a JSON-ready report with seconds and pairs/s per stage."""
    pinned = _pin_one_core()
    P = pg.synth.random_pairs(pairs, pg.synth.RandomPairsConfig(num_planes=planes, outlier_ratio=0.4, normal_noise_deg=3.0,
                                                    offset_noise_m=0.05), seed=seed)
    R0, t0, n1, d1, n2, d2 = P.R0, P.t0, P.n1, P.d1, P.n2, P.d2
    scorer = pg.SoftInlierScorer()

    hyp_R, hyp_t = pg.one_plane_hypothesis(R0[:, None], t0[:, None], n1, d1, n2, d2)
    all_R = np.concatenate([R0[:, None], hyp_R], axis=1)
    all_t = np.concatenate([t0[:, None], hyp_t], axis=1)
    cost_r, cost_t = pg.plane_costs(all_R, all_t, n1, d1, n2, d2)
    valid_h, valid_c = np.ones(all_t.shape[:2], bool), np.ones(n1.shape[:2], bool)
    score_r, score_t = scorer(cost_r, cost_t, valid_h, valid_c)

    fusions = {
        "avg": lambda R, t, cr, ct, sr, st: pg.fuse_avg(R, t),
        "min-cost": lambda R, t, cr, ct, sr, st: pg.fuse_min_cost(R, t, cr, ct),
        "max-score": lambda R, t, cr, ct, sr, st: pg.fuse_max_score(R, t, sr, st),
        "soft": lambda R, t, cr, ct, sr, st: pg.fuse_soft(R, t, sr, st),
    }

    def chained(fusion):
        def run():
            pg.warp_planes(n1, d1, R0, t0)
            hR, ht = pg.one_plane_hypothesis(R0[:, None], t0[:, None], n1, d1, n2, d2)
            R = np.concatenate([R0[:, None], hR], axis=1)
            t = np.concatenate([t0[:, None], ht], axis=1)
            cr, ct = pg.plane_costs(R, t, n1, d1, n2, d2)
            sr, st = scorer(cr, ct, valid_h, valid_c) if fusion in ("max-score", "soft") else (None, None)
            fusions[fusion](R, t, cr, ct, sr, st)
        return run

    stages = {
        "warp_planes": lambda: pg.warp_planes(n1, d1, R0, t0),
        "one_plane_hypothesis (M per pair)": lambda: pg.one_plane_hypothesis(R0[:, None], t0[:, None], n1, d1, n2, d2),
        "plane_costs (M+1 x M)": lambda: pg.plane_costs(all_R, all_t, n1, d1, n2, d2),
        "SoftInlierScorer": lambda: scorer(cost_r, cost_t, valid_h, valid_c),
    }
    for name, fuse in fusions.items():
        stages[f"fuse {name}"] = (lambda f=fuse: f(all_R, all_t, cost_r, cost_t, score_r, score_t))
    for name in fusions:
        stages[f"pipeline {name} (chained public calls)"] = chained(name)
    for name in fusions:
        opts = pg.OnePlaneOptions(fusion=name)
        stages[f"pipeline {name} (warp_planes + oneplane_ransac)"] = (
            lambda o=opts: (pg.warp_planes(n1, d1, R0, t0), pg.oneplane_ransac(R0, t0, n1, d1, n2, d2, options=o)))
    stages["closed form (rotation + translation)"] = lambda: (
        pg.relpose_rotation_from_normals(n1, n2, R0=R0), pg.relpose_translation_from_offsets(n2, d1, d2, t0=t0))
    stages["relpose_closed_form"] = lambda: pg.relpose_closed_form(n1, d1, n2, d2, R0=R0, t0=t0)

    results = {}
    for name, (median, best) in _times(stages, repeats).items():
        results[name] = {"seconds": median, "pairs_per_s": pairs / median, "best_seconds": best,
                         "best_pairs_per_s": pairs / best}
    return {
        "pairs": pairs, "planes": planes, "repeats": repeats, "seed": seed,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "cpu": platform.processor() or platform.machine(),
                    "cores": pinned, "malloc": _malloc_settings()},
        "stages": results,
        "targets": TARGETS,
    }


def _slowest(stages: dict, kind: str) -> float:
    return min(r["pairs_per_s"] for k, r in stages.items() if k.startswith("pipeline") and kind in k)


def headline(report: dict) -> dict[str, str]:
    """The results-record headline: the slowest one-plane pipeline and the closed form, pairs/s on one core."""
    stages = report["stages"]
    return {"slowest one-plane pipeline": f"{_slowest(stages, 'oneplane_ransac'):,.0f} pairs/s",
            "closed form": f"{stages['closed form (rotation + translation)']['pairs_per_s']:,.0f} pairs/s"}


def format_report(report: dict) -> str:
    stages = report["stages"]
    width = max(len(k) for k in stages)
    lines = [f"planegeom core throughput: {report['pairs']} pairs x {report['planes']} correspondences, "
             f"median of {report['repeats']} interleaved rounds, {report['machine']['cores']}, allocator: {report['machine']['malloc']}",
             f"{'stage'.ljust(width)} | {'ms/batch':>9} | {'pairs/s':>11} | {'best pairs/s':>12}", "-" * (width + 41)]
    for name, r in stages.items():
        lines.append(f"{name.ljust(width)} | {1e3 * r['seconds']:9.2f} | {r['pairs_per_s']:11,.0f} | "
                     f"{r['best_pairs_per_s']:12,.0f}")
    lines.append("-" * (width + 41))
    pipeline, chained = _slowest(stages, "oneplane_ransac"), _slowest(stages, "chained")
    closed = stages["closed form (rotation + translation)"]["pairs_per_s"]
    for label, value, target in (("slowest one-plane pipeline (warp_planes + oneplane_ransac)", pipeline,
                                  TARGETS["oneplane pipeline (each fusion)"]),
                                 ("slowest one-plane pipeline as chained public calls", chained,
                                  TARGETS["oneplane pipeline (each fusion)"]),
                                 ("closed form (rotation + translation)", closed,
                                  TARGETS["closed form (rotation + translation)"])):
        verdict = "meets" if value >= target else "MISSES"
        lines.append(f"{label}: {value:,.0f} pairs/s (median), {verdict} the target of {target:,} "
                     f"({value / target:.2f}x)")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_report(run_core_throughput()))
