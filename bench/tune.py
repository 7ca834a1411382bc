"""Choose the noise-level options of the analytic refiners on a training preset (never a test set).

For each refiner family a small grid of its noise-level options runs on ``pairs`` pairs of the
training preset (by default ``mp3d-realistic-train``, seed 1); the score of a setting is the sum of
its rotation and translation medians, each divided by the initial pose's, and the best setting of
each refiner is printed. The refiners' defaults in ``planegeom/refiners`` were set from this
command's output (each option's docstring names it).
"""

from __future__ import annotations

import itertools

import numpy as np

import planegeom as pg
from planegeom.synth import generate

__all__ = ["GRIDS", "run_tune", "format_tune"]

#: refiner name -> {option: candidate values}
GRIDS = {
    "ransac-3pl": {"angle_threshold_deg": (5.0, 10.0, 20.0, 30.0, 45.0), "offset_threshold_m": (0.15, 0.3, 0.8, 1.5, 3.0)},
    "ransac-2pl": {"angle_threshold_deg": (5.0, 10.0, 20.0, 30.0, 45.0), "offset_threshold_m": (0.15, 0.3, 0.8, 1.5, 3.0)},
    "oneplane-soft": {"rot_scale": (0.05, 0.1, 0.2, 0.4, 0.8), "trans_scale": (0.1, 0.25, 0.5, 1.0, 2.0),
                      "temperature": (0.5, 1.0, 2.0, 4.0)},
    "oneplane-maxscore": {"rot_scale": (0.05, 0.1, 0.2, 0.4, 0.8), "trans_scale": (0.1, 0.25, 0.5, 1.0, 2.0)},
    "nume-ref-2": {"huber_delta_m": (0.05, 0.1, 0.2, 0.4, 0.8, 1.6), "rot_prior_weight": (0.3, 1.0, 3.0, 10.0, 30.0)},
}


def _score(items, results) -> tuple[float, float, float]:
    R = np.stack([r.pose.R for r in results])
    t = np.stack([r.pose.t for r in results])
    R_gt = np.stack([it.gt.pose.R for it in items])
    t_gt = np.stack([it.gt.pose.t for it in items])
    rot = float(np.median(pg.rotation_error_deg(R, R_gt)))
    trans = float(np.median(pg.translation_error_m(t, t_gt)))
    return rot, trans, 0.0


def run_tune(preset: str = "mp3d-realistic-train", pairs: int = 300, seed: int = 1, refiners=None):
    """{refiner: (best options, best (rot, trans) medians, default options' medians)} and the initial medians."""
    items = generate(preset, pairs, seed)
    problems = [it.problem for it in items]
    init = _score(items, pg.refiners.get("initial").refine_batch(problems))[:2]
    out = {}
    for name in refiners or GRIDS:
        grid = GRIDS[name]
        trials = []
        for values in itertools.product(*grid.values()):
            opts = dict(zip(grid, values))
            rot, trans, _ = _score(items, pg.refiners.get(name, **opts).refine_batch(problems))
            trials.append((rot / init[0] + trans / init[1], opts, (rot, trans)))
        best = min(trials, key=lambda x: x[0])
        default = _score(items, pg.refiners.get(name).refine_batch(problems))[:2]
        out[name] = (best[1], best[2], default)
    return out, init


def format_tune(result, init, preset: str, pairs: int, seed: int) -> str:
    lines = [f"tuning on {pairs} pairs of {preset} (seed {seed}); initial pose: rotation median {init[0]:.2f} deg, "
             f"translation median {init[1]:.3f} m; score = rot / initial rot + trans / initial trans (lower is better)"]
    for name, (opts, (rot, trans), (drot, dtrans)) in result.items():
        lines.append(f"  {name}: best {opts} -> {rot:.2f} deg, {trans:.3f} m (current defaults: {drot:.2f} deg, {dtrans:.3f} m)")
    return "\n".join(lines)
