"""Tests of planegeom.ransac: multi-plane RANSAC with minimal sets of 2 or 3 correspondences."""

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

import planegeom as pg
import planegeom.synth
from tests.strategies import rng_of, rotations, seeds, translations, unit_vectors, well_spread_normals


def _rot(axis, deg):
    return Rotation.from_rotvec(np.asarray(axis) * np.radians(deg)).as_matrix()


def _with_outliers(rng, n_in=5, n_out=5):
    """Exact inliers (rank-3 normals) under a random pose, plus outliers whose view-2 normal is
    40..90 degrees off the warped one. Returns (R, t, n1, d1, n2, d2, inlier mask)."""
    R, t = rotations(rng), translations(rng, scale=1.0)
    M = n_in + n_out
    n1 = np.concatenate([well_spread_normals(rng, n_in), unit_vectors(rng, (n_out,))])
    n2 = n1 @ R.T
    for j in range(n_in, M):
        axis = np.cross(n2[j], unit_vectors(rng))
        n2[j] = _rot(axis / np.linalg.norm(axis), rng.uniform(40.0, 90.0)) @ n2[j]
    s = (n1 @ R.T) @ t
    d1 = np.abs(s) + rng.uniform(0.5, 4.0, M)
    d2 = np.where(np.arange(M) < n_in, d1 + s, rng.uniform(0.5, 4.0, M))
    p = rng.permutation(M)
    inlier = (np.arange(M) < n_in)[p]
    return R, t, n1[p], d1[p], n2[p], d2[p], inlier


def _initial(rng, R, t, deg=5.0, trans=0.05):
    return _rot(unit_vectors(rng), deg) @ R, t + rng.uniform(-trans, trans, 3)


@pytest.mark.parametrize("sample_size", [2, 3])
@given(seed=seeds)
@settings(max_examples=30)
def test_recovers_ground_truth_and_inliers_with_half_outliers(sample_size, seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2, inlier = _with_outliers(rng)
    R0, t0 = _initial(rng, R, t)
    res = pg.ransac_planes(R0, t0, n1, d1, n2, d2, options=pg.RansacOptions(sample_size=sample_size))
    np.testing.assert_allclose(res.R, R, atol=1e-6)
    np.testing.assert_allclose(res.t, t, atol=1e-6)
    np.testing.assert_array_equal(res.inliers, inlier)
    assert int(res.num_inliers) == inlier.sum()
    assert int(res.num_samples) == (45 if sample_size == 2 else 120)  # all sets of 10: C(10, 2), C(10, 3)
    assert not res.from_initial


@given(seed=seeds)
@settings(max_examples=30)
def test_cost_and_inliers_are_those_of_the_returned_pose(seed):
    rng = rng_of(seed)
    cfg = pg.synth.RandomPairsConfig(num_planes=7, outlier_ratio=0.4, normal_noise_deg=2.0, offset_noise_m=0.05)
    P = pg.synth.random_pairs(1, cfg, seed=int(rng.integers(2**31)))
    opts = pg.RansacOptions(angle_threshold_deg=8.0, offset_threshold_m=0.25)
    res = pg.ransac_planes(P.R0[0], P.t0[0], P.n1[0], P.d1[0], P.n2[0], P.d2[0], options=opts)
    n1w = P.n1[0] @ res.R.T
    cos = np.sum(n1w * P.n2[0], axis=-1)
    sin = np.linalg.norm(np.cross(n1w, P.n2[0]), axis=-1)
    angle = np.degrees(np.arctan2(sin, cos))
    off = np.abs(P.d1[0] + n1w @ res.t - P.d2[0])
    e = np.maximum(angle / 8.0, off / 0.25)
    np.testing.assert_allclose(res.cost, np.minimum(e * e, 1.0).sum(), atol=1e-9)
    np.testing.assert_array_equal(res.inliers[np.abs(e - 1.0) > 1e-9], (e <= 1.0)[np.abs(e - 1.0) > 1e-9])
    # never worse than the initial pose under the same cost
    n1w0 = P.n1[0] @ P.R0[0].T
    angle0 = np.degrees(np.arctan2(np.linalg.norm(np.cross(n1w0, P.n2[0]), axis=-1), np.sum(n1w0 * P.n2[0], -1)))
    e0 = np.maximum(angle0 / 8.0, np.abs(P.d1[0] + n1w0 @ P.t0[0] - P.d2[0]) / 0.25)
    assert res.cost <= np.minimum(e0 * e0, 1.0).sum() + 1e-9


@pytest.mark.parametrize("sample_size, M", [(3, 2), (3, 1), (2, 1)])
def test_too_few_correspondences_refit_on_initial_inliers(sample_size, M):
    rng = rng_of(sample_size * 10 + M)
    R, t, n1, d1, n2, d2, _ = _with_outliers(rng, n_in=3, n_out=0)
    n1, d1, n2, d2 = n1[:M], d1[:M], n2[:M], d2[:M]
    R0, t0 = _initial(rng, R, t, deg=2.0, trans=0.05)
    res = pg.ransac_planes(R0, t0, n1, d1, n2, d2, options=pg.RansacOptions(sample_size=sample_size))
    assert int(res.num_samples) == 0 and bool(res.from_initial)
    assert res.inliers.all()
    ref = pg.relpose_closed_form(n1, d1, n2, d2, R0=R0, t0=t0)
    np.testing.assert_allclose(res.R, ref.R, atol=1e-12)
    np.testing.assert_allclose(res.t, ref.t, atol=1e-12)
    np.testing.assert_allclose(res.cost, 0.0, atol=1e-12)


def test_too_few_correspondences_and_no_inlier_returns_initial_pose():
    rng = rng_of(1)
    R, t, n1, d1, n2, d2, _ = _with_outliers(rng, n_in=3, n_out=0)
    R0, t0 = _rot([1.0, 0.0, 0.0], 90.0) @ R, t + 2.0
    res = pg.ransac_planes(R0, t0, n1[:2], d1[:2], n2[:2], d2[:2])
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert int(res.num_inliers) == 0 and bool(res.from_initial)
    np.testing.assert_allclose(res.cost, 2.0)


def test_no_correspondence_returns_initial_pose():
    R0, t0 = rotations(rng_of(2)), np.array([0.5, 0.0, -1.0])
    res = pg.ransac_planes(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert int(res.num_inliers) == 0


def test_all_invalid_returns_initial_pose():
    rng = rng_of(3)
    R, t, n1, d1, n2, d2, _ = _with_outliers(rng)
    R0, t0 = _initial(rng, R, t)
    res = pg.ransac_planes(R0, t0, n1, d1, n2, d2, np.zeros(10, bool))
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert int(res.num_inliers) == 0 and int(res.num_samples) == 0


def _random_batch(seed, B=5, M=15):
    cfg = pg.synth.RandomPairsConfig(num_planes=M, outlier_ratio=0.5, normal_noise_deg=1.0, offset_noise_m=0.02)
    P = pg.synth.random_pairs(B, cfg, seed=seed)
    return P.R0, P.t0, P.n1, P.d1, P.n2, P.d2


_FIELDS = ("R", "t", "inliers", "num_inliers", "cost", "num_samples", "from_initial")


def test_same_seed_gives_same_bytes():
    args = _random_batch(4)
    opts = pg.RansacOptions(max_samples=50, seed=7)
    a = pg.ransac_planes(*args, options=opts)
    b = pg.ransac_planes(*args, options=opts)
    assert np.all(a.num_samples == 50)  # C(15, 3) > 50: random minimal sets
    for f in _FIELDS:
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f


def test_result_does_not_depend_on_chunk_size():
    args = _random_batch(5, B=6)
    opts = pg.RansacOptions(max_samples=50, seed=3)
    a = pg.ransac_planes(*args, options=opts, chunk_size=1)
    b = pg.ransac_planes(*args, options=opts, chunk_size=1024)
    c = pg.ransac_planes(*args, options=opts, chunk_size=4)
    for f in _FIELDS:
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
        assert getattr(c, f).tobytes() == getattr(b, f).tobytes(), f


@given(seed=seeds)
@settings(max_examples=20)
def test_padding_equals_dropping(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2, _ = _with_outliers(rng, n_in=4, n_out=3)
    R0, t0 = _initial(rng, R, t)
    keep = np.ones(7, bool)
    keep[rng.choice(7, 2, replace=False)] = False
    pad = lambda x: np.where(keep if x.ndim == 1 else keep[:, None], x, 0.0)
    a = pg.ransac_planes(R0, t0, pad(n1), pad(d1), pad(n2), pad(d2), keep)
    b = pg.ransac_planes(R0, t0, n1[keep], d1[keep], n2[keep], d2[keep])
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t, atol=1e-12)
    np.testing.assert_array_equal(a.inliers[keep], b.inliers)
    assert not a.inliers[~keep].any()
    assert a.num_samples == b.num_samples


def test_batch_equals_loop_with_exhaustive_sampling():
    args = _random_batch(6, B=4, M=6)
    res = pg.ransac_planes(*args)
    assert res.R.shape == (4, 3, 3) and res.inliers.shape == (4, 6) and res.cost.shape == (4,)
    for b in range(4):
        one = pg.ransac_planes(*(x[b] for x in args))
        for f in _FIELDS:
            np.testing.assert_allclose(getattr(res, f)[b], getattr(one, f), atol=1e-12, err_msg=f)


def test_float32_input_is_accepted():
    rng = rng_of(7)
    R, t, n1, d1, n2, d2, inlier = _with_outliers(rng)
    R0, t0 = _initial(rng, R, t)
    res = pg.ransac_planes(*(np.asarray(x, np.float32) for x in (R0, t0, n1, d1, n2, d2)))
    np.testing.assert_allclose(res.R, R, atol=1e-5)
    np.testing.assert_allclose(res.t, t, atol=1e-5)
    np.testing.assert_array_equal(res.inliers, inlier)


# --- options and bad input --------------------------------------------------------------------------

@pytest.mark.parametrize("name, value", [
    ("sample_size", 1), ("sample_size", 4),
    ("sample_size", 3.0),
    ("angle_threshold_deg", 0.0), ("angle_threshold_deg", np.nan),
    ("offset_threshold_m", -0.3), ("offset_threshold_m", np.inf),
    ("max_samples", 0), ("max_samples", 10.0), ("max_samples", True),
    ("refit_iterations", -1), ("refit_iterations", 1.5),
    ("rank_tol", 0.0), ("rank_tol", np.nan),
    ("seed", -1), ("seed", "0"),
])
def test_options_validation(name, value):
    with pytest.raises(ValueError, match=name):
        pg.RansacOptions(**{name: value})


def test_unknown_option_name_is_an_error():
    with pytest.raises(TypeError):
        pg.RansacOptions(samples=3)


def _bad_inputs():
    rng = rng_of(8)
    R, t, n1, d1, n2, d2, _ = _with_outliers(rng, n_in=4, n_out=2)
    R0, t0 = _initial(rng, R, t)
    base = dict(R0=R0, t0=t0, n1=n1, d1=d1, n2=n2, d2=d2)
    zero_n, long_n, nan_d = n1.copy(), n2.copy(), d2.copy()
    zero_n[0] = 0.0
    long_n[1] *= 0.9
    nan_d[2] = np.nan
    neg = d1.copy()
    neg[3] = -1.0
    return [
        ("R0", dict(base, R0=-R0)),
        ("R0", dict(base, R0=R0 + 1e-2)),
        ("R0", dict(base, R0=R0[:2])),
        ("t0", dict(base, t0=t0[:2])),
        ("t0", dict(base, t0=np.array([0.0, np.nan, 0.0]))),
        ("n1", dict(base, n1=zero_n)),
        ("n1", dict(base, n1=n1[:, :2])),
        ("n2", dict(base, n2=long_n)),
        ("n2", dict(base, n2=n2[:5])),
        ("d1", dict(base, d1=neg)),
        ("d2", dict(base, d2=nan_d)),
        ("d2", dict(base, d2=np.zeros(6))),
        ("valid", dict(base, valid=np.ones(6))),
        ("valid", dict(base, valid=np.ones(5, bool))),
        ("options", dict(base, options={"sample_size": 2})),
        ("chunk_size", dict(base, chunk_size=0)),
        ("chunk_size", dict(base, chunk_size=2.0)),
        ("chunk_size", dict(base, chunk_size=True)),
    ]


@pytest.mark.parametrize("name, kwargs", _bad_inputs(), ids=lambda x: x if isinstance(x, str) else "")
def test_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.ransac_planes(**kwargs)


def test_two_plane_sets_recover_exact_data_whose_inliers_are_nearly_rank_2():
    # Problem 4944 of this set: every 2-set pose is wrong along the direction the initial pose fixes, and the
    # inliers of the best one observe it with a singular-value ratio of 0.04 (< rank_tol), so refitting them
    # kept the error (1.5 m); the fit on all correspondences is exact.
    cfg = pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0, normal_noise_deg=0, offset_noise_m=0)
    P = pg.synth.random_pairs(5000, cfg, seed=3)
    for name in ("ransac-2pl", "ransac-3pl"):
        res = pg.refiners.get(name).refine(_problem_of(P, 4944))
        np.testing.assert_allclose(res.pose.t, P.t_gt[4944], atol=1e-9)
        np.testing.assert_allclose(res.pose.R, P.R_gt[4944], atol=1e-9)
        assert res.inliers.all()


def _problem_of(P, b):
    return pg.PairProblem(pg.PlaneSet(P.n1[b], P.d1[b]), pg.PlaneSet(P.n2[b], P.d2[b]), np.stack([np.arange(P.n1.shape[1])] * 2, 1),
                          pg.Pose(P.R0[b], P.t0[b]))


@pytest.mark.parametrize("sample_size", [2, 3])
@given(seed=seeds)
@settings(max_examples=40)
def test_exact_outlier_free_rank_3_data_gives_the_exact_pose(sample_size, seed):
    rng = rng_of(seed)
    M = int(rng.integers(3, 12))
    R, t = rotations(rng), translations(rng, scale=1.5)
    n1 = well_spread_normals(rng, M, min_sv_ratio=0.06)
    n2 = n1 @ R.T
    d1 = np.abs(n2 @ t) + rng.uniform(0.5, 4.0, M)
    d2 = d1 + n2 @ t
    R0, t0 = _initial(rng, R, t, deg=float(rng.uniform(0, 30)), trans=float(rng.uniform(0, 2)))
    res = pg.ransac_planes(R0, t0, n1, d1, n2, d2, options=pg.RansacOptions(sample_size=sample_size))
    np.testing.assert_allclose(res.R, R, atol=1e-8)
    np.testing.assert_allclose(res.t, t, atol=1e-8)
    assert res.inliers.all()
