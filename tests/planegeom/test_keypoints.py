"""SIFT features, the feature cache, ratio-test matches and per-plane RANSAC-filtered matches."""

import dataclasses

import cv2
import numpy as np
import pytest

import planegeom as pg
from planegeom.homography import plane_homography
from planegeom.keypoints import (
    FeatureCache,
    PlaneMatchOptions,
    SiftOptions,
    image_matches,
    plane_matches,
    points_in_mask,
    ratio_matches,
    sift_features,
)
from tests.image_pairs import box_room_pair
from tests.strategies import rng_of


@pytest.fixture(scope="module")
def room():
    return box_room_pair(0)


def _gt_reprojection_px(pair, j, match):
    """Pixel error of a correspondence's matches under the ground truth (view-1 point lifted on its plane)."""
    p = pair.problem
    a = p.matches[j, 0]
    n, d = p.planes1.normals[a], p.planes1.offsets[a]
    rays = np.c_[match.points1, np.ones(len(match.points1))] @ np.linalg.inv(p.K).T
    X2 = (rays * (d / (rays @ n))[:, None]) @ pair.gt.R.T + pair.gt.t
    q = X2 @ p.K.T
    return np.linalg.norm(q[:, :2] / q[:, 2:] - match.points2, axis=1)


def test_sift_features_are_deterministic_and_typed(room):
    img = room.problem.image1
    a, b = sift_features(img), sift_features(img.copy())
    assert len(a) > 500 and a.points.shape == (len(a), 2) and a.descriptors.shape == (len(a), 128)
    assert a.points.dtype == np.float64 and a.descriptors.dtype == np.float32
    assert a.points.tobytes() == b.points.tobytes() and a.descriptors.tobytes() == b.descriptors.tobytes()
    assert np.all((a.points >= 0) & (a.points < [640, 480]))


def test_rgb_images_are_converted_to_grey(room):
    grey = room.problem.image1
    rgb = np.repeat(grey[..., None], 3, axis=2)
    a, b = sift_features(grey), sift_features(rgb)
    np.testing.assert_array_equal(a.points, b.points)


def test_max_features_keeps_the_strongest():
    img = box_room_pair(1).problem.image2
    assert len(sift_features(img, SiftOptions(max_features=100))) <= 110  # OpenCV keeps ties at the cut


def test_feature_cache_reuses_and_evicts(room):
    cache = FeatureCache(max_images=1)
    a = sift_features(room.problem.image1, cache=cache)
    assert sift_features(room.problem.image1.copy(), cache=cache) is a  # keyed by content, not identity
    assert (cache.hits, cache.misses) == (1, 1)
    sift_features(room.problem.image1, SiftOptions(contrast_threshold=0.08), cache=cache)  # other options: a miss
    assert (cache.misses, len(cache)) == (2, 1)
    assert sift_features(room.problem.image1, cache=cache) is not a  # evicted
    with pytest.raises(ValueError, match="max_images"):
        FeatureCache(0)
    with pytest.raises(ValueError, match="cache"):
        sift_features(room.problem.image1, cache={})


def test_ratio_test_keeps_distinct_and_rejects_ambiguous_matches():
    rng = rng_of(0)
    d1 = rng.random((50, 128)).astype(np.float32)
    perm = rng.permutation(50)
    d2 = d1[perm] + rng.normal(0, 0.01, (50, 128)).astype(np.float32)
    d2 = np.vstack([d2, d1[:5] + rng.normal(0, 0.01, (5, 128)).astype(np.float32)])  # second copies: ambiguous
    m = ratio_matches(d1, d2, 0.8)
    found = dict(m.tolist())
    for i in range(5, 50):
        assert found[i] == int(np.flatnonzero(perm == i)[0])
    assert not any(i in found for i in range(5))
    assert ratio_matches(d1, d2[:1], 0.8).shape == (0, 2)  # one candidate: no ratio test possible
    assert ratio_matches(d1[:0], d2, 0.8).shape == (0, 2)


def test_points_in_mask_rounds_and_clips():
    mask = np.zeros((4, 5), bool)
    mask[1, 2] = True
    pts = np.array([[2.4, 0.6], [1.4, 1.6], [2.0, 1.0], [-3.0, 1.0], [2.0, 9.0]])
    np.testing.assert_array_equal(points_in_mask(pts, mask), [True, False, True, False, False])


def test_plane_matches_on_the_box_room(room):
    p = room.problem
    matches = plane_matches(p)
    assert len(matches) == p.num_matches
    for j, m in enumerate(matches):
        assert m.homography is not None and m.num_inliers >= 50 and m.num_putative >= m.num_inliers
        err = _gt_reprojection_px(room, j, m)
        assert np.median(err) < 0.5 and err.max() < 5.0
        assert points_in_mask(m.points1, p.planes1.masks[p.matches[j, 0]]).all()
        assert points_in_mask(m.points2, p.planes2.masks[p.matches[j, 1]]).all()
    again = plane_matches(p)
    assert all(a.points1.tobytes() == b.points1.tobytes() for a, b in zip(matches, again))  # deterministic


def test_homography_of_a_warped_texture():
    rng = rng_of(3)
    tex = cv2.resize(rng.random((60, 80)).astype(np.float32), (640, 480), interpolation=cv2.INTER_CUBIC)
    image1 = np.clip(tex * 255, 0, 255).astype(np.uint8)
    R = pg.quat_wxyz_to_matrix(np.array([0.995, 0.02, 0.09, 0.01]), normalize=True)
    t, n, d = np.array([0.3, 0.05, 0.1]), np.array([0.0, 0.0, 1.0]), 3.0
    H = plane_homography(R, t, n, d, pg.MP3D_K)
    image2 = cv2.warpPerspective(image1, H, (640, 480), flags=cv2.INTER_LINEAR)
    seen = cv2.warpPerspective(np.ones((480, 640), np.uint8), H, (640, 480), flags=cv2.INTER_NEAREST) > 0
    planes1 = pg.PlaneSet(n[None], np.array([d]), masks=np.ones((1, 480, 640), bool))
    planes2 = pg.PlaneSet((R @ n)[None], np.array([d + (R @ n) @ t]), masks=seen[None])
    problem = pg.PairProblem(planes1, planes2, np.array([[0, 0]]), pg.Pose.identity(), image1=image1, image2=image2)
    (m,) = plane_matches(problem)
    assert m.num_inliers > 100
    grid = np.stack(np.meshgrid(np.linspace(100, 540, 5), np.linspace(100, 380, 5)), -1).reshape(-1, 2)
    grid = np.c_[grid, np.ones(len(grid))]
    a, b = grid @ H.T, grid @ m.homography.T
    assert np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max() < 1.0


def test_featureless_and_wrong_planes_get_no_matches():
    pair = box_room_pair(0, plain=(0, 1, 2, 3, 4, 5))
    assert all(m.homography is None and m.num_inliers == 0 for m in plane_matches(pair.problem))
    p = box_room_pair(0).problem
    wrong = dataclasses.replace(p, matches=np.array([[0, 1], [1, 2], [2, 0]]))  # every plane paired with another
    assert all(m.homography is None and m.num_inliers == 0 for m in plane_matches(wrong))


def test_no_correspondences_still_checks_inputs(room):
    p = dataclasses.replace(room.problem, matches=np.zeros((0, 2), np.int64))
    assert plane_matches(p) == []
    with pytest.raises(ValueError, match="image2"):
        plane_matches(dataclasses.replace(p, image2=None))


def test_image_matches_over_whole_images(room):
    p1, p2 = image_matches(room.problem.image1, room.problem.image2)
    assert p1.shape == p2.shape and len(p1) > 300


@pytest.mark.parametrize("change, match", [
    (dict(image1=None), "image1"),
    (dict(image2=None), "image2"),
])
def test_missing_images(room, change, match):
    with pytest.raises(ValueError, match=match):
        plane_matches(dataclasses.replace(room.problem, **change))


def test_missing_or_wrong_masks(room):
    p = room.problem
    bare = pg.PlaneSet(p.planes1.normals, p.planes1.offsets)
    with pytest.raises(ValueError, match="planes1.masks"):
        plane_matches(dataclasses.replace(p, planes1=bare))
    small = pg.PlaneSet(p.planes2.normals, p.planes2.offsets, masks=p.planes2.masks[:, ::2, ::2])
    with pytest.raises(ValueError, match="planes2.masks"):
        plane_matches(dataclasses.replace(p, planes2=small))


def test_bad_images():
    with pytest.raises(ValueError, match="image"):
        sift_features(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="image"):
        sift_features(np.zeros((4, 4, 2), np.uint8))


@pytest.mark.parametrize("kw", [dict(ratio=1.5), dict(ratio=0.0), dict(min_inliers=3), dict(mask_erosion_px=-1),
                                dict(ransac_threshold_px=0.0), dict(ransac_confidence=1.0), dict(ransac_max_iters=0),
                                dict(sift=None)])
def test_bad_plane_match_options(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        PlaneMatchOptions(**kw)


@pytest.mark.parametrize("kw", [dict(max_features=-1), dict(max_features=1.5), dict(sigma=0.0), dict(contrast_threshold=np.nan)])
def test_bad_sift_options(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        SiftOptions(**kw)


def test_plane_matches_checks_its_arguments(room):
    with pytest.raises(ValueError, match="problem"):
        plane_matches(object())
    with pytest.raises(ValueError, match="options"):
        plane_matches(room.problem, SiftOptions())


def test_half_scale_detection_returns_full_image_pixels():
    image = box_room_pair(0).problem.image1
    full = sift_features(image, SiftOptions())
    half = sift_features(image, SiftOptions(image_scale=0.5))
    assert 0 < len(half) < len(full)
    d = np.linalg.norm(half.points[:, None, :] - full.points[None, :, :], axis=-1).min(axis=1)
    assert np.median(d) < 1.0                     # the same corners, in full-image coordinates
    assert half.points[:, 0].max() > 0.75 * image.shape[1]
    with pytest.raises(ValueError, match="image_scale"):
        SiftOptions(image_scale=1.5)
