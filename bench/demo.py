"""The core on random plane sets: every analytic method of the core side by side, printed as the paper's table.

Problems come from ``planegeom.random_pairs`` (random planes, Gaussian plane noise, a share of wrong
correspondences, a perturbed initial pose). Each method runs batched over all pairs; the time
column is the batch wall time divided by the number of pairs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import planegeom as pg

__all__ = ["DemoConfig", "run_demo", "METHODS"]


#: The demo's problems: 8 correspondences per pair, 40 % of them wrong, 3 deg / 5 cm plane noise and an
#: initial pose off by |N(0, 15 deg)| and N(0, 0.6 m) per axis.
DEMO_PROBLEMS = pg.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=3.0, offset_noise_m=0.05,
                                     init_rot_noise_deg=15.0, init_trans_noise_m=0.6)


@dataclass(frozen=True)
class DemoConfig:
    """What ``planegeom demo`` runs: ``pairs`` problems drawn with ``problems`` from ``seed``."""

    pairs: int = 2000
    seed: int = 0
    problems: pg.RandomPairsConfig = DEMO_PROBLEMS


def _initial(P):
    return P.R0, P.t0


def _closed_form(P):
    fit = pg.relpose_closed_form(P.n1, P.d1, P.n2, P.d2, R0=P.R0, t0=P.t0)
    return fit.R, fit.t


def _ransac(sample_size):
    def run(P):
        res = pg.ransac_planes(P.R0, P.t0, P.n1, P.d1, P.n2, P.d2, options=pg.RansacOptions(sample_size=sample_size))
        return res.R, res.t
    return run


def _oneplane(fusion):
    def run(P):
        res = pg.oneplane_ransac(P.R0, P.t0, P.n1, P.d1, P.n2, P.d2, options=pg.OnePlaneOptions(fusion=fusion))
        return res.R, res.t
    return run


METHODS = {
    "initial": _initial,
    "closed-form": _closed_form,
    "ransac-3pl": _ransac(3),
    "ransac-2pl": _ransac(2),
    "oneplane-avg": _oneplane("avg"),
    "oneplane-mincost": _oneplane("min-cost"),
    "oneplane-maxscore": _oneplane("max-score"),
    "oneplane-soft": _oneplane("soft"),
}


def run_demo(config: DemoConfig = DemoConfig()):
    """Run every method of ``METHODS`` on the same problems; returns (summaries, ms per pair) by method name."""
    P = pg.random_pairs(config.pairs, config.problems, seed=config.seed)
    summaries, ms_per_pair = {}, {}
    for name, method in METHODS.items():
        start = time.perf_counter()
        R, t = method(P)
        elapsed = time.perf_counter() - start
        summaries[name] = pg.pose_summary(pg.rotation_error_deg(R, P.R_gt), pg.translation_error_m(t, P.t_gt))
        ms_per_pair[name] = 1e3 * elapsed / config.pairs
    return summaries, ms_per_pair


def format_demo(config: DemoConfig, summaries, ms_per_pair) -> str:
    p = config.problems
    title = (f"planegeom {pg.__version__} core demo: {config.pairs} random pairs, {p.num_planes} correspondences each, "
             f"{100 * p.outlier_ratio:.0f}% wrong, plane noise {p.normal_noise_deg:g} deg / {p.offset_noise_m:g} m, "
             f"initial pose noise {p.init_rot_noise_deg:g} deg / {p.init_trans_noise_m:g} m, seed {config.seed}")
    times = {name: f"{ms:.4f}" for name, ms in ms_per_pair.items()}
    return pg.format_pose_table(summaries, title=title, extra_columns={"ms/pair": times})
