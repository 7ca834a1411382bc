"""Throughput of the synthetic benchmark: test-set generation on one core and training streams.

Targets of the synthetic-scenes issue: 1000 test pairs (low-resolution masks) in at most 60 s on one
core, i.e. >= 16.7 pairs/s, and training streams (no RGB) at >= 500 pairs/s. The test set is timed
in a process pinned to one CPU; each training stream (oracle ``mp3d-train`` and ``mp3d-realistic-train``
with the Sinkhorn matcher, by default) is timed serially (pinned) and with ``workers`` processes
(``planegeom.synthetic.stream(..., workers=N)``), after a warm-up that imports and starts everything.
"""

from __future__ import annotations

import os
import time

from planegeom.synthetic import generate, stream

from .core_throughput import _pin_one_core

__all__ = ["TARGETS", "run_synthetic_throughput", "format_synthetic_report"]

TARGETS = {"test set, one core (pairs/s)": 1000 / 60, "training stream (pairs/s)": 500}


def _stream_rate(preset: str, pairs: int, workers: int, seed: int) -> float:
    s = stream(preset, seed, workers=workers)
    for _ in range(min(pairs // 10, 16 * workers)):  # warm-up: start the workers, fill the window
        next(s)
    start = time.perf_counter()
    for _ in range(pairs):
        next(s)
    rate = pairs / (time.perf_counter() - start)
    s.close()
    return rate


def run_synthetic_throughput(*, test_preset: str = "mp3d-like", test_pairs: int = 200,
                             train_presets: tuple[str, ...] = ("mp3d-train", "mp3d-realistic-train"),
                             train_pairs: int = 1000, workers: int = 2, seed: int = 0) -> dict:
    """Measure and return {measure: pairs per second} (plus the pinning and CPU count)."""
    report = {"cpus": os.cpu_count()}
    # Parallel streams first, before this process pins itself (its workers inherit the affinity).
    if workers > 1:
        for preset in train_presets:
            report[f"{preset} stream, {workers} workers (pairs/s)"] = _stream_rate(preset, train_pairs, workers, seed)
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    report["pinning"] = _pin_one_core()
    try:
        generate(test_preset, 5, seed + 1)  # warm-up
        start = time.perf_counter()
        generate(test_preset, test_pairs, seed)
        report["test set, one core (pairs/s)"] = test_pairs / (time.perf_counter() - start)
        for preset in train_presets:
            report[f"{preset} stream, one core (pairs/s)"] = _stream_rate(preset, train_pairs, 1, seed)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
    return report


def format_synthetic_report(report: dict) -> str:
    lines = [f"synthetic benchmark throughput ({report['cpus']} CPUs; serial runs {report['pinning']})"]
    for key, value in report.items():
        if key in ("cpus", "pinning"):
            continue
        target = TARGETS.get(key) or (TARGETS["training stream (pairs/s)"] if " stream, " in key else None)
        lines.append(f"  {key:<50} {value:9.1f}" + (f"   target >= {target:.1f}" if target else ""))
    return "\n".join(lines)
