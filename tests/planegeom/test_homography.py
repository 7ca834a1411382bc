"""Plane-induced homographies: the formula, agreement with OpenCV's estimate, decomposition and selection."""

import cv2
import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.homography import (
    decompose_homography,
    plane_homography,
    pose_from_homography,
    select_solution,
    solution_visibility,
)
from tests.strategies import rng_of, seeds

K = pg.MP3D_K


def _scene(rng, n_points=40):
    """A pose, a view-1 plane facing the camera and exact pixel matches on it (both views)."""
    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    t = rng.normal(0, 0.5, 3)
    n = rng.normal(0, 0.4, 3) + [0.0, 0.0, 1.0]
    n /= np.linalg.norm(n)
    d = rng.uniform(2.0, 5.0)
    u = rng.uniform([0.0, 0.0], [640.0, 480.0], (4 * n_points, 2))
    rays = np.c_[u, np.ones(len(u))] @ np.linalg.inv(K).T
    X1 = rays * (d / (rays @ n))[:, None]
    X2 = X1 @ R.T + t
    ok = (rays @ n > 0.1) & (X2[:, 2] > 0.3)
    q = X2[ok] @ K.T
    return R, t, n, d, u[ok][:n_points], (q[:, :2] / q[:, 2:])[:n_points], (X2[ok, 2] / X1[ok, 2])[:n_points]


@given(seeds)
def test_homography_maps_plane_pixels_with_the_depth_ratio(seed):
    R, t, n, d, p1, p2, ratio = _scene(rng_of(seed))
    H = plane_homography(R, t, n, d, K)
    q = np.c_[p1, np.ones(len(p1))] @ H.T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], p2, atol=1e-8)
    np.testing.assert_allclose(q[:, 2], ratio, rtol=1e-10)


@given(seeds)
def test_homography_matches_opencv_on_exact_points(seed):
    R, t, n, d, p1, p2, _ = _scene(rng_of(seed))
    H = plane_homography(R, t, n, d, K)
    est, _ = cv2.findHomography(p1, p2, 0)
    np.testing.assert_allclose(H / H[2, 2], est, rtol=0, atol=1e-6 * np.abs(est).max())


def test_homography_broadcasts_and_takes_two_intrinsics():
    rng = rng_of(1)
    R = Rotation.random(3, random_state=rng).as_matrix()
    t = rng.normal(size=(3, 3))
    n = np.array([0.0, 0.0, 1.0])
    K2 = K.copy()
    K2[0, 0] = 600.0
    H = plane_homography(R, t, n, 2.0, K, K2)
    assert H.shape == (3, 3, 3)
    np.testing.assert_allclose(H[1], K2 @ (R[1] + np.outer(t[1], n) / 2.0) @ np.linalg.inv(K))


@given(seeds)
def test_decomposition_recovers_the_pose_and_the_selection_picks_it(seed):
    R, t, n, d, p1, p2, _ = _scene(rng_of(seed))
    for H in (plane_homography(R, t, n, d, K), -3.0 * plane_homography(R, t, n, d, K)):  # any scale and sign
        dec = decompose_homography(H, K)
        assert len(dec) in (2, 4)
        err = [pg.rotation_error_deg(dec.R[s], R) + np.linalg.norm(dec.t_over_d[s] - t / d) + np.linalg.norm(dec.normals[s] - n)
               for s in range(len(dec))]
        assert min(err) < 1e-6
        np.testing.assert_allclose(np.linalg.norm(dec.normals, axis=1), 1.0)
        np.testing.assert_allclose(dec.R.transpose(0, 2, 1) @ dec.R, np.broadcast_to(np.eye(3), dec.R.shape), atol=1e-9)
        k = select_solution(dec, p1, K, n, R @ n)
        assert err[k] < 1e-6
        vis = solution_visibility(dec, p1, K)
        assert vis[k] == 1.0


def test_visibility_rejects_the_mirrored_solutions():
    R, t, n, d, p1, _, _ = _scene(rng_of(5))
    dec = decompose_homography(plane_homography(R, t, n, d, K), K)
    vis = solution_visibility(dec, p1, K)
    # solutions come in (n, t/d) and (-n, -t/d) pairs: the mirrored one puts the plane behind camera 1
    for s in range(len(dec)):
        twin = np.argmin(np.linalg.norm(dec.normals + dec.normals[s], axis=1))
        assert vis[s] + vis[twin] <= 1.0 + 1e-12


@given(seeds)
def test_pose_from_homography_scales(seed):
    R, t, n, d, p1, _, _ = _scene(rng_of(seed))
    H = plane_homography(R, t, n, d, K)
    R_off, t_off = pose_from_homography(H, p1, K, n, d, t0=np.zeros(3), n2=R @ n, scale="offset")
    assert pg.rotation_error_deg(R_off, R) < 1e-6
    np.testing.assert_allclose(t_off, t, atol=1e-7)
    t0 = np.array([0.0, 2.0, 0.0])
    R_ini, t_ini = pose_from_homography(H, p1, K, n, d, t0=t0, scale="initial")
    assert pg.rotation_error_deg(R_ini, R) < 1e-6
    np.testing.assert_allclose(t_ini, t / np.linalg.norm(t) * 2.0, atol=1e-7)


def test_pure_rotation_keeps_the_initial_translation_with_initial_scale():
    R = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix()
    n, d = np.array([0.0, 0.0, 1.0]), 3.0
    H = plane_homography(R, np.zeros(3), n, d, K)
    p1 = np.array([[100.0, 100.0], [500.0, 120.0], [320.0, 400.0], [50.0, 300.0]])
    t0 = np.array([0.1, 0.0, 0.4])
    R_est, t_est = pose_from_homography(H, p1, K, n, d, t0, scale="initial")
    assert pg.rotation_error_deg(R_est, R) < 1e-6
    np.testing.assert_array_equal(t_est, t0)
    _, t_off = pose_from_homography(H, p1, K, n, d, t0, scale="offset")
    np.testing.assert_allclose(t_off, 0.0, atol=1e-9)


@pytest.mark.parametrize("call, match", [
    (lambda: plane_homography(np.eye(3) * 2, np.zeros(3), [0, 0, 1.0], 1.0, K), "R"),
    (lambda: plane_homography(np.eye(3), np.zeros(3), [0, 0, 0.0], 1.0, K), "n1"),
    (lambda: plane_homography(np.eye(3), np.zeros(3), [0, 0, 1.0], -1.0, K), "d1"),
    (lambda: plane_homography(np.eye(3), np.zeros(3), [0, 0, 1.0], 1.0, np.zeros((3, 3))), "K1"),
    (lambda: decompose_homography(np.zeros((3, 3)), K), "H"),
    (lambda: decompose_homography(np.full((3, 3), np.nan), K), "H"),
    (lambda: decompose_homography(np.eye(3), K, np.eye(2)), "K2"),
    (lambda: pose_from_homography(np.eye(3), np.ones((3, 2)), K, [0, 0, 1.0], 1.0, np.zeros(3), scale="metric"), "scale"),
    (lambda: pose_from_homography(np.eye(3), np.zeros((0, 2)), K, [0, 0, 1.0], 1.0, np.zeros(3)), "points1"),
    (lambda: pose_from_homography(np.eye(3), np.ones((3, 2)), K, [0, 0, 1.0], 0.0, np.zeros(3)), "d1"),
    (lambda: pose_from_homography(np.eye(3), np.ones((3, 2)), K, [0, 0, 2.0], 1.0, np.zeros(3)), "n1"),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_rotation_only_homography_has_one_solution():
    R = Rotation.from_rotvec([0.1, 0.2, 0.0]).as_matrix()
    dec = decompose_homography(K @ R @ np.linalg.inv(K), K)
    assert len(dec) == 1
    assert pg.rotation_error_deg(dec.R[0], R) < 1e-9
    np.testing.assert_allclose(dec.t_over_d[0], 0.0, atol=1e-12)
    np.testing.assert_array_equal(dec.normals[0], [0.0, 0.0, 1.0])
