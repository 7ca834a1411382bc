import numpy as np
import pytest

import planegeom as pg
from planegeom.rgbd import PlaneExtractionOptions, RGBDFrame, extract_planes, fit_labelled_planes, lift_depth

from . import room

pytest.importorskip("open3d")

CAMERA = room.camera(20.0, [-0.8, 0.2, -1.0])


def _truth(world_from_cam, pid, min_pixels):
    ids = [k for k in np.unique(pid) if (pid == k).sum() >= min_pixels]
    n, d = room.planes_in_camera(world_from_cam, ids)
    return ids, n, d


@pytest.mark.parametrize("method", ["patches", "ransac"])
def test_every_visible_plane_of_a_box_room_is_found(method):
    frame, pid = room.frame(CAMERA)
    ext = extract_planes(frame, PlaneExtractionOptions(method=method))
    planes = ext.planes
    ids, n_true, d_true = _truth(CAMERA, pid, 0.01 * pid.size)  # 1 %: clear of the 0.4 % area limit
    assert len(ids) == 5 and planes.masks.shape == (len(planes), 480, 640)
    for k, n, d in zip(ids, n_true, d_true):
        angle = np.degrees(np.arccos(np.clip(planes.normals @ n, -1, 1)))
        best = int(np.argmin(angle + 100 * np.abs(planes.offsets - d)))
        assert angle[best] < 0.05 and abs(planes.offsets[best] - d) < 1e-3, (method, k)
        true_mask = pid == k
        iou = (planes.masks[best] & true_mask).sum() / (planes.masks[best] | true_mask).sum()
        assert iou > (0.95 if true_mask.sum() > 10000 else 0.85), (method, k, iou)
    # largest first, masks disjoint, mask pixels on their plane (but for 2-pixel borders, where the
    # masks are enlarged from half resolution)
    assert np.all(np.diff(ext.pixels) <= 0)
    assert planes.masks.sum(axis=0).max() == 1
    X, _ = lift_depth(frame.depth, frame.K)
    for n, d, m in zip(planes.normals, planes.offsets, planes.masks):
        assert np.mean(np.abs(X[m] @ n - d) < 0.02 + 0.01 * X[m][:, 2]) > 0.99


def test_extraction_is_deterministic_and_validates():
    frame, _ = room.frame(CAMERA)
    a, b = extract_planes(frame), extract_planes(frame)
    np.testing.assert_array_equal(a.planes.normals, b.planes.normals)
    np.testing.assert_array_equal(a.planes.masks, b.planes.masks)
    with pytest.raises(ValueError, match="method"):
        PlaneExtractionOptions(method="hough")
    with pytest.raises(ValueError, match="min_area_fraction"):
        PlaneExtractionOptions(min_area_fraction=1.5)
    with pytest.raises(ValueError, match="frame: expected an RGBDFrame"):
        extract_planes(frame.depth)


def test_no_depth_no_planes():
    empty = RGBDFrame(np.zeros((48, 64)), room.K)
    ext = extract_planes(empty)
    assert len(ext.planes) == 0 and ext.planes.masks.shape == (0, 48, 64)


def test_noisy_depth_still_gives_the_large_planes():
    depth, pid, image = room.render(CAMERA)
    rng = np.random.default_rng(3)
    noisy = depth * (1 + rng.normal(0, 0.003, depth.shape))      # about 1 cm at 3 m
    noisy[rng.random(depth.shape) < 0.1] = 0.0                   # 10 % holes
    planes = extract_planes(RGBDFrame(noisy, room.K, image)).planes
    ids, n_true, d_true = _truth(CAMERA, pid, 0.05 * pid.size)
    for n, d in zip(n_true, d_true):
        angle = np.degrees(np.arccos(np.clip(planes.normals @ n, -1, 1)))
        best = int(np.argmin(angle + 100 * np.abs(planes.offsets - d)))
        assert angle[best] < 1.0 and abs(planes.offsets[best] - d) < 0.02


def test_fit_labelled_planes_recovers_exact_planes():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(3, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = np.array([1.0, 2.0, 3.5])
    pts, labels = [], []
    for k in range(3):
        a = np.cross(n[k], [1.0, 0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n[k], a)
        uv = rng.uniform(-1, 1, (50, 2))
        pts.append(n[k] * d[k] + uv[:, :1] * a + uv[:, 1:] * b)
        labels.append(np.full(50, k))
    pts.append(rng.normal(size=(5, 3)))
    labels.append(np.full(5, -1))
    normals, offsets, sizes, rms = fit_labelled_planes(np.concatenate(pts), np.concatenate(labels), 4)
    np.testing.assert_allclose(normals[:3], n, atol=1e-12)
    np.testing.assert_allclose(offsets[:3], d, atol=1e-12)
    assert sizes.tolist() == [50, 50, 50, 0] and rms[:3].max() < 1e-7  # sqrt of a rounding-level eigenvalue
    np.testing.assert_array_equal(normals[3], [0, 0, 1])


def test_frames_validate():
    with pytest.raises(ValueError, match="depth: negative"):
        RGBDFrame(-np.ones((4, 4)), room.K)
    with pytest.raises(ValueError, match="image: expected uint8"):
        RGBDFrame(np.ones((4, 4)), room.K, np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ValueError, match="K"):
        RGBDFrame(np.ones((4, 4)), np.eye(2))
    assert RGBDFrame(np.ones((4, 6)), room.K).size == (6, 4)
    assert isinstance(pg.PlaneSet, type)
