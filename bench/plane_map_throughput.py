"""Throughput of the posterior refiners on one core: pairs per second of ``refine_batch`` (``planegeom mapbench``).

The problems are either ``pairs`` random pairs of ``planes`` correspondences (40 % wrong, 3° / 5 cm
plane noise, ``planegeom.synth.random_pairs``) or the pairs of a set file (``planegeom generate`` or the
accuracy benchmark's cache). Each refiner runs ``repeats`` timed rounds after a warm-up, rounds
interleaved across refiners; the report gives the median and best wall time and the median CPU time
of the process (``time.process_time``; on a shared machine the CPU time is the steadier of the two).
The process is pinned to one CPU and BLAS to one thread. Target: 2,000 pairs/s (wall, median).
"""

from __future__ import annotations

import platform
import time

import numpy as np

import planegeom as pg

from .core_throughput import _pin_one_core

__all__ = ["run_plane_map_throughput", "format_plane_map_report", "TARGET_PAIRS_PER_S", "REFINERS"]

TARGET_PAIRS_PER_S = 2000
REFINERS = ("plane-map", "plane-map-upright")


def _problems(pairs: int, planes: int, seed: int, data: str | None):
    if data:
        from planegeom.synth import load_dataset

        return [it.problem for it in list(load_dataset(data))[:pairs]], f"the first {pairs} pairs of {data}"
    import planegeom.synth

    P = planegeom.synth.random_pairs(pairs, planegeom.synth.RandomPairsConfig(
        num_planes=planes, outlier_ratio=0.4, normal_noise_deg=3.0, offset_noise_m=0.05), seed=seed)
    return P.problems(), f"{pairs} random pairs x {planes} correspondences (40 % wrong), seed {seed}"


def run_plane_map_throughput(pairs: int = 2000, planes: int = 8, repeats: int = 5, seed: int = 0,
                             data: str | None = None, refiners=REFINERS, nlopt_pairs: int = 0) -> dict:
    """Time ``refine_batch`` of each refiner on the same problems, and with ``nlopt_pairs`` the per-pair nlopt
    minimisation of the same objective on that many of them (``bench.plane_map_nlopt``); returns a JSON-ready
    report."""
    pg.validate.integer(nlopt_pairs, "nlopt_pairs", minimum=0)
    pinned = _pin_one_core()
    problems, source = _problems(pairs, planes, seed, data)
    n = len(problems)
    if n == 0:
        raise ValueError("data: the set has no pairs")
    built = {name: pg.refiners.get(name) for name in refiners}
    for r in built.values():
        r.refine_batch(problems)                                  # warm-up
    wall = {name: [] for name in built}
    cpu = {name: [] for name in built}
    for _ in range(repeats):
        for name, r in built.items():
            w0, c0 = time.perf_counter(), time.process_time()
            r.refine_batch(problems)
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
    matches = np.array([p.num_matches for p in problems])
    stages = {}
    for name in built:
        w, c = np.array(wall[name]), np.array(cpu[name])
        stages[name] = {"wall_s": wall[name], "cpu_s": cpu[name], "pairs_per_s": n / float(np.median(w)),
                        "best_pairs_per_s": n / float(w.min()), "cpu_pairs_per_s": n / float(np.median(c))}
    nlopt = None
    if nlopt_pairs:
        from .plane_map_nlopt import run_nlopt_comparison

        nlopt = run_nlopt_comparison(problems[:nlopt_pairs])
    return {"source": source, "pairs": n, "matches_mean": float(matches.mean()), "repeats": repeats, "nlopt": nlopt,
            "machine": {"python": platform.python_version(), "numpy": np.__version__,
                        "cpu": platform.processor() or platform.machine(), "cores": pinned},
            "refiners": stages, "target_pairs_per_s": TARGET_PAIRS_PER_S}


def format_plane_map_report(report: dict) -> str:
    lines = [f"posterior refiners on {report['source']} ({report['matches_mean']:.1f} matches per pair on average), "
             f"median of {report['repeats']} interleaved rounds, {report['machine']['cores']}",
             f"{'refiner':<20} | {'pairs/s (wall)':>14} | {'best':>8} | {'pairs/s (CPU)':>13} | target {report['target_pairs_per_s']:,}"]
    for name, r in report["refiners"].items():
        verdict = "meets" if r["pairs_per_s"] >= report["target_pairs_per_s"] else "MISSES"
        lines.append(f"{name:<20} | {r['pairs_per_s']:14,.0f} | {r['best_pairs_per_s']:8,.0f} | "
                     f"{r['cpu_pairs_per_s']:13,.0f} | {verdict}")
    nl = report.get("nlopt")
    if nl:
        gap = nl["nlopt_F_minus_plane_map_F"]
        lines.append(f"nlopt LD_LBFGS pair by pair, same objective and gradient, one start at plane-map's level, on "
                     f"{nl['pairs']} of the pairs: {nl['nlopt_pairs_per_s']:,.0f} pairs/s (plane-map on the same pairs: "
                     f"{nl['plane_map_pairs_per_s']:,.0f}), {nl['nlopt_evaluations_median']:.0f} evaluations (median); "
                     f"F minus plane-map's: median {gap['median']:.2g}, 90 % {gap['q90']:.3g}, worse by > 1 on "
                     f"{100 * gap['share_worse_by_1']:.0f} %")
    return "\n".join(lines)
