"""SparsePlanes' discrete optimiser: template and assignment recovery, KMSolver semantics, the score,
parity with a per-hypothesis Habitat-axes transcription of the original, pruning exactness, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

import planegeom as pg
from baselines.sparseplanes_discrete import (
    DiscreteOptions,
    SparsePlanesDiscreteRefiner,
    discrete_search,
    integer_costs,
    km_assignment,
    plane_distances,
    sparseplanes_discrete,
)
from planegeom.templates import load_templates
from tests.strategies import rng_of, seeds, unit_vectors

TEMPLATES = load_templates("mp3d")
UNIFORM = (np.full(32, 1 / 32), np.full(32, 1 / 32))


def _softmax(logits):
    e = np.exp(logits - logits.max())
    return e / e.sum()


def _scene_at(rng, gt: pg.Pose, N: int, *, emb_noise=0.2, spurious=0, dim=16):
    """N exact planes seen from both views of gt (shuffled in view 2, plus spurious view-2 planes), with
    per-plane embeddings plus view noise. Returns (planes1, planes2, true matches (N, 2) sorted by row)."""
    n1 = np.zeros((0, 3))
    d1 = np.zeros(0)
    while len(d1) < N:  # keep planes that both cameras see from the front with some margin
        n, d = unit_vectors(rng, (1,)), rng.uniform(1.0, 4.0, 1)
        if (d + (n @ gt.R.T) @ gt.t)[0] > 0.3:
            n1, d1 = np.vstack([n1, n]), np.r_[d1, d]
    n2 = n1 @ gt.R.T
    d2 = d1 + n2 @ gt.t
    code = rng.normal(size=(N, dim))
    e1 = code + emb_noise * rng.normal(size=code.shape)
    e2 = code + emb_noise * rng.normal(size=code.shape)
    perm = rng.permutation(N)
    n2, d2, e2 = n2[perm], d2[perm], e2[perm]
    if spurious:
        n2 = np.vstack([n2, unit_vectors(rng, (spurious,))])
        d2 = np.r_[d2, rng.uniform(1.0, 4.0, spurious)]
        e2 = np.vstack([e2, rng.normal(size=(spurious, dim))])
    truth = np.stack([perm, np.arange(N)], axis=1)
    return pg.PlaneSet(n1, d1, embeddings=e1), pg.PlaneSet(n2, d2, embeddings=e2), truth[np.argsort(truth[:, 0])]


def _problem(planes1, planes2, probs=UNIFORM, template_set="mp3d"):
    return pg.PairProblem(planes1, planes2, np.zeros((0, 2), np.int64), pg.Pose.identity(), template_probs=probs,
                          template_set=template_set)


@pytest.mark.parametrize("prior", ["uniform", "peaked"])
@pytest.mark.parametrize("ri, ti, spurious", [(5, 7, 0), (20, 13, 1), (0, 30, 2), (31, 0, 1)])
def test_exact_planes_at_a_template_give_that_template_and_the_true_assignment(ri, ti, spurious, prior):
    rng = rng_of(100 + ri + ti)
    planes1, planes2, truth = _scene_at(rng, TEMPLATES.pose(ri, ti), 6, spurious=spurious)
    if prior == "uniform":  # the geometry alone decides (nearby templates keep the same pairs at a larger D)
        probs = UNIFORM
    else:  # a classifier confident in the right bins, on noisy logits
        lr, lt = rng.normal(size=32), rng.normal(size=32)
        lr[ri] += 4.0
        lt[ti] += 4.0
        probs = (_softmax(lr), _softmax(lt))
    res = sparseplanes_discrete(_problem(planes1, planes2, probs))
    assert (res.rotation_index, res.translation_index) == (ri, ti)
    np.testing.assert_array_equal(res.assignment, truth)
    ref = TEMPLATES.pose(ri, ti)
    np.testing.assert_allclose(res.pose.R, ref.R, atol=1e-15)
    np.testing.assert_allclose(res.pose.t, ref.t, atol=1e-15)


def test_the_prior_decides_between_templates_that_keep_the_same_pairs():
    # Informative embeddings keep all true pairs under a neighbouring template too; the matched-distance
    # term (weight 0.432 / (N1 N2)) is then outweighed by a prior leaning towards the neighbour.
    rng = rng_of(101)
    ri, ti = 5, 7
    planes1, planes2, truth = _scene_at(rng, TEMPLATES.pose(ri, ti), 6)
    wrong = int(np.argsort(np.abs(TEMPLATES.quaternions_wxyz @ TEMPLATES.quaternions_wxyz[ri]))[-2])  # nearest bin
    lr = np.zeros(32)
    lr[wrong] = 1.0
    res = sparseplanes_discrete(_problem(planes1, planes2, (_softmax(lr), UNIFORM[1])))
    assert (res.rotation_index, res.translation_index) == (wrong, ti)
    np.testing.assert_array_equal(res.assignment, truth)


def test_scannet_templates_are_used_when_asked():
    T = load_templates("scannet")
    rng = rng_of(3)
    planes1, planes2, truth = _scene_at(rng, T.pose(9, 17), 6)
    res = sparseplanes_discrete(_problem(planes1, planes2, template_set="scannet"))
    assert (res.rotation_index, res.translation_index) == (9, 17)
    np.testing.assert_array_equal(res.assignment, truth)


def test_refiner_returns_template_pose_and_own_matches():
    rng = rng_of(4)
    planes1, planes2, truth = _scene_at(rng, TEMPLATES.pose(11, 2), 5, spurious=1)
    # Wrong candidate matches and a wrong initial pose: the discrete optimiser ignores both.
    prob = pg.PairProblem(planes1, planes2, np.array([[0, 5], [1, 4]]), pg.Pose.identity(), template_probs=UNIFORM)
    r = SparsePlanesDiscreteRefiner()
    res = r.refine(prob)
    np.testing.assert_allclose(res.pose.R, TEMPLATES.pose(11, 2).R, atol=1e-15)
    np.testing.assert_array_equal(res.matches, truth)
    assert res.status == "ok" and res.inliers is None
    again = r.refine(prob)  # deterministic to the byte
    assert again.pose.R.tobytes() == res.pose.R.tobytes() and again.matches.tobytes() == res.matches.tobytes()


def test_kept_pairs_follow_the_integer_threshold():
    # floor(1000 D) <= 300 is kept: D = 0.3005 gives 300 (kept), D = 0.3015 gives 301 (dropped).
    D = np.array([[0.3005, 0.9], [0.9, 0.3015]])
    np.testing.assert_array_equal(km_assignment(D), [[0, 0]])
    np.testing.assert_array_equal(integer_costs(D), [[300.0, 301.0], [301.0, 301.0]])
    # A looser threshold keeps both.
    np.testing.assert_array_equal(km_assignment(D, cost_threshold=301), [[0, 0], [1, 1]])
    assert DiscreteOptions().cost_threshold == 300 and DiscreteOptions(match_threshold=0.5).cost_threshold == 500


def test_costs_are_capped_before_the_hungarian():
    D = np.array([[0.10, 0.25], [0.25, 0.90]])
    # Uncapped, the Hungarian prefers the anti-diagonal (250 + 250 < 100 + 900) and keeps both pairs;
    # capped at 301, the diagonal (100 + 301) wins and only (0, 0) survives the threshold.
    r, c = linear_sum_assignment(np.floor(D * 1000))
    assert sorted(zip(r.tolist(), c.tolist())) == [(0, 1), (1, 0)]
    np.testing.assert_array_equal(km_assignment(D), [[0, 0]])


def test_rectangular_and_empty_assignments():
    D = np.array([[0.5, 0.05, 0.5], [0.02, 0.5, 0.5]])
    np.testing.assert_array_equal(km_assignment(D), [[0, 1], [1, 0]])
    np.testing.assert_array_equal(km_assignment(D.T), [[0, 1], [1, 0]])
    assert km_assignment(np.zeros((0, 3))).shape == (0, 2)


def test_score_formula_on_a_hand_computed_case():
    # One view-1 plane z = 2; view 2 holds z = 2.5 (theta 0, Delta 0.5, same embedding) and a plane with
    # an orthogonal embedding (E = sqrt(2) / 2, so D > 0.33: not kept). Identity hypothesis, no warp guard.
    n = np.array([[0.0, 0.0, 1.0]])
    n2 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    e1, e2 = np.array([[1.0, 0.0]]), np.array([[1.0, 0.0], [0.0, 1.0]])
    opts = DiscreteOptions(offset_eps=0.0)
    D = plane_distances(n, [2.0], e1, n2, [2.5, 2.0], e2, np.eye(3)[None], np.zeros((1, 3)), opts)
    np.testing.assert_allclose(D[0], [[0.28 * 0.5 / 4, 0.47 * np.sqrt(2) / 2]], atol=1e-15)
    res = discrete_search(n, [2.0], e1, n2, [2.5, 2.0], e2, np.eye(3)[None], np.zeros((1, 3)),
                          np.log([0.5]), np.log([0.25]), opts)
    # 0.311 * 1 + 0.166 ln 0.5 + 0.092 ln 0.25 - 0.432 * 0.035 / 2
    # = 0.311 - 0.1150624320 - 0.1275390812 - 0.00756 = 0.0608384868
    assert res.score == pytest.approx(0.0608384868, abs=1e-9)
    np.testing.assert_array_equal(res.assignment, [[0, 0]])


def test_equal_scores_keep_the_first_hypothesis():
    n, e = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0]])
    R = np.stack([np.eye(3)] * 3)
    t = np.zeros((3, 3))
    for prune in (True, False):
        opts = DiscreteOptions(prune=prune)
        res = discrete_search(n, [2.0], e, n, [2.0], e, R, t, np.zeros(3), np.zeros(3), opts)
        assert res.index == 0
        res = discrete_search(n, [2.0], e, n, [2.0], e, R, t, np.log([0.2, 0.4, 0.4]), np.zeros(3), opts)
        assert res.index == 1


def test_no_planes_give_the_top_template():
    rng = rng_of(5)
    lr, lt = rng.normal(size=32), rng.normal(size=32)
    probs = (_softmax(lr), _softmax(lt))
    e = pg.PlaneSet(np.array([[0.0, 0.0, 1.0]]), np.array([2.0]), embeddings=np.ones((1, 4)))
    empty = pg.PlaneSet(np.zeros((0, 3)), np.zeros(0))
    top = TEMPLATES.pose(int(np.argmax(lr)), int(np.argmax(lt)))
    for p1, p2 in ((empty, e), (e, empty), (empty, empty)):
        res = SparsePlanesDiscreteRefiner().refine(_problem(p1, p2, probs))
        np.testing.assert_array_equal(res.pose.R, top.R)
        np.testing.assert_array_equal(res.pose.t, top.t)
        assert res.matches.shape == (0, 2) and res.status == "no-planes"


def test_tied_probabilities_rank_in_index_order():
    empty = pg.PlaneSet(np.zeros((0, 3)), np.zeros(0))
    res = sparseplanes_discrete(_problem(empty, empty))
    assert (res.rotation_index, res.translation_index) == (0, 0)


def test_zero_probabilities_are_never_chosen():
    rng = rng_of(10)
    planes1, planes2, truth = _scene_at(rng, TEMPLATES.pose(5, 7), 5)
    p_r = np.zeros(32)
    p_r[[3, 4]] = 0.5  # the true rotation bin 5 has probability 0: log 0 = -inf
    res = sparseplanes_discrete(_problem(planes1, planes2, (p_r, UNIFORM[1])))
    assert res.rotation_index in (3, 4) and np.isfinite(res.score)
    # A zero weight on that term removes it, without 0 * -inf = NaN.
    res = sparseplanes_discrete(_problem(planes1, planes2, (p_r, UNIFORM[1])),
                                DiscreteOptions(score_weights=(0.311, 0.166, 0.0, -0.432)))
    assert (res.rotation_index, res.translation_index) == (5, 7) and np.isfinite(res.score)
    np.testing.assert_array_equal(res.assignment, truth)


def test_no_kept_pair_reports_no_matches():
    rng = rng_of(6)
    planes1, planes2, _ = _scene_at(rng, TEMPLATES.pose(1, 1), 3)
    far = pg.PlaneSet(planes2.normals, planes2.offsets, embeddings=np.eye(3) * 5)
    near = pg.PlaneSet(planes1.normals, planes1.offsets, embeddings=-np.eye(3))  # E = 1 everywhere: D > 0.47
    res = SparsePlanesDiscreteRefiner().refine(_problem(near, far))
    assert res.matches.shape == (0, 2) and res.status == "no-matches"


# --- parity with a per-hypothesis transcription of the original (Habitat axes, float64) -----------------

_F = np.array([1.0, -1.0, -1.0])
_W = np.array([0.311, 0.166, 0.092, -0.432])


def _reference(planes1, planes2, probs, templates=TEMPLATES):
    """The original loop: ranked translation bins outer, rotation bins inner; planes flipped to Habitat
    axes and warped with the general form p -> ((R p + t) . R p) / (|R p| + 1e-5)^2 R p; KMSolver as a
    scipy Hungarian on min(floor(1000 D), 301); score x . w with a strict >."""
    p_r, p_t = probs
    P1 = planes1.to_nd() * _F
    P2 = planes2.to_nd() * _F
    o2 = np.linalg.norm(P2, axis=1)
    v2 = P2 / o2[:, None]
    e1 = planes1.embeddings / np.linalg.norm(planes1.embeddings, axis=1, keepdims=True)
    e2 = planes2.embeddings / np.linalg.norm(planes2.embeddings, axis=1, keepdims=True)
    E = np.linalg.norm(e1[:, None] - e2[None], axis=-1) / 2
    best = (-np.inf, None, None)
    for ti in np.argsort(-p_t, kind="stable"):
        for ri in np.argsort(-p_r, kind="stable"):
            q = templates.quaternions_wxyz[ri]
            R = Rotation.from_quat(q / np.linalg.norm(q), scalar_first=True).as_matrix()
            t = templates.translations_habitat[ti]
            b = P1 @ R.T
            a = b + t
            W = ((a * b).sum(1) / (np.linalg.norm(b, axis=1) + 1e-5) ** 2)[:, None] * b
            o1 = np.linalg.norm(W, axis=1)
            v1 = W / o1[:, None]
            nTn = v1 @ v2.T
            offset = np.abs(o1[:, None] - o2[None])
            offset[nTn < 0] = (o1[:, None] + o2[None])[nTn < 0]
            theta = np.arccos(np.clip(np.abs(nTn), -1, 1))
            D = 0.47 * E + 0.25 * theta / np.pi + 0.28 * np.clip(offset, 0, 4) / 4
            c = (D * 1000).astype(int)
            A = np.zeros(D.shape)
            r, k = linear_sum_assignment(np.minimum(c, 301))
            keep = c[r, k] <= 300
            A[r[keep], k[keep]] = 1
            score = np.array([A.sum(), np.log(p_t[ti]), np.log(p_r[ri]), (D * A).mean()]) @ _W
            if score > best[0]:
                best = (score, (int(ri), int(ti)), np.argwhere(A))
    return best


def _confusable_scene(rng):
    """Planes along a few box directions with weak embeddings: many templates keep several pairs."""
    gt = TEMPLATES.pose(int(rng.integers(32)), int(rng.integers(32)))
    N1, N2 = int(rng.integers(2, 9)), int(rng.integers(2, 9))
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    n1 = axes[rng.integers(0, 5, N1)] + 0.05 * rng.normal(size=(N1, 3))
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    d1 = rng.uniform(0.5, 4.0, N1)
    n2 = n1[rng.integers(0, N1, N2)] @ gt.R.T + 0.1 * rng.normal(size=(N2, 3))
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    d2 = rng.uniform(0.5, 4.0, N2)
    e1 = np.ones((N1, 8)) + 0.15 * rng.normal(size=(N1, 8))
    e2 = np.ones((N2, 8)) + 0.15 * rng.normal(size=(N2, 8))
    probs = (_softmax(rng.normal(0, 0.5, 32)), _softmax(rng.normal(0, 0.5, 32)))
    return pg.PlaneSet(n1, d1, embeddings=e1), pg.PlaneSet(n2, d2, embeddings=e2), probs


@settings(max_examples=12)
@given(seeds)
def test_matches_the_per_hypothesis_reference_and_pruning_is_exact(seed):
    rng = rng_of(seed)
    planes1, planes2, probs = _confusable_scene(rng)
    score, (ri, ti), assignment = _reference(planes1, planes2, probs)
    prob = _problem(planes1, planes2, probs)
    for prune in (True, False):
        res = sparseplanes_discrete(prob, DiscreteOptions(prune=prune))
        assert (res.rotation_index, res.translation_index) == (ri, ti)
        np.testing.assert_array_equal(res.assignment, assignment)
        assert res.score == pytest.approx(score, abs=1e-9)
    assert sparseplanes_discrete(prob, DiscreteOptions(prune=False)).num_solved == 1024


def test_pruning_skips_hungarians_on_a_clear_case():
    rng = rng_of(7)
    planes1, planes2, truth = _scene_at(rng, TEMPLATES.pose(3, 4), 10, emb_noise=0.6)
    res = sparseplanes_discrete(_problem(planes1, planes2))
    assert res.num_solved < 1024
    np.testing.assert_array_equal(res.assignment, truth)


def test_frames_do_not_change_the_distances():
    # theta and Delta from OpenCV-axes planes and poses equal those from the Habitat-flipped ones.
    rng = rng_of(8)
    planes1, planes2, _ = _scene_at(rng, TEMPLATES.pose(2, 9), 4, spurious=2)
    poses = TEMPLATES.all_poses()
    R, t = poses.R.reshape(-1, 3, 3), poses.t.reshape(-1, 3)
    Fm = np.diag(_F)
    D_cv = plane_distances(planes1.normals, planes1.offsets, planes1.embeddings, planes2.normals, planes2.offsets,
                           planes2.embeddings, R, t)
    D_h = plane_distances(planes1.normals * _F, planes1.offsets, planes1.embeddings, planes2.normals * _F,
                          planes2.offsets, planes2.embeddings, Fm @ R @ Fm, t * _F)
    np.testing.assert_allclose(D_cv, D_h, atol=1e-14)


# --- bad input ---------------------------------------------------------------------------------------------

def test_missing_embeddings_and_probabilities_are_errors():
    rng = rng_of(9)
    planes1, planes2, _ = _scene_at(rng, TEMPLATES.pose(0, 0), 3)
    bare = pg.PlaneSet(planes1.normals, planes1.offsets)
    with pytest.raises(ValueError, match="planes1.embeddings"):
        sparseplanes_discrete(_problem(bare, planes2))
    with pytest.raises(ValueError, match="planes2.embeddings"):
        sparseplanes_discrete(_problem(planes1, pg.PlaneSet(planes2.normals, planes2.offsets)))
    with pytest.raises(ValueError, match="template_probs"):
        SparsePlanesDiscreteRefiner().refine(_problem(planes1, planes2, None))


def test_bad_embeddings_and_shapes_are_errors():
    n, d = np.array([[0.0, 0.0, 1.0]]), np.array([2.0])
    I, z = np.eye(3)[None], np.zeros((1, 3))
    with pytest.raises(ValueError, match="e1, e2: embedding sizes differ"):
        plane_distances(n, d, np.ones((1, 4)), n, d, np.ones((1, 5)), I, z)
    with pytest.raises(ValueError, match="e1: zero embedding"):
        plane_distances(n, d, np.zeros((1, 4)), n, d, np.ones((1, 4)), I, z)
    with pytest.raises(ValueError, match="e2: expected shape"):
        plane_distances(n, d, np.ones((1, 4)), n, d, np.ones((2, 4)), I, z)
    with pytest.raises(ValueError, match="R, t"):
        plane_distances(n, d, np.ones((1, 4)), n, d, np.ones((1, 4)), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="n1: expected unit vectors"):
        plane_distances(2 * n, d, np.ones((1, 4)), n, d, np.ones((1, 4)), I, z)
    with pytest.raises(ValueError, match="d2: expected positive"):
        plane_distances(n, d, np.ones((1, 4)), n, -d, np.ones((1, 4)), I, z)
    with pytest.raises(ValueError, match="R: not orthonormal"):
        plane_distances(n, d, np.ones((1, 4)), n, d, np.ones((1, 4)), 2 * I, z)
    with pytest.raises(ValueError, match="log_p_t, log_p_r"):
        discrete_search(n, d, np.ones((1, 4)), n, d, np.ones((1, 4)), I, z, np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError, match="log_p_t, log_p_r"):
        discrete_search(n, d, np.ones((1, 4)), n, d, np.ones((1, 4)), I, z, np.array([np.nan]), np.zeros(1))
    with pytest.raises(ValueError, match="D: expected one matrix"):
        km_assignment(np.zeros((2, 2, 2)))


@pytest.mark.parametrize("kwargs, match", [
    ({"match_threshold": 1.5}, "match_threshold"),
    ({"score_weights": (1.0, 2.0)}, "score_weights"),
    ({"embedding_weight": -0.1}, "embedding_weight"),
    ({"offset_clamp_m": 0.0}, "offset_clamp_m"),
    ({"prune": 1}, "prune"),
])
def test_bad_options_are_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DiscreteOptions(**kwargs)
