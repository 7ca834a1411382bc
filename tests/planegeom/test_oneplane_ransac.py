"""Tests of planegeom.oneplane: the one-plane RANSAC driver (NOPE-SAC's refinement, analytic parts)."""

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

import planegeom as pg
import planegeom.synth
from tests.strategies import exact_correspondences, rng_of, rotations, seeds, translations, unit_vectors

FUSIONS = ("avg", "min-cost", "max-score", "soft")


def _perturbed(rng, R, t, max_deg=30.0, trans_std=0.3):
    axis = unit_vectors(rng)
    E = Rotation.from_rotvec(axis * np.radians(rng.uniform(2.0, max_deg))).as_matrix()
    return E @ R, t + rng.normal(0.0, trans_std, 3)


def _problem(rng, M=6):
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
    R0, t0 = _perturbed(rng, R, t)
    return R, t, R0, t0, n1, d1, n2, d2


def _run(R0, t0, n1, d1, n2, d2, valid=None, fusion="soft", **kw):
    return pg.oneplane_ransac(R0, t0, n1, d1, n2, d2, valid, options=pg.OnePlaneOptions(fusion=fusion), **kw)


# --- hypotheses, costs, scores ------------------------------------------------------------------------

@given(seed=seeds)
def test_hypotheses_are_initial_pose_then_one_plane_hypotheses(seed):
    rng = rng_of(seed)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng)
    res = _run(R0, t0, n1, d1, n2, d2)
    assert res.hyp_R.shape == (7, 3, 3) and res.hyp_t.shape == (7, 3)
    np.testing.assert_array_equal(res.hyp_R[0], R0)
    np.testing.assert_array_equal(res.hyp_t[0], t0)
    R_ref, t_ref = pg.one_plane_hypothesis(R0[None], t0[None], n1, d1, n2, d2)
    np.testing.assert_allclose(res.hyp_R[1:], R_ref, atol=1e-13)
    np.testing.assert_allclose(res.hyp_t[1:], t_ref, atol=1e-13)
    assert res.hyp_valid.all() and int(res.num_matches) == 6


def test_analytic_generator_matches_one_plane_hypothesis():
    rng = rng_of(3)
    R0, t0 = rotations(rng, (2,)), translations(rng, (2,))
    n1, n2 = unit_vectors(rng, (2, 4)), unit_vectors(rng, (2, 4))
    d1, d2 = rng.uniform(0.5, 3.0, (2, 2, 4))
    R, t = pg.analytic_hypotheses(R0, t0, n1, d1, n2, d2, np.ones((2, 4), bool))
    R_ref, t_ref = pg.one_plane_hypothesis(R0[:, None], t0[:, None], n1, d1, n2, d2)
    np.testing.assert_allclose(R, R_ref, atol=1e-13)
    np.testing.assert_allclose(t, t_ref, atol=1e-13)


@pytest.mark.parametrize("offset_eps", [0.0, 1e-5])
@given(seed=seeds)
def test_costs_are_plane_costs_of_the_hypotheses(offset_eps, seed):
    rng = rng_of(seed)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng)
    valid = np.array([True, True, False, True, True, True])
    res = pg.oneplane_ransac(R0, t0, n1, d1, n2, d2, valid, options=pg.OnePlaneOptions(offset_eps=offset_eps))
    cost_r, cost_t = pg.plane_costs(res.hyp_R, res.hyp_t, n1, d1, n2, d2, valid, offset_eps=offset_eps)
    assert res.cost_r.shape == (7, 6)
    np.testing.assert_allclose(res.cost_r, cost_r, atol=1e-12)
    np.testing.assert_allclose(res.cost_t, cost_t, atol=1e-12)


@given(seed=seeds)
def test_scores_are_a_distribution_over_valid_hypotheses(seed):
    rng = rng_of(seed)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=5)
    valid = rng.random(5) < 0.7
    res = _run(R0, t0, n1, d1, n2, d2, valid)
    np.testing.assert_array_equal(res.hyp_valid, np.concatenate([[True], valid]))
    for s in (res.score_r, res.score_t):
        assert s.shape == (6,)
        assert np.all(s >= 0)
        assert np.all(s[~res.hyp_valid] == 0)
        np.testing.assert_allclose(s.sum(), 1.0, atol=1e-12)


def test_soft_inlier_scorer_formula():
    rng = rng_of(4)
    cost_r, cost_t = rng.uniform(0.0, 0.5, (2, 4, 3))
    hyp_valid = np.array([True, True, False, True])
    corr_valid = np.array([True, False, True])
    sc = pg.SoftInlierScorer(rot_scale=0.2, trans_scale=0.3, temperature=0.5)
    s_r, s_t = sc(cost_r, cost_t, hyp_valid, corr_valid)
    for s, c, scale in ((s_r, cost_r, 0.2), (s_t, cost_t, 0.3)):
        count = (np.exp(-0.5 * (c / scale) ** 2) * corr_valid).sum(-1) / 0.5
        e = np.where(hyp_valid, np.exp(count - count[hyp_valid].max()), 0.0)
        np.testing.assert_allclose(s, e / e.sum(), atol=1e-12)


# --- small m (official rule) ----------------------------------------------------------------------------

@pytest.mark.parametrize("fusion", FUSIONS)
def test_no_match_returns_initial_pose(fusion):
    rng = rng_of(5)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)
    res = _run(R0, t0, n1, d1, n2, d2, np.zeros(4, bool), fusion)
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert int(res.num_matches) == 0
    res = _run(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), fusion=fusion)
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert res.hyp_R.shape == (1, 3, 3) and res.cost_r.shape == (1, 0)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_single_match_returns_its_hypothesis(fusion):
    rng = rng_of(6)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)
    valid = np.array([False, False, True, False])
    res = _run(R0, t0, n1, d1, n2, d2, valid, fusion)
    R_h, t_h = pg.one_plane_hypothesis(R0, t0, n1[2], d1[2], n2[2], d2[2])
    np.testing.assert_allclose(res.R, R_h, atol=1e-13)
    np.testing.assert_allclose(res.t, t_h, atol=1e-13)
    np.testing.assert_array_equal(res.R, res.hyp_R[3])
    np.testing.assert_array_equal(res.t, res.hyp_t[3])
    assert int(res.num_matches) == 1


@pytest.mark.parametrize("fusion", FUSIONS)
@given(seed=seeds)
@settings(max_examples=20)
def test_padding_equals_dropping(fusion, seed):
    rng = rng_of(seed)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=7)
    keep = np.array([True, False, True, True, False, True, True])
    pad = lambda x: np.where(keep if x.ndim == 1 else keep[:, None], x, 0.0)
    a = _run(R0, t0, pad(n1), pad(d1), pad(n2), pad(d2), keep, fusion)
    b = _run(R0, t0, n1[keep], d1[keep], n2[keep], d2[keep], fusion=fusion)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t, atol=1e-12)
    np.testing.assert_allclose(a.score_r[a.hyp_valid], b.score_r, atol=1e-12)
    np.testing.assert_allclose(a.cost_t[a.hyp_valid][:, keep], b.cost_t, atol=1e-12)


@given(seed=seeds)
@settings(max_examples=20)
def test_batching_equals_loop(seed):
    rng = rng_of(seed)
    B, M = 3, 5
    R0, t0 = rotations(rng, (B,)), translations(rng, (B,))
    n1, n2 = unit_vectors(rng, (B, M)), unit_vectors(rng, (B, M))
    d1, d2 = rng.uniform(0.5, 3.0, (2, B, M))
    valid = rng.random((B, M)) < 0.7
    valid[0] = False               # m = 0
    valid[1] = [True] + [False] * (M - 1)  # m = 1
    for fusion in FUSIONS:
        res = _run(R0, t0, n1, d1, n2, d2, valid, fusion)
        assert res.R.shape == (B, 3, 3) and res.hyp_R.shape == (B, M + 1, 3, 3) and res.cost_r.shape == (B, M + 1, M)
        for b in range(B):
            one = _run(R0[b], t0[b], n1[b], d1[b], n2[b], d2[b], valid[b], fusion)
            np.testing.assert_allclose(res.R[b], one.R, atol=1e-12)
            np.testing.assert_allclose(res.t[b], one.t, atol=1e-12)
            np.testing.assert_allclose(res.score_t[b], one.score_t, atol=1e-12)


# --- behaviour on data ------------------------------------------------------------------------------------

@given(seed=seeds)
@settings(max_examples=30)
def test_every_fusion_improves_the_initial_rotation_on_exact_data(seed):
    rng = rng_of(seed)
    R, t, R0, t0, n1, d1, n2, d2 = _problem(rng, M=8)
    err0 = pg.rotation_error_deg(R0, R)
    for fusion in FUSIONS:
        res = _run(R0, t0, n1, d1, n2, d2, fusion=fusion)
        assert pg.rotation_error_deg(res.R, R) < err0, fusion
        if fusion in ("min-cost", "max-score"):
            assert any(np.array_equal(res.R, h) for h in res.hyp_R[1:]), fusion
            assert any(np.array_equal(res.t, h) for h in res.hyp_t), fusion


def test_custom_generator_plugs_in():
    rng = rng_of(7)
    R, t, R0, t0, n1, d1, n2, d2 = _problem(rng, M=5)
    calls = []

    def ground_truth(R0_, t0_, n1_, d1_, n2_, d2_, valid_):
        calls.append(valid_.shape)
        M = valid_.shape[-1]
        return np.broadcast_to(R, valid_.shape[:-1] + (M, 3, 3)), np.broadcast_to(t, valid_.shape[:-1] + (M, 3))

    for fusion in FUSIONS:
        res = _run(R0, t0, n1, d1, n2, d2, fusion=fusion, generator=ground_truth)
        np.testing.assert_array_equal(res.hyp_R[1:], np.broadcast_to(R, (5, 3, 3)))
        assert res.cost_r[1:].max() <= 1e-12 and res.cost_t[1:].max() <= 1e-10
        if fusion in ("min-cost", "max-score"):
            np.testing.assert_array_equal(res.R, R)
            np.testing.assert_array_equal(res.t, t)
        else:
            assert pg.rotation_error_deg(res.R, R) < pg.rotation_error_deg(R0, R)
    assert calls == [(5,)] * 4


def test_generator_padding_rows_may_hold_anything():
    rng = rng_of(8)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)
    valid = np.array([True, False, True, True])

    def gen(*args):
        R, t = pg.analytic_hypotheses(*args)
        R, t = R.copy(), t.copy()
        R[1], t[1] = 0.0, np.nan
        return R, t

    a = _run(R0, t0, n1, d1, n2, d2, valid, generator=gen)
    b = _run(R0, t0, n1, d1, n2, d2, valid)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t, atol=1e-12)


def _bad_generators():
    def shape(fn):
        return lambda *a: fn(*pg.analytic_hypotheses(*a))
    def reflect(R, t):
        R = R.copy()
        R[0] = R[0] @ np.diag([1.0, 1.0, -1.0])
        return R, t
    def scale(R, t):
        return 1.01 * R, t
    def nan_t(R, t):
        t = t.copy()
        t[1, 0] = np.nan
        return R, t
    def nan_R(R, t):
        R = R.copy()
        R[1, 0, 0] = np.nan
        return R, t
    return {
        "R-missing-row": shape(lambda R, t: (R[:-1], t)),
        "t-wrong-trailing": shape(lambda R, t: (R, t[..., :2])),
        "R-flat": shape(lambda R, t: (R.reshape(-1, 9), t)),
        "reflection": shape(reflect),
        "not-orthonormal": shape(scale),
        "nan-translation": shape(nan_t),
        "nan-rotation": shape(nan_R),
    }


@pytest.mark.parametrize("kind", list(_bad_generators()))
def test_bad_generator_output_raises(kind):
    rng = rng_of(9)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)
    with pytest.raises(ValueError, match="generator"):
        _run(R0, t0, n1, d1, n2, d2, generator=_bad_generators()[kind])


def test_with_outliers_max_score_and_soft_reduce_median_rotation_error():
    cfg = pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.5, normal_noise_deg=1.0, offset_noise_m=0.02,
                               init_rot_noise_deg=10.0, init_trans_noise_m=0.5)
    P = pg.synth.random_pairs(200, cfg, seed=11)
    err0 = np.median(pg.rotation_error_deg(P.R0, P.R_gt))
    for fusion in ("max-score", "soft"):
        res = _run(P.R0, P.t0, P.n1, P.d1, P.n2, P.d2, fusion=fusion)
        assert np.median(pg.rotation_error_deg(res.R, P.R_gt)) < 0.75 * err0, fusion


def test_nearly_opposite_outlier_normal_is_handled():
    """E.g. a floor matched to a ceiling: the outlier must just get a low score, not abort the refinement."""
    n1 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    eps = 2e-6
    n2 = n1.copy()
    n2[0] = [np.sin(eps), 0.0, -np.cos(eps)]
    res = _run(np.eye(3), np.zeros(3), n1, np.ones(3), n2, np.ones(3))
    np.testing.assert_allclose(res.hyp_R[1].T @ res.hyp_R[1], np.eye(3), atol=1e-9)


def test_float32_input_is_accepted():
    rng = rng_of(10)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng)
    ref = _run(R0, t0, n1, d1, n2, d2)
    res = _run(*(np.asarray(x, np.float32) for x in (R0, t0, n1, d1, n2, d2)))
    np.testing.assert_allclose(res.R, ref.R, atol=1e-4)
    np.testing.assert_allclose(res.t, ref.t, atol=1e-4)


# --- options and bad input ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name, kwargs", [
    ("fusion", dict(fusion="median")),
    ("fusion", dict(fusion="Soft")),
    ("scorer", dict(scorer=3)),
    ("offset_eps", dict(offset_eps=-1e-5)),
    ("offset_eps", dict(offset_eps=np.nan)),
])
def test_options_validation(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.OnePlaneOptions(**kwargs)


def test_unknown_option_name_is_an_error():
    with pytest.raises(TypeError):
        pg.OnePlaneOptions(fusoin="avg")


@pytest.mark.parametrize("name, value", [("rot_scale", 0.0), ("rot_scale", np.inf), ("trans_scale", -0.1),
                                         ("temperature", np.nan), ("temperature", 0.0)])
def test_scorer_validation(name, value):
    with pytest.raises(ValueError, match=name):
        pg.SoftInlierScorer(**{name: value})


@pytest.mark.parametrize("kind", ["shape", "nan", "zero"])
def test_bad_scorer_output_raises(kind):
    rng = rng_of(12)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)

    def scorer(cost_r, cost_t, hyp_valid, corr_valid):
        s = np.full(hyp_valid.shape, 1.0 / hyp_valid.shape[-1])
        if kind == "shape":
            return s[..., :-1], s
        if kind == "nan":
            return s, np.full_like(s, np.nan)
        return np.zeros_like(s), s

    with pytest.raises(ValueError, match="scorer"):
        pg.oneplane_ransac(R0, t0, n1, d1, n2, d2, options=pg.OnePlaneOptions(fusion="soft", scorer=scorer))


def _bad_inputs():
    rng = rng_of(13)
    _, _, R0, t0, n1, d1, n2, d2 = _problem(rng, M=4)
    base = dict(R0=R0, t0=t0, n1=n1, d1=d1, n2=n2, d2=d2)
    zero_n, long_n, nan_n = n1.copy(), n2.copy(), n1.copy()
    zero_n[0] = 0.0
    long_n[1] *= 1.1
    nan_n[2, 1] = np.nan
    neg = d1.copy()
    neg[3] = -0.2
    return [
        ("R0", dict(base, R0=R0 @ np.diag([1.0, -1.0, 1.0]))),
        ("R0", dict(base, R0=2 * R0)),
        ("R0", dict(base, R0=R0[:, :2])),
        ("t0", dict(base, t0=t0[:2])),
        ("t0", dict(base, t0=np.full(3, np.inf))),
        ("n1", dict(base, n1=zero_n)),
        ("n1", dict(base, n1=nan_n)),
        ("n1", dict(base, n1=n1[:, :2])),
        ("n2", dict(base, n2=long_n)),
        ("n2", dict(base, n2=n2[:3])),
        ("d1", dict(base, d1=neg)),
        ("d2", dict(base, d2=np.zeros(4))),
        ("d2", dict(base, d2=d2[:2])),
        ("valid", dict(base, valid=np.ones(4, int))),
        ("valid", dict(base, valid=np.ones(3, bool))),
        ("options", dict(base, options={"fusion": "avg"})),
    ]


@pytest.mark.parametrize("name, kwargs", _bad_inputs(), ids=lambda x: x if isinstance(x, str) else "")
def test_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.oneplane_ransac(**kwargs)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_scoring_in_blocks_gives_the_same_bytes(fusion, monkeypatch):
    import importlib

    op = importlib.import_module("planegeom.oneplane_ransac")  # the module, not the function of that name
    rng = rng_of(11)
    B, M = 4, 9
    P = pg.synth.random_pairs(B, pg.synth.RandomPairsConfig(num_planes=M, outlier_ratio=0.4, normal_noise_deg=2.0), seed=4)
    valid = rng.random((B, M)) < 0.8
    args = (P.R0, P.t0, P.n1, P.d1, P.n2, P.d2, valid)
    full = pg.oneplane_ransac(*args, options=pg.OnePlaneOptions(fusion=fusion))
    monkeypatch.setattr(op, "COST_BLOCK", 2 * M * B)  # two hypotheses per block
    blocked = pg.oneplane_ransac(*args, options=pg.OnePlaneOptions(fusion=fusion, keep_costs=False))
    assert blocked.cost_r is None and blocked.cost_t is None
    for f in ("R", "t", "score_r", "score_t", "total_r", "total_t", "hyp_R", "hyp_t"):
        assert getattr(full, f).tobytes() == getattr(blocked, f).tobytes(), f


def test_the_refiners_memory_is_linear_in_the_number_of_matches():
    # The (M + 1) x M cost matrices took 361 MB at M = 3000.
    import tracemalloc

    p = pg.synth.random_pairs(1, pg.synth.RandomPairsConfig(num_planes=3000, outlier_ratio=0.5), seed=0).problems()[0]
    refiner = pg.refiners.get("oneplane-soft")
    tracemalloc.start()
    try:
        refiner.refine(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 60e6, f"{peak / 1e6:.0f} MB for 3000 matches"
