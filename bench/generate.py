"""``planegeom generate``: write a synthetic pair set and report its statistics beside the targets."""

from __future__ import annotations

import time

import numpy as np

from planegeom.synth import format_report, set_statistics, targets_for
from planegeom.synth import save_dataset
from planegeom.synth import generate, get_preset, preset_meta

__all__ = ["run_generate", "plot_distributions"]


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
    fig.savefig(path, dpi=80)
    plt.close(fig)
