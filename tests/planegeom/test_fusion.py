"""Tests of planegeom.fusion: Avg, Soft, Min-Cost and Max-Score fusion of pose hypotheses."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from tests.strategies import rng_of, rotations, seeds, translations


def _near(rng, K, spread_deg=20.0):
    """K rotations within spread_deg of a random one (a well-defined chordal mean), and K translations."""
    center = rotations(rng)
    axes = rng.standard_normal((K, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    small = Rotation.from_rotvec(axes * np.radians(rng.uniform(0, spread_deg, (K, 1)))).as_matrix()
    return small @ center, translations(rng, (K,))


def _fuse_all(R, t, **kw):
    K = R.shape[-3]
    s = np.full(R.shape[:-2], 1.0 / K)
    c = np.zeros(R.shape[:-2])
    return {
        "avg": pg.fuse_avg(R, t, **kw),
        "soft": pg.fuse_soft(R, t, s, s, **kw),
        "min-cost": pg.fuse_min_cost(R, t, c, c, **kw),
        "max-score": pg.fuse_max_score(R, t, s, s, **kw),
    }


@given(seed=seeds)
def test_identical_hypotheses_are_returned(seed):
    rng = rng_of(seed)
    R1, t1 = rotations(rng), translations(rng)
    R = np.broadcast_to(R1, (5, 3, 3))
    t = np.broadcast_to(t1, (5, 3))
    for name, (Rf, tf) in _fuse_all(R, t).items():
        np.testing.assert_allclose(Rf, R1, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(tf, t1, atol=1e-12, err_msg=name)


@given(seed=seeds)
def test_avg_is_uniform_rotation_mean_and_mean_translation(seed):
    rng = rng_of(seed)
    R, t = _near(rng, 6)
    Rf, tf = pg.fuse_avg(R, t)
    np.testing.assert_allclose(Rf, pg.rotation_mean(R), atol=1e-12)
    np.testing.assert_allclose(Rf, pg.rotation_mean(R, np.full(6, 1 / 6)), atol=1e-12)
    np.testing.assert_allclose(tf, t.mean(axis=0), atol=1e-12)


@given(seed=seeds)
def test_soft_is_score_weighted_mean(seed):
    rng = rng_of(seed)
    R, t = _near(rng, 5)
    s_r, s_t = rng.uniform(0.0, 3.0, (2, 5))
    Rf, tf = pg.fuse_soft(R, t, s_r, s_t)
    np.testing.assert_allclose(Rf, pg.rotation_mean(R, s_r), atol=1e-12)
    np.testing.assert_allclose(tf, (s_t / s_t.sum()) @ t, atol=1e-12)


@given(seed=seeds)
def test_soft_with_one_hot_scores_selects_that_hypothesis(seed):
    rng = rng_of(seed)
    R, t = rotations(rng, (6,)), translations(rng, (6,))
    i, j = rng.integers(0, 6, 2)
    Rf, tf = pg.fuse_soft(R, t, np.eye(6)[i], np.eye(6)[j])
    np.testing.assert_allclose(Rf, R[i], atol=1e-12)
    np.testing.assert_allclose(tf, t[j], atol=1e-12)


@given(seed=seeds)
def test_avg_and_soft_are_invariant_to_hypothesis_order(seed):
    rng = rng_of(seed)
    R, t = _near(rng, 7)
    s_r, s_t = rng.uniform(0.1, 1.0, (2, 7))
    p = rng.permutation(7)
    for a, b in ((pg.fuse_avg(R, t), pg.fuse_avg(R[p], t[p])),
                 (pg.fuse_soft(R, t, s_r, s_t), pg.fuse_soft(R[p], t[p], s_r[p], s_t[p]))):
        np.testing.assert_allclose(a[0], b[0], atol=1e-12)
        np.testing.assert_allclose(a[1], b[1], atol=1e-12)


@given(seed=seeds)
def test_avg_and_soft_do_not_depend_on_quaternion_signs(seed):
    """Hypotheses built from q and from -q (the official output's sign is arbitrary) fuse alike."""
    rng = rng_of(seed)
    R, t = _near(rng, 6)
    q = pg.matrix_to_quat_wxyz(R)
    flipped = q * np.where(rng.random(6) < 0.5, -1.0, 1.0)[:, None]
    R_flip = pg.quat_wxyz_to_matrix(flipped)
    s = rng.uniform(0.1, 1.0, 6)
    np.testing.assert_allclose(pg.fuse_avg(R_flip, t)[0], pg.fuse_avg(R, t)[0], atol=1e-12)
    np.testing.assert_allclose(pg.fuse_soft(R_flip, t, s, s)[0], pg.fuse_soft(R, t, s, s)[0], atol=1e-12)


def test_fused_mean_is_a_proper_rotation():
    rng = rng_of(9)
    R, t = rotations(rng, (8,)), translations(rng, (8,))  # widely spread hypotheses
    for Rf, _ in (pg.fuse_avg(R, t), pg.fuse_soft(R, t, rng.random(8), rng.random(8))):
        np.testing.assert_allclose(Rf.T @ Rf, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rf) > 0


def test_min_cost_picks_rotation_and_translation_independently():
    rng = rng_of(1)
    R, t = rotations(rng, (4,)), translations(rng, (4,))
    cost_r = np.array([[3.0, 1.0], [0.5, 0.4], [2.0, 2.0], [1.0, 1.0]])   # row 1 has the least total
    cost_t = np.array([[1.0, 1.0], [1.0, 2.0], [1.0, 0.5], [0.2, 2.0]])   # row 2 has the least total
    Rf, tf, i_r, i_t = pg.fuse_min_cost(R, t, cost_r, cost_t, return_index=True)
    assert (int(i_r), int(i_t)) == (1, 2)
    np.testing.assert_array_equal(Rf, R[1])
    np.testing.assert_array_equal(tf, t[2])
    # totals (..., K) work the same
    Rf2, tf2 = pg.fuse_min_cost(R, t, cost_r.sum(-1), cost_t.sum(-1))
    np.testing.assert_array_equal(Rf2, R[1])
    np.testing.assert_array_equal(tf2, t[2])


def test_max_score_picks_rotation_and_translation_independently():
    rng = rng_of(2)
    R, t = rotations(rng, (4,)), translations(rng, (4,))
    Rf, tf, i_r, i_t = pg.fuse_max_score(R, t, [0.1, 0.2, 0.6, 0.1], [0.7, 0.1, 0.1, 0.1], return_index=True)
    assert (int(i_r), int(i_t)) == (2, 0)
    np.testing.assert_array_equal(Rf, R[2])
    np.testing.assert_array_equal(tf, t[0])


def test_ties_go_to_lowest_index():
    rng = rng_of(3)
    R, t = rotations(rng, (5,)), translations(rng, (5,))
    cost = np.array([2.0, 1.0, 1.0, 3.0, 1.0])
    score = np.array([0.1, 0.3, 0.1, 0.3, 0.2])
    *_, i_r, i_t = pg.fuse_min_cost(R, t, cost, cost, return_index=True)
    assert (int(i_r), int(i_t)) == (1, 1)
    *_, i_r, i_t = pg.fuse_max_score(R, t, score, score, return_index=True)
    assert (int(i_r), int(i_t)) == (1, 1)
    valid = np.array([True, False, True, True, True])  # the tie winner masked: the next tied row wins
    *_, i_r, _ = pg.fuse_min_cost(R, t, cost, cost, valid, return_index=True)
    assert int(i_r) == 2
    *_, i_r, _ = pg.fuse_max_score(R, t, score, score, valid, return_index=True)
    assert int(i_r) == 3


@given(seed=seeds)
def test_valid_mask_excludes_rows(seed):
    rng = rng_of(seed)
    R, t = _near(rng, 6)
    valid = np.array([True, False, True, True, False, True])
    s_r, s_t = rng.uniform(0.1, 1.0, (2, 6))
    # masked rows carry the best cost / score, but must not be chosen
    cost = rng.uniform(1.0, 2.0, 6)
    cost[~valid] = 0.0
    score = rng.uniform(0.0, 1.0, 6)
    score[~valid] = 10.0
    a = pg.fuse_avg(R, t, valid)
    b = pg.fuse_avg(R[valid], t[valid])
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], atol=1e-12)
    a = pg.fuse_soft(R, t, s_r, s_t, valid)
    b = pg.fuse_soft(R[valid], t[valid], s_r[valid], s_t[valid])
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], atol=1e-12)
    idx = np.flatnonzero(valid)
    *_, i_r, i_t = pg.fuse_min_cost(R, t, cost, cost, valid, return_index=True)
    assert int(i_r) == int(i_t) == idx[np.argmin(cost[valid])]
    *_, i_r, i_t = pg.fuse_max_score(R, t, score, score, valid, return_index=True)
    assert int(i_r) == int(i_t) == idx[np.argmax(score[valid])]


@given(seed=seeds)
def test_batched_fusion_equals_loop(seed):
    rng = rng_of(seed)
    B, K, M = 3, 4, 5
    R = np.stack([_near(rng, K)[0] for _ in range(B)])
    t = translations(rng, (B, K))
    valid = rng.random((B, K)) < 0.7
    valid[:, 0] = True
    s_r, s_t = rng.uniform(0.1, 1.0, (2, B, K))
    c_r, c_t = rng.uniform(0.0, 1.0, (2, B, K, M))
    out = {
        "avg": pg.fuse_avg(R, t, valid),
        "soft": pg.fuse_soft(R, t, s_r, s_t, valid),
        "min-cost": pg.fuse_min_cost(R, t, c_r, c_t, valid, return_index=True),
        "max-score": pg.fuse_max_score(R, t, s_r, s_t, valid, return_index=True),
    }
    for b in range(B):
        one = {
            "avg": pg.fuse_avg(R[b], t[b], valid[b]),
            "soft": pg.fuse_soft(R[b], t[b], s_r[b], s_t[b], valid[b]),
            "min-cost": pg.fuse_min_cost(R[b], t[b], c_r[b], c_t[b], valid[b], return_index=True),
            "max-score": pg.fuse_max_score(R[b], t[b], s_r[b], s_t[b], valid[b], return_index=True),
        }
        for name in out:
            for x, y in zip(out[name], one[name]):
                np.testing.assert_allclose(x[b], y, atol=1e-12, err_msg=name)


def test_return_index_shapes_and_default():
    rng = rng_of(4)
    R, t = rotations(rng, (2, 3)), translations(rng, (2, 3))
    c = rng.random((2, 3))
    res = pg.fuse_min_cost(R, t, c, c)
    assert len(res) == 2 and res[0].shape == (2, 3, 3) and res[1].shape == (2, 3)
    res = pg.fuse_max_score(R, t, c, c, return_index=True)
    assert len(res) == 4 and res[2].shape == (2,) and res[3].shape == (2,)
    np.testing.assert_array_equal(res[2], np.argmax(c, axis=-1))


def test_float32_input_is_accepted():
    rng = rng_of(5)
    R, t = _near(rng, 4)
    s = rng.random(4)
    R32, t32, s32 = R.astype(np.float32), t.astype(np.float32), s.astype(np.float32)
    for a, b in ((pg.fuse_avg(R32, t32), pg.fuse_avg(R, t)),
                 (pg.fuse_soft(R32, t32, s32, s32), pg.fuse_soft(R, t, s, s)),
                 (pg.fuse_min_cost(R32, t32, s32, s32), pg.fuse_min_cost(R, t, s, s)),
                 (pg.fuse_max_score(R32, t32, s32, s32), pg.fuse_max_score(R, t, s, s))):
        np.testing.assert_allclose(a[0], b[0], atol=1e-5)
        np.testing.assert_allclose(a[1], b[1], atol=1e-5)


# --- bad input --------------------------------------------------------------------------------------

def _common_bad():
    rng = rng_of(6)
    R, t = rotations(rng, (3,)), translations(rng, (3,))
    refl = R.copy()
    refl[1] = refl[1] @ np.diag([1.0, 1.0, -1.0])
    skew = R.copy()
    skew[0] = skew[0] + 1e-3
    t_nan = t.copy()
    t_nan[2, 0] = np.nan
    return R, t, [
        ("R", dict(R=refl, t=t)),
        ("R", dict(R=skew, t=t)),
        ("R", dict(R=R[0], t=t[0])),
        ("R", dict(R=R[:, :2], t=t)),
        ("R", dict(R=R[:2], t=t)),
        ("R", dict(R=np.zeros((0, 3, 3)), t=np.zeros((0, 3)))),
        ("t", dict(R=R, t=t[:, :2])),
        ("t", dict(R=R, t=t_nan)),
        ("valid", dict(R=R, t=t, valid=np.zeros(3, bool))),
        ("valid", dict(R=R, t=t, valid=np.array([1, 0, 1]))),
        ("valid", dict(R=R, t=t, valid=np.ones(4, bool))),
    ]


def _bad(fn):
    R, t, cases = _common_bad()
    good = np.array([0.2, 0.3, 0.5])
    extra = {}
    if fn is pg.fuse_soft or fn is pg.fuse_max_score:
        extra = dict(score_r=good, score_t=good)
        more = [
            ("score_r", dict(R=R, t=t, score_r=np.array([0.2, np.nan, 0.5]), score_t=good)),
            ("score_t", dict(R=R, t=t, score_r=good, score_t=np.ones(4))),
        ]
        if fn is pg.fuse_soft:
            more += [("score_r", dict(R=R, t=t, score_r=np.array([0.2, -0.1, 0.5]), score_t=good)),
                     ("score_t", dict(R=R, t=t, score_r=good, score_t=np.zeros(3)))]
        else:
            more += [("score_r", dict(R=R, t=t, score_r=np.ones((3, 2)), score_t=good))]
    elif fn is pg.fuse_min_cost:
        extra = dict(cost_r=good, cost_t=good)
        more = [
            ("cost_r", dict(R=R, t=t, cost_r=np.array([0.2, np.inf, 0.5]), cost_t=good)),
            ("cost_t", dict(R=R, t=t, cost_r=good, cost_t=np.ones(4))),
            ("cost_t", dict(R=R, t=t, cost_r=good, cost_t=np.ones((4, 2)))),
        ]
    else:
        more = []
    return [(name, dict(extra, **kw)) for name, kw in cases] + more


ids = lambda x: x if isinstance(x, str) else ""


_FUSERS = [pg.fuse_avg, pg.fuse_soft, pg.fuse_min_cost, pg.fuse_max_score]


@pytest.mark.parametrize("fn, name, kwargs", [(fn, name, kw) for fn in _FUSERS for name, kw in _bad(fn)],
                         ids=lambda x: x.__name__ if callable(x) else (x if isinstance(x, str) else ""))
def test_bad_input_raises_value_error_naming_argument(fn, name, kwargs):
    with pytest.raises(ValueError, match=name):
        fn(**kwargs)
