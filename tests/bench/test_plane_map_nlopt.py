"""bench.plane_map_nlopt: the per-pair nlopt minimisation of plane_map's objective used by mapbench."""

import numpy as np
import pytest

import planegeom as pg
import planegeom.synth
from bench.plane_map_nlopt import nlopt_plane_map, run_nlopt_comparison
from planegeom.plane_map import plane_map_objective


def test_nlopt_ends_at_a_stationary_point_below_its_start():
    P = pg.synth.random_pairs(1, pg.synth.RandomPairsConfig(num_planes=6, normal_noise_deg=2.0, offset_noise_m=0.02), seed=4)
    p = P.problems()[0]
    n1, d1, n2, d2 = p.correspondences()
    R, t, F, evaluations = nlopt_plane_map(p.initial.R, p.initial.t, n1, d1, n2, d2, 0.5)
    F_at, g = plane_map_objective(R, t, p.initial.R, p.initial.t, n1, d1, n2, d2, 0.5)
    F_start, _ = plane_map_objective(p.initial.R, p.initial.t, p.initial.R, p.initial.t, n1, d1, n2, d2, 0.5)
    assert F == pytest.approx(float(F_at)) and np.linalg.norm(g) < 1e-3 and evaluations > 1 and F < F_start - 1.0


def test_the_comparison_reports_both_and_refuses_no_matches():
    P = pg.synth.random_pairs(6, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=0.3, normal_noise_deg=3.0), seed=2)
    rep = run_nlopt_comparison(P.problems())
    assert rep["pairs"] == 6 and rep["nlopt_pairs_per_s"] > 0 and rep["plane_map_pairs_per_s"] > 0
    assert np.isfinite(rep["nlopt_F_minus_plane_map_F"]["median"])
    empty = [pg.PairProblem(p.planes1, p.planes2, p.matches[:0], p.initial) for p in P.problems()[:2]]
    with pytest.raises(ValueError, match="problems: none with a match"):
        run_nlopt_comparison(empty)
