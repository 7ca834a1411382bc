"""Tests of planegeom.synth.random_pairs: seeded random plane-correspondence problems."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planegeom as pg
import planegeom.synth
from tests.strategies import seeds

_FIELDS = ("R_gt", "t_gt", "n1", "d1", "n2", "d2", "outlier", "R0", "t0")
_NOISY = pg.synth.RandomPairsConfig(num_planes=6, normal_noise_deg=2.0, offset_noise_m=0.05, outlier_ratio=0.3)
_EXACT = pg.synth.RandomPairsConfig(num_planes=8, init_rot_noise_deg=0.0, init_trans_noise_m=0.0)


@given(seed=seeds)
@settings(max_examples=20)
def test_same_seed_same_bytes_and_different_seeds_differ(seed):
    a = pg.synth.random_pairs(4, _NOISY, seed=seed)
    b = pg.synth.random_pairs(4, _NOISY, seed=seed)
    c = pg.synth.random_pairs(4, _NOISY, seed=seed + 1)
    for f in _FIELDS:
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    for f in ("R_gt", "t_gt", "n1", "d1", "n2", "d2", "R0", "t0"):
        assert not np.array_equal(getattr(a, f), getattr(c, f)), f


def test_shapes_and_types():
    P = pg.synth.random_pairs(3, _NOISY, seed=1)
    assert len(P) == 3
    assert P.R_gt.shape == (3, 3, 3) and P.t_gt.shape == (3, 3)
    assert P.n1.shape == P.n2.shape == (3, 6, 3) and P.d1.shape == P.d2.shape == (3, 6)
    assert P.outlier.shape == (3, 6) and P.outlier.dtype == np.bool_
    assert P.R0.shape == (3, 3, 3) and P.t0.shape == (3, 3)
    np.testing.assert_allclose(np.linalg.norm(P.n1, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(P.n2, axis=-1), 1.0, atol=1e-12)
    for R in (P.R_gt, P.R0):
        np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        assert np.all(np.linalg.det(R) > 0)


def test_zero_planes():
    P = pg.synth.random_pairs(2, pg.synth.RandomPairsConfig(num_planes=0), seed=0)
    assert P.n1.shape == (2, 0, 3) and P.d2.shape == (2, 0) and P.outlier.shape == (2, 0)


@given(seed=seeds)
@settings(max_examples=20)
def test_no_noise_no_outliers_gives_exact_correspondences(seed):
    P = pg.synth.random_pairs(5, _EXACT, seed=seed)
    assert not P.outlier.any()
    cost_r, cost_t = pg.plane_costs(P.R_gt[:, None], P.t_gt[:, None], P.n1, P.d1, P.n2, P.d2)
    assert cost_r.max() <= 1e-12 and cost_t.max() <= 1e-10
    np.testing.assert_allclose(P.n1 @ np.swapaxes(P.R_gt, -1, -2), P.n2, atol=1e-12)
    np.testing.assert_array_equal(P.R0, P.R_gt)
    np.testing.assert_array_equal(P.t0, P.t_gt)


@given(seed=seeds)
@settings(max_examples=20)
def test_outliers_are_exactly_the_inconsistent_correspondences(seed):
    cfg = pg.synth.RandomPairsConfig(num_planes=10, outlier_ratio=0.5)
    P = pg.synth.random_pairs(4, cfg, seed=seed)
    cost_r, cost_t = pg.plane_costs(P.R_gt[:, None], P.t_gt[:, None], P.n1, P.d1, P.n2, P.d2)
    cost = (cost_r + cost_t)[:, 0]
    assert cost[~P.outlier].max(initial=0.0) <= 1e-10
    assert cost[P.outlier].min(initial=np.inf) > 1e-6


@pytest.mark.parametrize("ratio", [0.0, 0.25, 0.5, 1.0])
def test_outlier_share_is_close_to_ratio(ratio):
    P = pg.synth.random_pairs(500, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=ratio), seed=3)
    # 4000 Bernoulli draws: standard deviation <= 0.008
    assert abs(P.outlier.mean() - ratio) <= 0.03


@given(seed=seeds)
@settings(max_examples=20)
def test_offsets_positive(seed):
    for cfg in (_EXACT, _NOISY, pg.synth.RandomPairsConfig(offset_noise_m=1.0, min_offset_m=0.05, outlier_ratio=0.5)):
        P = pg.synth.random_pairs(6, cfg, seed=seed)
        assert np.all(P.d1 >= cfg.min_offset_m) and np.all(P.d2 >= cfg.min_offset_m)
    P = pg.synth.random_pairs(6, _EXACT, seed=seed)
    lo, hi = _EXACT.offset_range_m
    assert np.all(P.d2 >= lo)                          # planes seen from behind were redrawn
    assert np.all((P.d1 >= lo) & (P.d1 <= hi))


@given(max_deg=st.sampled_from([0.0, 5.0, 60.0, 180.0]), seed=seeds)
@settings(max_examples=20)
def test_ground_truth_rotation_is_at_most_max_rotation(max_deg, seed):
    P = pg.synth.random_pairs(10, pg.synth.RandomPairsConfig(max_rotation_deg=max_deg), seed=seed)
    assert np.all(pg.rotation_error_deg(P.R_gt, np.eye(3)) <= max_deg + 1e-9)


def test_initial_pose_noise_scales():
    cfg = pg.synth.RandomPairsConfig(init_rot_noise_deg=10.0, init_trans_noise_m=0.5)
    P = pg.synth.random_pairs(2000, cfg, seed=4)
    rot = pg.rotation_error_deg(P.R0, P.R_gt)
    # |N(0, 10)| has median 10 * 0.6745 degrees; each translation component is N(0, 0.5)
    assert abs(np.median(rot) - 6.745) < 0.5
    assert abs(np.std(P.t0 - P.t_gt) - 0.5) < 0.03


@pytest.mark.parametrize("name, value", [
    ("num_planes", -1), ("num_planes", 2.0), ("num_planes", True),
    ("max_rotation_deg", -1.0), ("max_rotation_deg", np.nan),
    ("translation_std_m", -0.1), ("normal_noise_deg", np.inf), ("offset_noise_m", -0.01),
    ("init_rot_noise_deg", -5.0), ("init_trans_noise_m", np.nan),
    ("offset_range_m", (1.0, 0.5)), ("offset_range_m", (0.0, 1.0)), ("offset_range_m", (1.0, 1.0)),
    ("offset_range_m", (0.5, np.inf)),
    ("outlier_ratio", -0.1), ("outlier_ratio", 1.5), ("outlier_ratio", np.nan),
    ("min_offset_m", 0.0), ("min_offset_m", -1.0),
])
def test_config_validation(name, value):
    with pytest.raises(ValueError, match=name):
        pg.synth.RandomPairsConfig(**{name: value})


@pytest.mark.parametrize("name, kwargs", [
    ("num_pairs", dict(num_pairs=0)),
    ("num_pairs", dict(num_pairs=-3)),
    ("num_pairs", dict(num_pairs=2.0)),
    ("num_pairs", dict(num_pairs=True)),
    ("config", dict(num_pairs=2, config={"num_planes": 4})),
])
def test_random_pairs_bad_arguments(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.synth.random_pairs(**kwargs)


def test_unknown_config_name_is_an_error():
    with pytest.raises(TypeError):
        pg.synth.RandomPairsConfig(planes=3)
