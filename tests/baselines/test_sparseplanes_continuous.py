"""SparsePlanes' continuous optimiser (replica): the cost at ground truth, equality with a Habitat-axes
transcription of the original (value and solver path), recovery on the box room, small and degenerate sets,
bad input. The Jacobian is scipy's 2-point finite difference (the replica), so there is no gradient to check."""

import numpy as np
import pytest
from hypothesis import given
from scipy.optimize import least_squares
from scipy.special import huber

import planegeom as pg
from baselines.plane_sift import PlaneSiftOptions, problem_keypoint_matches
from baselines.sparseplanes_continuous import (
    ContinuousObjective,
    ContinuousOptions,
    SparsePlanesExactRefiner,
    rotation_to_vec6d,
    sparseplanes_continuous,
    vec6d_to_rotation,
)
from planegeom.camera import MP3D_K
from tests.image_pairs import box_room_pair
from tests.strategies import exact_correspondences, rng_of, rotations, seeds

FAST = PlaneSiftOptions(pixels_per_metre=100.0)
_F = np.array([1.0, -1.0, -1.0])


def _exact_keypoints(rng, R, t, n1, d1, K=MP3D_K, per_plane=8):
    """Float pixel matches of points on each plane that both cameras see in front (exact, not rounded)."""
    Kinv = np.linalg.inv(K)
    out = []
    for i in range(len(d1)):
        px = rng.uniform([0, 0], [640, 480], (4096, 2))
        rays = np.c_[px, np.ones(len(px))] @ Kinv.T
        with np.errstate(divide="ignore"):
            X1 = (d1[i] / (rays @ n1[i]))[:, None] * rays
        X2 = X1 @ R.T + t
        ok = np.flatnonzero((X1[:, 2] > 0.1) & (X2[:, 2] > 0.1))[:per_plane]
        assert len(ok) == per_plane
        q = X2[ok] @ K.T
        out.append((px[ok], q[:, :2] / q[:, 2:]))
    return out


def _visible_scene(rng, M):
    """(R, t, n1, d1, n2, d2): M exact planes facing camera 1 (normal within ~37 degrees of the optical
    axis) under a moderate relative pose, so that both cameras see a part of each plane."""
    from scipy.spatial.transform import Rotation

    axis = rng.standard_normal(3)
    R = Rotation.from_rotvec(np.radians(rng.uniform(5, 20)) * axis / np.linalg.norm(axis)).as_matrix()
    t = rng.normal(0, 0.3, 3)
    n1 = np.zeros((0, 3))
    while len(n1) < M:
        n = rng.normal(0, 0.3, 3) + [0.0, 0.0, 1.0]
        n /= np.linalg.norm(n)
        if n[2] > 0.8:
            n1 = np.vstack([n1, n])
    d1 = rng.uniform(1.5, 4.0, M)
    n2 = n1 @ R.T
    d2 = d1 + n2 @ t
    assert np.all(d2 > 0.3)
    return R, t, n1, d1, n2, d2


def _x(R, t, d1, d2):
    return np.concatenate([rotation_to_vec6d(R), t, d1, d2])


def _perturb(rng, R, t, deg=5.0, metres=0.3):
    from scipy.spatial.transform import Rotation

    axis = rng.standard_normal(3)
    return Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix() @ R, t + rng.normal(0, metres, 3)


# --- a transcription of the original cost in Habitat axes ---------------------------------------------------

def _habitat_cost(xh, n1, n2, keypoints, K, R0h, delta=0.01, lam=1.0):
    """SparsePlanes' scalar cost as written there: 6D -> R by Gram-Schmidt, plane vectors d n flipped to
    Habitat axes and warped with the general form (1 + t . Rp / |Rp|^2) Rp, Huber on the distances,
    keypoints lifted in OpenCV axes then flipped, the mean 3D distance, the geodesic angle to R0."""
    M = len(n1)
    a1, a2 = xh[:3], xh[3:6]
    b1 = a1 / np.linalg.norm(a1)
    b2 = a2 - b1.dot(a2) * b1
    b2 = b2 / np.linalg.norm(b2)
    R = np.vstack([b1, b2, np.cross(b1, b2)]).T
    T, o1, o2 = xh[6:9], xh[9:9 + M], xh[9 + M:]
    P1 = ((o1[:, None] * n1) * _F).T
    P2 = ((o2[:, None] * n2) * _F).T
    Rx = R @ P1
    warped = (T @ Rx / np.linalg.norm(Rx, axis=0) ** 2 + 1) * Rx
    err = huber(delta, np.linalg.norm(warped - P2, axis=0)).sum()
    X1s, X2s = [], []
    Kinv = np.linalg.inv(K)
    for i, (px1, px2) in enumerate(keypoints or []):
        r1, r2 = np.c_[px1, np.ones(len(px1))] @ Kinv.T, np.c_[px2, np.ones(len(px2))] @ Kinv.T
        X1s.append((o1[i] / (r1 @ n1[i]))[:, None] * r1 * _F)
        X2s.append((o2[i] / (r2 @ n2[i]))[:, None] * r2 * _F)
    if X1s:
        X1, X2 = np.vstack(X1s), np.vstack(X2s)
        err += np.linalg.norm(X1 @ R.T + T - X2, axis=1).mean()
    cos = np.clip((np.trace(R.T @ R0h) - 1) / 2, -1, 1)
    return err + lam * abs(np.arccos(cos))


def _to_habitat(x):
    """x in OpenCV axes -> the original's variables: R_h = F R F flips the columns' entries (column 2 also
    changes sign), t_h = F t; offsets are unchanged."""
    xh = x.copy()
    xh[0:3] *= _F
    xh[3:6] *= -_F
    xh[6:9] *= _F
    return xh


@given(seeds)
def test_cost_equals_the_habitat_axes_transcription(seed):
    rng = rng_of(seed)
    M = int(rng.integers(1, 5))
    R, t, n1, d1, n2, d2 = _visible_scene(rng, M)
    kp = _exact_keypoints(rng, R, t, n1, d1, per_plane=int(rng.integers(1, 6)))
    R0 = rotations(rng)
    f = ContinuousObjective(R0, n1, n2, kp, MP3D_K)
    Fm = np.diag(_F)
    for _ in range(3):
        x = _x(*_perturb(rng, R, t, 20.0, 1.0), d1 + rng.normal(0, 0.2, M), d2 + rng.normal(0, 0.2, M))
        x[:6] += rng.normal(0, 0.1, 6)  # the 6D vector need not be orthonormal
        ref = _habitat_cost(_to_habitat(x), n1, n2, kp, MP3D_K, Fm @ R0 @ Fm)
        assert f(x) == pytest.approx(ref, rel=1e-12, abs=1e-13)
        np.testing.assert_allclose(Fm @ vec6d_to_rotation(x[:6]) @ Fm, vec6d_to_rotation(_to_habitat(x)[:6]), atol=1e-15)


def _perturbed_problem(rng):
    """(R0, t0, n1, d1, n2, d2, keypoints, x0): three exact planes with keypoints, and a perturbed start."""
    R, t, n1, d1, n2, d2 = _visible_scene(rng, 3)
    kp = _exact_keypoints(rng, R, t, n1, d1)
    R0, t0 = _perturb(rng, R, t)
    return R0, t0, n1, d1, n2, d2, kp, _x(R0, t0, d1, d2)


def test_solver_path_is_the_same_in_both_frames():
    # The same cost fed Habitat-axes data (normals and rays flipped with F, R0 -> F R0 F) and solved in
    # the original's variables follows the OpenCV path exactly: the frame change is a sign change of
    # variables that scipy's trust-region and finite-difference steps follow bit for bit.
    rng = rng_of(1)
    R0, t0, n1, d1, n2, d2, kp, x0 = _perturbed_problem(rng)
    Fm = np.diag(_F)
    assert np.all(x0 != 0)  # at 0 scipy steps towards +1 in both frames, which would not mirror
    flip = _to_habitat(np.ones_like(x0))
    f_h = ContinuousObjective(Fm @ R0 @ Fm, n1 * _F, n2 * _F, kp, MP3D_K @ Fm)  # rays F K^-1 u
    ref = least_squares(lambda xh: [f_h(xh)], flip * x0, max_nfev=60)
    res = sparseplanes_continuous(R0, t0, n1, d1, n2, d2, keypoints=kp, options=ContinuousOptions(max_nfev=60))
    assert res.nfev == ref.nfev
    np.testing.assert_array_equal(flip * np.concatenate([rotation_to_vec6d(res.R), res.t, res.offsets1, res.offsets2]),
                                  np.concatenate([rotation_to_vec6d(vec6d_to_rotation(ref.x[:6])), ref.x[6:]]))


def test_solver_path_matches_the_transcription_without_the_rotation_prior():
    # With lambda_R = 0 the independent Habitat-axes transcription and the replica follow the same path
    # (to rounding). With the prior they do not: at R = R0 the angle's argument is 1 - O(1e-16), where
    # arccos turns last-bit differences into 1e-8 changes that the finite differences amplify, so no two
    # implementations (the original included) share a path there.
    rng = rng_of(11)
    R0, t0, n1, d1, n2, d2, kp, x0 = _perturbed_problem(rng)
    Fm = np.diag(_F)
    opts = ContinuousOptions(rot_prior_weight=0.0, max_nfev=100)
    ref = least_squares(lambda xh: [_habitat_cost(xh, n1, n2, kp, MP3D_K, Fm @ R0 @ Fm, lam=0.0)], _to_habitat(x0),
                        max_nfev=100)
    res = sparseplanes_continuous(R0, t0, n1, d1, n2, d2, keypoints=kp, options=opts)
    assert res.nfev == ref.nfev
    np.testing.assert_allclose(Fm @ res.R @ Fm, vec6d_to_rotation(ref.x[:6]), atol=1e-7)
    np.testing.assert_allclose(_F * res.t, ref.x[6:9], atol=1e-7)


def test_cost_terms_vanish_at_ground_truth():
    rng = rng_of(2)
    R, t, n1, d1, n2, d2 = _visible_scene(rng, 4)
    kp = _exact_keypoints(rng, R, t, n1, d1)
    x = _x(R, t, d1, d2)
    assert ContinuousObjective(R, n1, n2, kp)(x) < 1e-7  # arccos at 1 - 1e-16 is ~1e-8
    R0 = _perturb(rng, R, t, deg=7.0)[0]
    expected = np.radians(pg.rotation_error_deg(R, R0))
    assert ContinuousObjective(R0, n1, n2, kp)(x) == pytest.approx(expected, abs=1e-7)  # the prior alone
    assert ContinuousObjective(R0, n1, n2, kp, rot_prior_weight=0.0)(x) < 1e-7
    # Moving one offset breaks both the plane term and the point term.
    off = x.copy()
    off[9] += 0.05
    assert ContinuousObjective(R, n1, n2, None)(off) > 1e-4 and ContinuousObjective(R, n1, n2, kp)(off) > 1e-3


def test_without_keypoints_the_point_term_is_zero():
    rng = rng_of(3)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 3)
    R0 = rotations(rng)
    x = _x(*_perturb(rng, R, t, 10.0, 0.5), d1, d2)
    Fm = np.diag(_F)
    assert ContinuousObjective(R0, n1, n2, None)(x) == pytest.approx(
        _habitat_cost(_to_habitat(x), n1, n2, None, MP3D_K, Fm @ R0 @ Fm), rel=1e-12)
    empty = [(np.zeros((0, 2)), np.zeros((0, 2)))] * 3
    assert ContinuousObjective(R0, n1, n2, empty)(x) == ContinuousObjective(R0, n1, n2, None)(x)


def test_keypoints_behind_a_plane_are_dropped():
    n = np.array([[0.0, 1.0, 0.0]])  # the floor: only pixels below the horizon (row > 240) see it
    kp = [(np.array([[320.0, 400.0], [320.0, 100.0]]), np.array([[320.0, 400.0], [320.0, 400.0]]))]
    assert ContinuousObjective(np.eye(3), n, n, kp).num_keypoints == 1


@given(seeds)
def test_6d_round_trip_and_gram_schmidt_give_rotations(seed):
    rng = rng_of(seed)
    R = rotations(rng)
    np.testing.assert_allclose(vec6d_to_rotation(rotation_to_vec6d(R)), R, atol=1e-15)
    Q = vec6d_to_rotation(rng.normal(size=6) * rng.uniform(0.1, 10))
    np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-14)
    assert np.linalg.det(Q) == pytest.approx(1.0, abs=1e-14)


# --- the refiner on images ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def room():
    pair = box_room_pair(0)
    return pair, problem_keypoint_matches(pair.problem, pair.problem.matches, FAST)


def _errors(R, t, gt):
    return pg.rotation_error_deg(R, gt.R), pg.translation_error_m(t, gt.t)


def test_box_room_pose_is_recovered_from_a_perturbed_initial_pose(room):
    pair, km = room
    p = pair.problem
    few = [(a[::50], b[::50]) for a, b in km]  # ~60 keypoints: the replica's cost is per keypoint
    res = sparseplanes_continuous(p.initial.R, p.initial.t, *p.correspondences(), keypoints=few, K=p.K)
    r0, t0 = _errors(p.initial.R, p.initial.t, pair.gt)
    r1, t1 = _errors(res.R, res.t, pair.gt)
    assert r0 > 4.0 and t0 > 0.25
    assert r1 < 0.3 * r0 and t1 < 0.2 * t0
    assert res.nfev == 100 * (9 + 2 * p.num_matches) and res.status == 0  # the replica runs to scipy's cap
    assert res.num_keypoints == sum(len(a) for a, _ in few)


def test_refiner_uses_the_images(room):
    pair, _ = room
    p = pair.problem
    r = SparsePlanesExactRefiner(ContinuousOptions(sift=FAST, max_nfev=100))
    res = r.refine(p)
    r0, t0 = _errors(p.initial.R, p.initial.t, pair.gt)
    r1, t1 = _errors(res.pose.R, res.pose.t, pair.gt)
    assert r1 < 0.8 * r0 and t1 < 0.8 * t0
    assert res.iterations == 100 and res.status == "max-evaluations" and res.matches is None
    # Without images the point term is 0 and the free offsets absorb the translation: it barely moves.
    bare = pg.PairProblem(p.planes1, p.planes2, p.matches, p.initial, p.K)
    plain = r.refine(bare)
    assert pg.translation_error_m(plain.pose.t, p.initial.t) < 0.05


def test_images_without_masks_are_an_error(room):
    pair, _ = room
    p = pair.problem
    bare = pg.PairProblem(pg.PlaneSet(p.planes1.normals, p.planes1.offsets), p.planes2, p.matches, p.initial,
                          image1=p.image1, image2=p.image2)
    with pytest.raises(ValueError, match="planes1.masks"):
        SparsePlanesExactRefiner().refine(bare)


# --- small and degenerate sets -----------------------------------------------------------------------------

def _problem(n1, d1, n2, d2, R0, t0):
    M = len(d1)
    return pg.PairProblem(pg.PlaneSet(n1, d1), pg.PlaneSet(n2, d2), np.stack([np.arange(M)] * 2, axis=1), pg.Pose(R0, t0))


def _assert_proper(pose):
    assert np.all(np.isfinite(pose.R)) and np.all(np.isfinite(pose.t))
    np.testing.assert_allclose(pose.R.T @ pose.R, np.eye(3), atol=1e-12)
    assert np.linalg.det(pose.R) == pytest.approx(1.0, abs=1e-12)


def test_no_matches_return_the_initial_pose():
    rng = rng_of(4)
    R0, t0 = rotations(rng), rng.normal(size=3)
    res = SparsePlanesExactRefiner().refine(_problem(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), R0, t0))
    np.testing.assert_array_equal(res.pose.R, R0)
    np.testing.assert_array_equal(res.pose.t, t0)
    assert res.status == "no-matches" and res.iterations == 0


@pytest.mark.parametrize("M", [1, 2])
def test_one_and_two_planes_keep_a_proper_pose(M):
    rng = rng_of(5 + M)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
    R0, t0 = _perturb(rng, R, t)
    res = SparsePlanesExactRefiner().refine(_problem(n1, d1, n2, d2, R0, t0))
    _assert_proper(res.pose)
    assert res.iterations <= 100 * (9 + 2 * M) and res.status in ("ok", "max-evaluations")


def test_parallel_normals_keep_a_proper_pose():
    rng = rng_of(8)
    from scipy.spatial.transform import Rotation

    R, t = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix(), np.array([0.3, 0.1, -0.2])
    n1 = np.tile([0.0, 0.0, 1.0], (3, 1))  # three parallel planes: rotation about their normal is free
    d1 = np.array([1.0, 2.0, 3.5])
    n2 = n1 @ R.T
    d2 = d1 + n2 @ t
    R0, t0 = _perturb(rng, R, t)
    kp = _exact_keypoints(rng, R, t, n1, d1)
    res = sparseplanes_continuous(R0, t0, n1, d1, n2, d2, keypoints=kp, options=ContinuousOptions(max_nfev=300))
    _assert_proper(pg.Pose(res.R, res.t))
    assert np.all(np.isfinite(res.offsets1)) and np.all(np.isfinite(res.offsets2))
    plain = SparsePlanesExactRefiner().refine(_problem(n1, d1, n2, d2, R0, t0))
    _assert_proper(plain.pose)


# --- bad input ---------------------------------------------------------------------------------------------

def test_bad_inputs_are_errors():
    rng = rng_of(9)
    R, t, n1, d1, n2, d2 = _visible_scene(rng, 2)
    kp = _exact_keypoints(rng, R, t, n1, d1, per_plane=3)
    with pytest.raises(ValueError, match="keypoints: expected a sequence of 2"):
        sparseplanes_continuous(R, t, n1, d1, n2, d2, keypoints=kp[:1])
    with pytest.raises(ValueError, match="keypoints: item 1 must hold two"):
        sparseplanes_continuous(R, t, n1, d1, n2, d2, keypoints=[kp[0], (kp[1][0], kp[1][1][:2])])
    with pytest.raises(ValueError, match=r"keypoints\[0\]\[0\]: contains NaN"):
        sparseplanes_continuous(R, t, n1, d1, n2, d2, keypoints=[(np.full((2, 2), np.nan), np.zeros((2, 2))), kp[1]])
    with pytest.raises(ValueError, match="n1 and d1|d1 and n1"):
        sparseplanes_continuous(R, t, n1, d1[:1], n2, d2)
    with pytest.raises(ValueError, match="d2: expected positive"):
        sparseplanes_continuous(R, t, n1, d1, n2, -d2)
    with pytest.raises(ValueError, match="R0: not orthonormal"):
        sparseplanes_continuous(2 * R, t, n1, d1, n2, d2)
    with pytest.raises(ValueError, match="t0"):
        sparseplanes_continuous(R, t[:2], n1, d1, n2, d2)
    with pytest.raises(ValueError, match="x: expected shape"):
        ContinuousObjective(R, n1, n2)(np.zeros(5))
    with pytest.raises(ValueError, match="n1, n2"):
        ContinuousObjective(R, n1, n2[:1])
    with pytest.raises(ValueError, match="K: expected an invertible"):
        ContinuousObjective(R, n1, n2, K=np.zeros((3, 3)))
    empty = ContinuousObjective(R, np.zeros((0, 3)), np.zeros((0, 3)), [])
    assert empty.num_keypoints == 0 and empty(rotation_to_vec6d(R).tolist() + [0.0] * 3) < 1e-7
    for kwargs, match in (({"huber_delta": 0.0}, "huber_delta"), ({"max_nfev": 0}, "max_nfev"),
                          ({"rot_prior_weight": -1.0}, "rot_prior_weight"), ({"sift": 3}, "sift")):
        with pytest.raises(ValueError, match=match):
            ContinuousOptions(**kwargs)
