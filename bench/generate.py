"""``planegeom generate``: write a synthetic pair set and report its statistics beside the targets."""

from __future__ import annotations

import os
import time

import numpy as np

from planegeom.files import atomic_write
from planegeom.synth import format_report, set_statistics, targets_for
from planegeom.synth import save_dataset
from planegeom.synth import generate, get_preset, preset_meta

__all__ = ["run_generate", "plot_distributions", "check_generate_memory", "check_plot_extra", "pair_bytes"]


def _array_bytes(obj, seen: set) -> int:
    """Bytes of the numpy arrays held by ``obj`` (dataclasses, tuples and lists followed; each array once)."""
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if hasattr(obj, "__dataclass_fields__"):
        return sum(_array_bytes(getattr(obj, f), seen) for f in obj.__dataclass_fields__)
    if isinstance(obj, (tuple, list)):
        return sum(_array_bytes(x, seen) for x in obj)
    return 0


def pair_bytes(preset: str, seed: int) -> int:
    """Memory of one generated pair of (preset, seed): its first pair's arrays (masks, images, planes)."""
    return _array_bytes(generate(preset, 1, seed)[0], set())


def _available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable), or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_generate_memory(preset: str, n: int, seed: int, available: int | None = None) -> None:
    """Refuse, before the run, a set that cannot fit in memory: the pairs are kept until the set is written,
    and writing it builds its arrays once more, so the run needs about 2 n times a pair's memory
    (``pair_bytes``). ValueError naming ``n`` with the estimate and the largest n that fits."""
    available = _available_memory() if available is None else available
    if available is None:
        return
    per_pair = max(pair_bytes(preset, seed), 1)
    need = 2 * n * per_pair
    if need > available:
        raise ValueError(f"n: {n} pairs of {preset} need about {need / 1e9:.3g} GB of memory ({per_pair / 1e3:.0f} KB per "
                         f"pair, kept until the set is written, twice), more than the {available / 1e9:.3g} GB available; "
                         f"generate at most {available // (2 * per_pair)} pairs per file (--n), with other --seed values "
                         f"for more")


def check_plot_extra() -> None:
    """ValueError when matplotlib (the ``plot`` extra) is missing, before any work."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        raise ValueError("plot: saving the distributions needs matplotlib (pip install 'planegeom[plot]')")


def run_generate(preset: str, n: int, seed: int, out: str | None, *, report: bool, plot: str | None,
                 workers: int = 1, progress: bool = True) -> str:
    """Generate, optionally save, and return the report text (with timing)."""
    p = get_preset(preset)
    start = time.perf_counter()
    items = generate(p, n, seed, workers=workers, progress=progress)
    elapsed = time.perf_counter() - start
    lines = [f"generated {n} pairs of {preset} (seed {seed}) in {elapsed:.1f} s "
             f"({n / elapsed:.1f} pairs/s, {workers} worker{'s' if workers > 1 else ''})"]
    if out:
        save_dataset(out, items, preset_meta(p, seed, n))
        lines.append(f"wrote {out}")
    if report or plot:
        stats = set_statistics(items)
        if report:
            targets = targets_for(p.family, realistic=p.kind == "realistic")
            lines.append(format_report(stats, targets, title=f"{preset}: generated statistics and targets"))
        if plot:
            plot_distributions(items, plot, title=f"{preset}, seed {seed}, {n} pairs")
            lines.append(f"saved {plot}")
    return "\n".join(lines)


def plot_distributions(items, path: str, *, title: str = "") -> None:
    """Save a PNG of the pair set's distributions (relative pose, overlap, rank, matches, initial error)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planegeom.metrics import rotation_error_deg, translation_error_m

    R = np.stack([it.gt.pose.R for it in items])
    t = np.stack([it.gt.pose.t for it in items])
    rot = rotation_error_deg(R, np.broadcast_to(np.eye(3), R.shape))
    R0 = np.stack([it.problem.initial.R for it in items])
    t0 = np.stack([it.problem.initial.t for it in items])
    panels = [
        ("relative rotation (deg)", rot, 36), ("relative translation (m)", np.linalg.norm(t, axis=1), 36),
        ("image overlap (%)", 100 * np.array([it.gt.overlap for it in items]), 35),
        ("rank of matched normals", np.array([it.gt.rank for it in items]), np.arange(5) - 0.5),
        ("true correspondences per pair", np.array([len(it.gt.gt_matches) for it in items]), np.arange(16) - 0.5),
        ("initial rotation error (deg)", rotation_error_deg(R0, R), 36),
        ("initial translation error (m)", translation_error_m(t0, t), 36),
    ]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    for ax, (label, x, bins) in zip(axes.flat, panels):
        ax.hist(x, bins=bins, color="#4477aa")
        ax.set_xlabel(label)
    axes.flat[-1].axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_write(path, "wb", name="plot") as f:
        fig.savefig(f, format="png", dpi=80)
    plt.close(fig)
