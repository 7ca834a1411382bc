"""Throughput of the synthetic benchmark: test-set generation on one core and training streams.

Targets of the synthetic-scenes issue: 1000 test pairs (low-resolution masks) in at most 60 s on one
core, i.e. >= 16.7 pairs/s, and training streams (no RGB) at >= 500 pairs/s, a stream using the
machine's CPUs (``workers``, by default 2, one per CPU of the reference machine). The test set is timed
in a process pinned to one CPU; each training stream (by default all four: ``mp3d-train`` and
``scannet-train`` with oracle matching, ``mp3d-realistic-train`` and ``scannet-realistic-train`` with the
Sinkhorn matcher, the ones ``planegeom train`` reads) is timed serially (pinned) and with ``workers`` processes
(``planegeom.synth.stream(..., workers=N)``), after a warm-up that imports and starts everything;
beside a parallel stream's rate go its CPU time per pair and how busy its least busy worker was, which
tell a slow host (more CPU time per pair) from a waiting worker.
``run_stage_times`` splits one preset's time per pair into its stages (the room, ray casting, screening,
ground truth, the rest of the camera-pair search, the observation models), in a pinned process.
"""

from __future__ import annotations

import collections
import contextlib
import os
import time

from planegeom.synth import generate, stream

from .core_throughput import _pin_one_core

__all__ = ["TARGETS", "TRAINING_STREAMS", "run_synthetic_throughput", "format_synthetic_report", "synthetic_headline",
           "run_stage_times", "format_stage_times"]

TARGETS = {"test set, one core (pairs/s)": 1000 / 60, "training stream (pairs/s)": 500}
TRAINING_STREAMS = ("mp3d-train", "mp3d-realistic-train", "scannet-train", "scannet-realistic-train")


def _cpu_seconds(pid: int) -> float | None:
    """User plus system CPU seconds that process ``pid`` has used so far (Linux ``/proc``), or None
    where that cannot be read."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _stream_rate(preset: str, pairs: int, workers: int, seed: int) -> tuple[float, dict]:
    """(pairs per second, diagnostics) of ``pairs`` pairs of the stream after its warm-up. With
    workers (on Linux), the diagnostics are the CPU time the stream cost per pair (its workers and this
    process) and the share of the timed window that its least busy worker spent computing: a slow
    window with busy workers took more CPU time per pair (the same work ran slower), one with an idle
    worker had a worker waiting."""
    import multiprocessing as mp

    s = stream(preset, seed, workers=workers)
    for _ in range(min(pairs // 10, 16 * workers)):  # warm-up: start the workers, fill the window
        next(s)
    kids = [p.pid for p in mp.active_children()] if workers > 1 else []
    kid_start = [_cpu_seconds(pid) for pid in kids]
    cpu_start, start = time.process_time(), time.perf_counter()
    for _ in range(pairs):
        next(s)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    kid_cpu = [None if a is None or (b := _cpu_seconds(pid)) is None else b - a for pid, a in zip(kids, kid_start)]
    s.close()
    diagnostics = {}
    if kids and None not in kid_cpu:
        diagnostics = {"CPU per pair (ms)": 1e3 * (sum(kid_cpu) + cpu) / pairs,
                       "least busy worker (%)": 100 * min(kid_cpu) / wall}
    return pairs / wall, diagnostics


def run_synthetic_throughput(*, test_preset: str = "mp3d-like", test_pairs: int = 200,
                             train_presets: tuple[str, ...] = TRAINING_STREAMS,
                             train_pairs: int = 2000, workers: int = 2, seed: int = 0) -> dict:
    """Measure and return {measure: pairs per second} (plus the pinning and CPU count)."""
    report = {"cpus": os.cpu_count()}
    # Parallel streams first, before this process pins itself (its workers inherit the affinity).
    if workers > 1:
        for preset in train_presets:
            name = f"{preset} stream, {workers} workers"
            report[f"{name} (pairs/s)"], diagnostics = _stream_rate(preset, train_pairs, workers, seed)
            report.update({f"{name}: {key}": value for key, value in diagnostics.items()})
    with _one_core() as report["pinning"]:
        generate(test_preset, 5, seed + 1)  # warm-up
        start = time.perf_counter()
        generate(test_preset, test_pairs, seed)
        report["test set, one core (pairs/s)"] = test_pairs / (time.perf_counter() - start)
        for preset in train_presets:
            report[f"{preset} stream, one core (pairs/s)"] = _stream_rate(preset, train_pairs, 1, seed)[0]
    return report


@contextlib.contextmanager
def _one_core():
    """Pin this process to one CPU for the block (yields ``_pin_one_core``'s description), then restore
    its affinity."""
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        yield _pin_one_core()
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)


def synthetic_headline(report: dict) -> dict[str, str]:
    """The results-record headline: the test set on one core and each parallel stream, in pairs/s."""
    out = {}
    for key, value in report.items():
        if key.endswith("(pairs/s)") and ("workers" in key or key.startswith("test set")):
            out[key.replace(" (pairs/s)", "")] = f"{value:.0f} pairs/s"
    return out


def format_synthetic_report(report: dict) -> str:
    lines = [f"synthetic benchmark throughput ({report['cpus']} CPUs; serial runs {report['pinning']})"]
    width = max((len(k) for k in report if k not in ("cpus", "pinning")), default=0)
    for key, value in report.items():
        if key in ("cpus", "pinning"):
            continue
        # The stream target holds for a stream with workers (the issue asks one core of the test set
        # alone); a one-core stream's rate is its cost per pair, shown without a target.
        target = TARGETS.get(key) or (TARGETS["training stream (pairs/s)"] if " workers (pairs/s)" in key else None)
        digits = 2 if key.endswith("(ms)") else 1
        lines.append(f"  {key:<{width}} {value:9.{digits}f}" + (f"   target >= {target:.1f}" if target else ""))
    return "\n".join(lines)


#: Stages of a pair, as (label, functions of ``planegeom.synth.camera_search`` whose time they are).
_STAGES = (("room (scene generation)", ("generate_scene",)),
           ("ray casting", ("_render_pairs",)),
           ("screening (shared planes, overlap)", ("shared_planes", "image_overlap")),
           ("ground truth", ("pair_ground_truth",)))


def run_stage_times(preset: str = "mp3d-train", pairs: int = 512, seed: int = 0) -> dict:
    """{stage: ms per pair} of ``pairs`` pairs of ``preset`` generated serially in a process pinned to
    one CPU (after a warm-up room), with "total"; the stages are exclusive and sum to the total.

    Stage times come from wrapping the named functions of ``planegeom.synth`` for the run; "camera
    pairs, other" is the rest of the per-room search (placements, free-space tests, relative poses, the
    ray-casting scene), "observation models" everything outside the per-room search.
    """
    from planegeom.synth import camera_search, generate, observations

    spent = collections.Counter()

    def timed(name, f):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start
        return wrapper

    # (module, name): the names are looked up in these modules' namespaces when a pair is made.
    wrapped = [(camera_search, n) for _, group in _STAGES for n in group] + [(observations, "room_camera_pairs")]
    with _one_core(), contextlib.ExitStack() as stack:
        for module, name in wrapped:
            original = getattr(module, name)
            setattr(module, name, timed(name, original))
            stack.callback(setattr, module, name, original)
        generate(preset, 16, seed + 1)  # warm-up
        spent.clear()
        start = time.perf_counter()
        generate(preset, pairs, seed)
        total = time.perf_counter() - start
    ms = {label: 1e3 * sum(spent[n] for n in group) / pairs for label, group in _STAGES}
    ms["camera pairs, other"] = 1e3 * spent["room_camera_pairs"] / pairs - sum(ms.values())
    ms["observation models"] = 1e3 * (total - spent["room_camera_pairs"]) / pairs
    ms["total"] = 1e3 * total / pairs
    return ms


def format_stage_times(preset: str, ms: dict) -> str:
    lines = [f"{preset}: ms per pair by stage (one pinned core)"]
    lines += [f"  {stage:<40} {value:7.2f}" for stage, value in ms.items()]
    return "\n".join(lines)
