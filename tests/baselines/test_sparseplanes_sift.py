"""Rectified plane SIFT of SparsePlanes: lifting, box corners, metric rectification, keypoint matches that
agree with the ground-truth pose on the box room, untextured planes, determinism, bad input."""

import numpy as np
import pytest

import planegeom as pg
from baselines.plane_sift import (
    PlaneFeatures,
    PlaneSiftOptions,
    lift_pixels,
    mask_box_corners,
    match_plane_features,
    plane_features,
    plane_keypoint_matches,
    problem_keypoint_matches,
    rectifying_homography,
)
from planegeom.camera import MP3D_K
from tests.image_pairs import box_room_pair

FAST = PlaneSiftOptions(pixels_per_metre=100.0)  # 5x coarser than the original: same code path, ~5x faster


@pytest.fixture(scope="module")
def room():
    pair = box_room_pair(0)
    return pair, problem_keypoint_matches(pair.problem, pair.problem.matches, FAST)


def _project(X, K):
    q = X @ K.T
    return q[:, :2] / q[:, 2:]


def test_lifted_pixels_lie_on_the_plane_and_project_back():
    n = np.array([0.2, -0.3, 0.9])
    n /= np.linalg.norm(n)
    px = np.array([[0.0, 0.0], [320.0, 240.0], [639.0, 479.0], [100.5, 400.25]])
    X = lift_pixels(px, n, 2.5, MP3D_K)
    np.testing.assert_allclose(X @ n, 2.5, atol=1e-12)
    np.testing.assert_allclose(_project(X, MP3D_K), px, atol=1e-9)
    # The ceiling y = -1 (normal up, -y): a pixel looking up meets it, one looking down gives NaN.
    X = lift_pixels(px[[0, 2]], np.array([0.0, -1.0, 0.0]), 1.0, MP3D_K)
    assert np.all(np.isfinite(X[0])) and np.all(np.isnan(X[1]))


def test_box_corners_follow_the_original_order():
    m = np.zeros((20, 30), bool)
    m[5:9, 10:25] = True  # rows 5..8, columns 10..24
    np.testing.assert_array_equal(mask_box_corners(m), [[10, 5], [25, 5], [10, 9], [25, 9]])
    with pytest.raises(ValueError, match="mask: empty"):
        mask_box_corners(np.zeros((3, 3), bool))


def test_rectification_is_metric_at_the_requested_resolution(room):
    pair, _ = room
    ps = pair.problem.planes1
    rng = np.random.default_rng(0)
    for i in range(len(ps)):
        H, size = rectifying_homography(ps.masks[i], ps.normals[i], ps.offsets[i], MP3D_K, FAST)
        rows, cols = np.nonzero(ps.masks[i])
        pick = rng.choice(len(rows), 50, replace=False)
        px = np.stack([cols[pick], rows[pick]], axis=1).astype(float)
        q = np.concatenate([px, np.ones((50, 1))], axis=1) @ H.T
        q = q[:, :2] / q[:, 2:]
        X = lift_pixels(px, ps.normals[i], ps.offsets[i], MP3D_K)
        dq = np.linalg.norm(q[:, None] - q[None], axis=-1)
        dX = np.linalg.norm(X[:, None] - X[None], axis=-1)
        np.testing.assert_allclose(dq, 100.0 * dX, rtol=1e-4, atol=1e-3)  # float32 homography
        assert 0 < size[0] and 0 < size[1] and max(size) <= 5000


def test_large_planes_are_shrunk_to_the_extent_cap(room):
    pair, _ = room
    ps = pair.problem.planes1
    _, size = rectifying_homography(ps.masks[0], ps.normals[0], ps.offsets[0], MP3D_K,
                                    PlaneSiftOptions(max_extent_px=200.0))
    assert max(size) == 200


def test_keypoint_matches_agree_with_the_ground_truth_pose(room):
    pair, matches = room
    p = pair.problem
    assert len(matches) == p.num_matches
    for (i, j), (uv1, uv2) in zip(p.matches, matches):
        assert uv1.dtype == np.int64 and uv1.shape == uv2.shape and len(uv1) > 100
        assert p.planes1.masks[i][uv1[:, 1], uv1[:, 0]].all() and p.planes2.masks[j][uv2[:, 1], uv2[:, 0]].all()
        X1 = lift_pixels(uv1, p.planes1.normals[i], p.planes1.offsets[i], p.K)
        err = np.linalg.norm(_project(pair.gt.apply(X1), p.K) - uv2, axis=1)
        # Both ends are rounded to integer pixels: about 0.7 px typical, a few px at worst.
        assert np.median(err) < 1.0 and np.quantile(err, 0.95) < 2.5 and err.max() < 6.0


def test_matching_is_deterministic(room):
    pair, matches = room
    again = problem_keypoint_matches(pair.problem, pair.problem.matches, FAST)
    for (a1, a2), (b1, b2) in zip(matches, again):
        assert a1.tobytes() == b1.tobytes() and a2.tobytes() == b2.tobytes()


def test_an_untextured_plane_gives_no_keypoints():
    pair = box_room_pair(0)
    p = pair.problem
    wall = int(pair.plane_id1[p.planes1.masks[0]][0])  # box plane index of planes1[0]
    plain = box_room_pair(0, plain=(wall,)).problem
    assert p.matches[0].tolist() == [0, 0]
    km = problem_keypoint_matches(plain, plain.matches[:2], FAST)  # the plain wall and a textured plane
    assert len(km[0][0]) == 0 and len(km[1][0]) > 100


def test_too_few_features_give_no_matches():
    one = PlaneFeatures(np.eye(3), np.zeros((1, 2)), np.ones((1, 128), np.float32))
    uv1, uv2 = match_plane_features(one, one)
    assert uv1.shape == (0, 2) and uv2.shape == (0, 2)
    assert len(plane_features(np.zeros((10, 10), np.uint8), np.zeros((10, 10), bool), [0, 0, 1.0], 1.0, MP3D_K).keypoints) == 0


def test_a_problem_without_images_has_no_keypoints(room):
    pair, _ = room
    p = pair.problem
    bare = pg.PairProblem(p.planes1, p.planes2, p.matches, p.initial)
    assert problem_keypoint_matches(bare, p.matches) is None
    one = pg.PairProblem(p.planes1, p.planes2, p.matches, p.initial, image1=p.image1)
    with pytest.raises(ValueError, match="image1, image2"):
        problem_keypoint_matches(one, p.matches)


def test_bad_inputs_are_errors(room):
    pair, _ = room
    p = pair.problem
    bare = pg.PlaneSet(p.planes1.normals, p.planes1.offsets)
    with pytest.raises(ValueError, match="planes1.masks"):
        plane_keypoint_matches(p.image1, p.image2, bare, p.planes2, p.matches, p.K)
    with pytest.raises(ValueError, match="planes2.masks: expected masks of the image size"):
        plane_keypoint_matches(p.image1, p.image2[:100], p.planes1, p.planes2, p.matches, p.K)
    with pytest.raises(ValueError, match="image1"):
        plane_keypoint_matches(p.image1.astype(float), p.image2, p.planes1, p.planes2, p.matches, p.K)
    with pytest.raises(ValueError, match="matches: column 1"):
        plane_keypoint_matches(p.image1, p.image2, p.planes1, p.planes2, np.array([[0, 9]]), p.K)
    with pytest.raises(ValueError, match="ratio"):
        PlaneSiftOptions(ratio=1.5)
    with pytest.raises(ValueError, match="min_affine_matches"):
        PlaneSiftOptions(min_affine_matches=2)
