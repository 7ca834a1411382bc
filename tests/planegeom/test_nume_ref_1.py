"""Nume-Ref-I: the keypoint term's Jacobian, zero residual at ground truth, recovery, keypoints fixing what
planes leave free, dropped keypoints, bad input."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.nume_ref_1 import GroupHuberLoss, NumeRef1Options, lift_to_planes, nume_ref_1, pixel_residuals_and_jacobian
from planegeom.nume_ref_2 import NumeRef2Options, grouped_huber, nume_ref_2
from tests.planegeom.test_nume_ref_2 import _perturb
from tests.strategies import rng_of, rotations, seeds



K = pg.MP3D_K


def _exact_keypoints(rng, R, t, n1, d1, per_plane=20):
    """Pixels of view 1 on each plane (lifted in front of camera 1 and 2) and their exact view-2 projections."""
    p1s, p2s, idx = [], [], []
    for j in range(len(d1)):
        u = rng.uniform([0.0, 0.0], [640.0, 480.0], (400, 2))
        X1, ok = lift_to_planes(u, K, np.tile(n1[j], (len(u), 1)), np.full(len(u), d1[j]))
        X2 = X1 @ R.T + t
        ok &= (X2[:, 2] > 0.3) & (X1[:, 2] < 30)
        u, X2 = u[ok][:per_plane], X2[ok][:per_plane]
        q = X2 @ K.T
        p1s.append(u)
        p2s.append(q[:, :2] / q[:, 2:])
        idx.append(np.full(len(u), j))
    return np.concatenate(p1s), np.concatenate(p2s), np.concatenate(idx).astype(np.int64)


def _nr1_problem(seed, M=4):
    """M planes facing camera 1 (normals within about 50 degrees of its axis) under a moderate pose, with keypoints."""
    rng = rng_of(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix()
    t = rng.normal(0, 0.4, 3)
    n1, d1 = np.zeros((M, 3)), np.zeros(M)
    for j in range(M):
        for _ in range(100):  # redraw planes that both cameras do not see well
            n = rng.normal(0, 0.6, 3) + [0.0, 0.0, 1.0]
            n1[j], d1[j] = n / np.linalg.norm(n), rng.uniform(2.0, 5.0)
            if d1[j] + (R @ n1[j]) @ t > 0.5 and len(_exact_keypoints(rng, R, t, n1[j:j + 1], d1[j:j + 1])[2]) >= 20:
                break
    n2, d2 = n1 @ R.T, d1 + (n1 @ R.T) @ t
    p1, p2, idx = _exact_keypoints(rng, R, t, n1, d1)
    assert np.all(np.bincount(idx, minlength=M) >= 20) and np.all(d2 > 0.5)
    return rng, R, t, n1, d1, n2, d2, p1, p2, idx


@given(seeds)
def test_pixel_jacobian_matches_central_differences(seed):
    rng = rng_of(seed)
    R0 = rotations(rng)
    X1 = rng.normal(0, 1, (7, 3)) + [0.0, 0.0, 4.0]
    p2 = rng.uniform(0, 600, (7, 2))
    x = np.concatenate([rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3)])
    r, J = pixel_residuals_and_jacobian(x, R0, X1, p2, K)
    z = (X1 @ (R0 @ Rotation.from_rotvec(x[:3]).as_matrix()).T + x[3:])[:, 2]
    h = 1e-6
    Jn = np.stack([(pixel_residuals_and_jacobian(x + h * e, R0, X1, p2, K)[0]
                    - pixel_residuals_and_jacobian(x - h * e, R0, X1, p2, K)[0]) / (2 * h) for e in np.eye(6)], axis=1)
    away = np.repeat(np.abs(z - 0.01) > 1e-3, 2)  # the clamp's kink
    np.testing.assert_allclose(J[away], Jn[away], rtol=1e-5, atol=1e-4 * np.abs(Jn).max())
    assert np.all(np.isfinite(r))


def test_pixel_residuals_stay_finite_behind_camera_two():
    X1 = np.array([[0.0, 0.0, 1.0], [0.5, 0.2, 2.0]])
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -5.0])  # both points end up behind camera 2
    r, J = pixel_residuals_and_jacobian(x, np.eye(3), X1, np.zeros((2, 2)), K)
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))
    h = 1e-6
    Jn = np.stack([(pixel_residuals_and_jacobian(x + h * e, np.eye(3), X1, np.zeros((2, 2)), K)[0]
                    - pixel_residuals_and_jacobian(x - h * e, np.eye(3), X1, np.zeros((2, 2)), K)[0]) / (2 * h)
                   for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, Jn, rtol=1e-6, atol=1e-3)  # exact for the clamped projection


@given(seeds)
def test_nume_ref_1_zero_residual_and_gradient_at_ground_truth(seed):
    _, R, t, n1, d1, n2, d2, p1, p2, idx = _nr1_problem(seed)
    X1, ok = lift_to_planes(p1, K, n1[idx], d1[idx])
    assert ok.all()
    r, J = pixel_residuals_and_jacobian(np.concatenate([np.zeros(3), t]), R, X1, p2, K)
    np.testing.assert_allclose(r, 0.0, atol=1e-8)
    np.testing.assert_allclose(J.T @ r, 0.0, atol=1e-5)
    res = nume_ref_1(R, t, n1, d1, n2, d2, K, p1, p2, idx)
    assert res.num_keypoints == len(idx)
    assert pg.rotation_error_deg(res.R, R) < 1e-7 and pg.translation_error_m(res.t, t) < 1e-8


@given(seeds)
def test_nume_ref_1_recovers_ground_truth(seed):
    rng, R, t, n1, d1, n2, d2, p1, p2, idx = _nr1_problem(seed)
    R0, t0 = _perturb(rng, R, t)
    res = nume_ref_1(R0, t0, n1, d1, n2, d2, K, p1, p2, idx, NumeRef1Options(rot_prior_weight=0.0))
    assert res.status >= 1
    assert pg.rotation_error_deg(res.R, R) < 1e-5 and pg.translation_error_m(res.t, t) < 1e-5


def test_keypoints_fix_the_rotation_the_planes_leave_free():
    # One plane: its normal fixes only two rotation angles and one translation direction; its keypoints fix all.
    rng, R, t, n1, d1, n2, d2, p1, p2, idx = _nr1_problem(11, M=1)
    R0, t0 = _perturb(rng, R, t, deg=3.0, metres=0.1)
    planes_only = nume_ref_2(R0, t0, n1, d1, n2, d2, NumeRef2Options(rot_prior_weight=0.0))
    both = nume_ref_1(R0, t0, n1, d1, n2, d2, K, p1, p2, idx, NumeRef1Options(rot_prior_weight=0.0))
    assert pg.rotation_error_deg(planes_only.R, R) > 0.5
    assert pg.rotation_error_deg(both.R, R) < 1e-5 and pg.translation_error_m(both.t, t) < 1e-5


def test_without_keypoints_it_is_nume_ref_2():
    rng, R, t, n1, d1, n2, d2, _, _, _ = _nr1_problem(12, M=5)
    n2 = n2 + rng.normal(0, 0.03, n2.shape)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    R0, t0 = _perturb(rng, R, t)
    a = nume_ref_2(R0, t0, n1, d1, n2, d2)
    b = nume_ref_1(R0, t0, n1, d1, n2, d2, K, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64))
    assert b.num_keypoints == 0 and b.status == a.status
    np.testing.assert_allclose(b.R, a.R, atol=1e-10)
    np.testing.assert_allclose(b.t, a.t, atol=1e-10)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-9)


@pytest.mark.parametrize("M", [1, 2])
def test_nume_ref_1_without_keypoints_keeps_unobservable_translation(M):
    rng, R, t, n1, d1, n2, d2, _, _, _ = _nr1_problem(20 + M, M=M)
    R0, t0 = _perturb(rng, R, t)
    res = nume_ref_1(R0, t0, n1, d1, n2, d2, K, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64))
    null = np.linalg.svd(n1 @ res.R.T)[2][M:]
    np.testing.assert_allclose(null @ (res.t - t0), 0.0, atol=1e-9)


def test_nume_ref_1_parallel_normals_with_keypoints():
    rng = rng_of(30)
    R, t = Rotation.from_rotvec([0.05, -0.2, 0.02]).as_matrix(), np.array([0.3, -0.1, 0.2])
    n1 = np.tile([0.0, 0.0, 1.0], (2, 1))
    d1 = np.array([3.0, 4.0])
    n2, d2 = n1 @ R.T, d1 + (n1 @ R.T) @ t
    p1, p2, idx = _exact_keypoints(rng, R, t, n1, d1)
    res = nume_ref_1(np.eye(3), np.zeros(3), n1, d1, n2, d2, K, p1, p2, idx, NumeRef1Options(rot_prior_weight=0.0))
    np.testing.assert_allclose(res.R.T @ res.R, np.eye(3), atol=1e-12)
    assert pg.rotation_error_deg(res.R, R) < 1e-5 and pg.translation_error_m(res.t, t) < 1e-5


def test_grazing_and_backward_keypoints_are_dropped():
    wall = np.array([[1.0, 0.0, 0.0]])  # the plane x = 1, to the camera's right
    p1 = np.array([[639.0, 240.0], [320.0, 240.0], [0.0, 240.0]])  # right: meets it; centre: parallel; left: behind
    X, ok = lift_to_planes(p1, K, np.tile(wall, (3, 1)), np.ones(3))
    np.testing.assert_array_equal(ok, [True, False, False])
    np.testing.assert_allclose(X[0] @ wall[0], 1.0)
    res = nume_ref_1(np.eye(3), np.zeros(3), wall, np.ones(1), wall, np.ones(1), K, p1, p1, np.zeros(3, np.int64))
    assert res.num_keypoints == 1
    X, ok = lift_to_planes(p1, K, np.tile([0.0, 0.0, 1.0], (3, 1)), np.full(3, 2.0))  # a fronto-parallel plane
    assert ok.all() and np.allclose(X[:, 2], 2.0)


def test_nume_ref_1_no_correspondence_returns_the_initial_pose():
    R0, t0 = rotations(rng_of(3)), np.array([0.1, 0.2, 0.3])
    res = nume_ref_1(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), K,
                     np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64))
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert res.status == -1 and res.nfev == 0 and res.num_keypoints == 0


@pytest.mark.parametrize("kw, match", [
    (dict(plane_index=np.array([0, 2])), "plane_index"),
    (dict(plane_index=np.array([0.0, 1.0])), "plane_index"),
    (dict(plane_index=np.array([0])), "plane_index"),
    (dict(points2=np.zeros((3, 2))), "points1, points2"),
    (dict(points1=np.full((2, 2), np.nan)), "points1"),
    (dict(K=np.eye(3) * 2), "K"),
    (dict(n1=np.zeros((2, 3))), "n1"),
    (dict(options=NumeRef2Options()), "options"),
])
def test_nume_ref_1_bad_input(kw, match):
    args = dict(R0=np.eye(3), t0=np.zeros(3), n1=np.tile([0.0, 0.0, 1.0], (2, 1)), d1=np.ones(2),
                n2=np.tile([0.0, 0.0, 1.0], (2, 1)), d2=np.ones(2), K=K, points1=np.full((2, 2), 300.0),
                points2=np.full((2, 2), 300.0), plane_index=np.array([0, 1]))
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        nume_ref_1(**args)


@pytest.mark.parametrize("kw", [dict(pixel_huber_px=0.0), dict(pixel_weight=-1.0), dict(huber_delta_m=-1.0)])
def test_nume_ref_1_bad_options(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        NumeRef1Options(**kw)


@given(seeds)
def test_group_huber_loss_generalises_grouped_huber(seed):
    rng = rng_of(seed)
    z = rng.uniform(0, 0.3, 12) ** 2 * (rng.random(12) < 0.8)
    delta = 0.1
    ours = GroupHuberLoss(np.full(4, 3), np.ones(4), np.full(4, delta))(z)
    theirs = grouped_huber(z / delta**2)  # scipy's f_scale protocol: rho0 * delta^2, rho2 / delta^2
    np.testing.assert_allclose(ours[0], theirs[0] * delta**2, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(ours[1], theirs[1], rtol=1e-12)
    np.testing.assert_allclose(ours[2], theirs[2] / delta**2, rtol=1e-12)


@given(seeds)
def test_group_huber_loss_weights_scales_and_derivative(seed):
    rng = rng_of(seed)
    sizes, weights, scales = np.array([3, 2, 2, 1]), rng.uniform(0.1, 5, 4), rng.uniform(0.5, 2, 4)
    z = rng.uniform(0, 3, 8) ** 2
    loss = GroupHuberLoss(sizes, weights, scales)
    out = loss(z)
    zg = np.add.reduceat(z, [0, 3, 5, 7])
    u = zg / scales**2
    np.testing.assert_allclose(out[0].sum(), np.sum(weights * scales**2 * np.where(u <= 1, u, 2 * np.sqrt(u) - 1)), rtol=1e-12)
    h = 1e-7
    for i in range(8):
        e = np.zeros(8)
        e[i] = h
        g = i if i < 3 else (1 if i < 5 else (2 if i < 7 else 3))
        if abs(u[g] - 1) > 1e-3:
            np.testing.assert_allclose(out[1, i], (loss(z + e)[0].sum() - loss(z - e)[0].sum()) / (2 * h), rtol=1e-5)
