"""``plane_map``'s objective minimised pair by pair with nlopt, against the batched Gauss-Newton of ``plane_map``
(``planegeom mapbench --nlopt-pairs N``).

For each pair: the level is fixed at the one ``plane_map`` ended at, the start is the pair's initial pose,
and nlopt's LD_LBFGS (analytic gradient of ``plane_map_objective``; tangent coordinates x = (phi, tau),
R = Exp(phi) R0, t = t0 + tau, so the gradient over phi is J_l(phi)^T times the left-perturbation
gradient) runs to a relative tolerance of 1e-10 on F. That is less work than ``plane_map`` does (one
start instead of several, no level update), so its pairs per second are an upper bound for an
nlopt-based refiner. Reported: pairs per second of both on the same pairs (one core), and how F at
nlopt's answer compares with F at ``plane_map``'s.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.plane_map import PlaneMapOptions, plane_map, plane_map_objective

__all__ = ["nlopt_plane_map", "run_nlopt_comparison"]


def nlopt_plane_map(R0, t0, n1, d1, n2, d2, level, options: PlaneMapOptions = PlaneMapOptions(),
                    ftol_rel: float = 1e-10, max_evaluations: int = 500):
    """Minimise F(R, t; level) of one pair (R0 (3, 3), t0 (3,), n1, n2 (M, 3), d1, d2 (M,)) from its initial
    pose with nlopt LD_LBFGS; returns (R, t, F, evaluations)."""
    import nlopt

    R0 = np.asarray(R0, dtype=np.float64)
    t0 = np.asarray(t0, dtype=np.float64)
    count = [0]

    def pose(x):
        x = np.array(x, dtype=np.float64)   # nlopt passes a read-only view
        return Rotation.from_rotvec(x[:3]).as_matrix() @ R0, t0 + x[3:]

    def f(x, grad):
        count[0] += 1
        R, t = pose(x)
        F, g = plane_map_objective(R, t, R0, t0, n1, d1, n2, d2, level, options=options)
        if grad.size:
            grad[:3] = pg.left_jacobian(x[:3]).T @ g[:3]
            grad[3:] = g[3:]
        return float(F)

    opt = nlopt.opt(nlopt.LD_LBFGS, 6)
    opt.set_min_objective(f)
    opt.set_ftol_rel(ftol_rel)
    opt.set_maxeval(max_evaluations)
    x = opt.optimize(np.zeros(6))
    R, t = pose(x)
    return R, t, float(opt.last_optimum_value()), count[0]


def run_nlopt_comparison(problems, options: PlaneMapOptions = PlaneMapOptions()) -> dict:
    """Both optimisers on ``problems`` (with at least one match each; one core assumed pinned by the caller)."""
    problems = [p for p in problems if p.num_matches]
    if not problems:
        raise ValueError("problems: none with a match")
    R0, t0, n1, d1, n2, d2, valid = pg.pad_problems(problems)
    start = time.perf_counter()
    res = plane_map(R0, t0, n1, d1, n2, d2, valid, options=options)
    batched_s = time.perf_counter() - start
    F_map, _ = plane_map_objective(res.R, res.t, R0, t0, n1, d1, n2, d2, res.level, valid, options=options)
    F_nl, evaluations = [], []
    start = time.perf_counter()
    for b, p in enumerate(problems):
        a1, b1, a2, b2 = p.correspondences()
        _, _, F, k = nlopt_plane_map(p.initial.R, p.initial.t, a1, b1, a2, b2, res.level[b], options)
        F_nl.append(F)
        evaluations.append(k)
    nlopt_s = time.perf_counter() - start
    gap = np.array(F_nl) - F_map
    n = len(problems)
    return {"pairs": n, "plane_map_pairs_per_s": n / batched_s, "nlopt_pairs_per_s": n / nlopt_s,
            "nlopt_evaluations_median": float(np.median(evaluations)),
            "nlopt_F_minus_plane_map_F": {"median": float(np.median(gap)), "q90": float(np.quantile(gap, 0.9)),
                                          "share_worse_by_1": float(np.mean(gap > 1.0))}}
