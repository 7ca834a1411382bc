"""Peak memory of every plane-only refiner against the number of matches (``planegeom membench``).

Each (refiner, M) runs in its own process (``python -m bench.memory NAME M SEED``, at nice 10): it builds
one random problem of M matches (``random_pairs``: 40 % wrong, 2 deg / 5 cm plane noise), reads its
resident memory, resets the kernel's peak counter, refines the problem once and reads the peak resident
memory since (VmHWM). The record gives both and their difference, the memory the refinement added; a
refiner whose memory is linear in M adds about ten times more from M = 10^4 to 10^5, one that builds
M x M arrays a hundred times more. A run past ``timeout_s`` is reported as such, and so is a refiner
that refuses the problem (the learned heads take at most 50 matches) or fails (each process may map
at most ``ADDRESS_LIMIT`` bytes).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["MATCHES", "plane_only_refiners", "measure", "run_memory", "format_memory", "memory_headline"]

#: The numbers of matches measured by default.
MATCHES = (1_000, 10_000, 100_000)


def plane_only_refiners() -> list[str]:
    """The registered refiners that need nothing but planes, matches and an initial pose (and can be built)."""
    import planegeom as pg

    out = []
    for name in pg.refiners.names():
        cls = pg.refiners.refiner_class(name)
        if not cls.requires and not cls.unavailable():
            out.append(name)
    return out


def _rss_mb() -> float:
    """Current resident memory of this process, MB (Linux /proc; else the peak so far)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:  # pragma: no cover - non-Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS counter (VmHWM) of this process, so the peak is that of what follows;
    False where that is not possible (then the peak since the start is used)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:  # pragma: no cover - non-Linux or old kernels
        return False


def _peak_mb() -> float:
    """Peak resident memory (MB) since the last ``_reset_peak``, or since the start."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1e3
    except OSError:  # pragma: no cover - non-Linux
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # KB on Linux


def measure(name: str, matches: int, seed: int = 0) -> dict:
    """In this process: memory (MB) before and at the peak of refining one problem of ``matches`` matches."""
    import planegeom as pg
    from planegeom.synth import RandomPairsConfig, random_pairs

    config = RandomPairsConfig(num_planes=matches, outlier_ratio=0.4, normal_noise_deg=2.0, offset_noise_m=0.05)
    problem = random_pairs(1, config, seed=seed).problems()[0]
    refiner = pg.refiners.get(name)
    reset = _reset_peak()
    before = _rss_mb()
    start = time.perf_counter()
    try:
        result = refiner.refine(problem)
    except ValueError as exc:
        return {"refused": str(exc), "before_mb": round(before, 1)}
    seconds = time.perf_counter() - start
    peak = _peak_mb()
    return {"before_mb": round(before, 1), "peak_mb": round(peak, 1), "added_mb": round(max(peak - before, 0.0), 1),
            "seconds": round(seconds, 3), "status": result.status, "peak_since": "refinement" if reset else "start"}


#: Address-space limit of each measuring process (bytes): a refiner that needs more fails with a
#: MemoryError there instead of pushing a shared machine into swap.
ADDRESS_LIMIT = 16 * 2**30


def _child_setup() -> None:
    os.nice(10)
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_LIMIT, ADDRESS_LIMIT))


def _run_one(name: str, matches: int, seed: int, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "bench.memory", name, str(matches), str(seed)]
    root = str(Path(__file__).resolve().parents[1])   # this checkout's packages, not another install's
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, preexec_fn=_child_setup)
    except subprocess.TimeoutExpired:
        return {"timeout_s": timeout_s}
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        return {"failed": tail, "returncode": done.returncode}
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_memory(refiners=None, matches=MATCHES, seed: int = 0, timeout_s: float = 300.0, progress: bool = True) -> dict:
    """{"matches": [...], "seed", "timeout_s", "refiners": {name: {str(M): measurement}}}, one process per cell."""
    names = list(refiners) if refiners else plane_only_refiners()
    out = {"matches": [int(m) for m in matches], "seed": seed, "timeout_s": timeout_s, "refiners": {}}
    for name in names:
        out["refiners"][name] = {}
        for m in matches:
            out["refiners"][name][str(m)] = cell = _run_one(name, int(m), seed, timeout_s)
            if progress:
                print(f"membench {name} M={m}: {_cell_text(cell)}", file=sys.stderr, flush=True)
    return out


def _cell_text(cell: dict) -> str:
    if "added_mb" in cell:
        return f"{cell['added_mb']:.1f} MB ({cell['seconds']:.2f} s)"
    if "timeout_s" in cell:
        return f"over {cell['timeout_s']:.0f} s"
    if "refused" in cell:
        return "refused"
    return "failed"


def format_memory(report: dict) -> str:
    """The table: memory added by one refinement (MB, seconds) per refiner and number of matches."""
    ms = report["matches"]
    width = max([len("refiner")] + [len(n) for n in report["refiners"]])
    lines = [f"planegeom membench: memory added by refining one problem of M matches (peak RSS minus RSS before, MB; "
             f"one process each, seed {report['seed']})",
             f"{'refiner'.ljust(width)} | " + " | ".join(f"{'M = ' + format(m, ','):>22}" for m in ms)]
    lines.append("-" * len(lines[-1]))
    refusals = {}
    for name, cells in report["refiners"].items():
        lines.append(f"{name.ljust(width)} | " + " | ".join(f"{_cell_text(cells[str(m)]):>22}" for m in ms))
        for m in ms:
            if "refused" in cells[str(m)]:
                refusals[name] = cells[str(m)]["refused"]
            if "failed" in cells[str(m)]:
                refusals[f"{name} (M = {m})"] = "failed: " + cells[str(m)]["failed"]
    for name, why in refusals.items():
        lines.append(f"  {name}: {why}")
    return "\n".join(lines)


def memory_headline(report: dict) -> dict[str, str]:
    """The largest memory added at the largest M measured, and by which refiner."""
    top = str(max(report["matches"]))
    cells = {n: c[top] for n, c in report["refiners"].items() if "added_mb" in c.get(top, {})}
    if not cells:
        return {f"largest added at M = {top}": "none measured"}
    worst = max(cells, key=lambda n: cells[n]["added_mb"])
    return {f"largest added at M = {int(top):,}": f"{cells[worst]['added_mb']:.0f} MB ({worst})",
            "refiners measured there": str(len(cells))}


if __name__ == "__main__":
    name, m, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    print(json.dumps(measure(name, m, seed)))
