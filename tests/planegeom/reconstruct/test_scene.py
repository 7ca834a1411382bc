"""Reconstruction of a hand-made box room: exact planes with the GT pose score 100 % AP at every
threshold, dropping or moving a plane costs what it must, extents lie on their planes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planegeom import PlaneSet, Pose
from planegeom.metrics_planes import PAPER_AP_SETTINGS, plane_ap_table, scene_ap_counts
from planegeom.reconstruct import PlanarScene, ground_truth_scene, reconstruct

from .room import WALL_NORMALS, WALL_OFFSETS, points_on, room_pair


@pytest.fixture(scope="module")
def room():
    return room_pair()


@pytest.fixture(scope="module")
def gt(room):
    return ground_truth_scene(room.planes1, room.planes2, room.matches, room.pose, room.K)


def test_gt_scene_layout_and_frame(room, gt):
    n1, n2, c = len(room.planes1), len(room.planes2), len(room.matches)
    assert len(gt) == n1 + n2 - c
    assert gt.merged.sum() == c and (gt.sources[: len(gt) - c] >= 0).sum() == len(gt) - c
    # the scene is in camera 2's frame: every plane is a wall seen from camera 2's centre
    world_from_cam2 = room.world_from_cam2
    for k in range(len(gt)):
        wall = room.walls2[gt.sources[k, 1]] if gt.sources[k, 1] >= 0 else room.walls1[gt.sources[k, 0]]
        n_w = world_from_cam2.R @ gt.normals[k]
        assert np.allclose(n_w, WALL_NORMALS[wall], atol=1e-12)
        assert gt.offsets[k] == pytest.approx(WALL_OFFSETS[wall] - WALL_NORMALS[wall] @ world_from_cam2.t, abs=1e-12)


def test_exact_planes_with_the_gt_pose_score_100_at_every_threshold(room, gt):
    pred = reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K)
    assert plane_ap_table(pred, gt) == {c: 100.0 for c in PAPER_AP_SETTINGS}


def test_a_dropped_plane_costs_one_gt_entry_of_recall(room, gt):
    # drop an unmatched view-1 plane: one GT entry is never found
    lone = np.setdiff1d(np.arange(len(room.planes1)), room.matches[:, 0])[0]
    keep = np.setdiff1d(np.arange(len(room.planes1)), [lone])
    remap = {int(o): i for i, o in enumerate(keep)}
    matches = np.array([[remap[a], b] for a, b in room.matches])
    planes1 = room.planes1.take(keep)
    pred = reconstruct(planes1, room.planes2, matches, room.pose, room.K)
    npos = len(gt)
    ap = plane_ap_table(pred, gt)
    assert ap == pytest.approx({c: 100.0 * (npos - 1) / npos for c in PAPER_AP_SETTINGS}, abs=1e-12)


def test_a_plane_moved_by_more_than_a_threshold_fails_there(room, gt):
    # move an unmatched view-2 plane 0.3 m along its normal and give it the lowest score: it stays a
    # true positive at 1 m and 0.5 m, and is a false positive (ranked last) at 0.2 m
    lone = int(np.setdiff1d(np.arange(len(room.planes2)), room.matches[:, 1])[0])
    offsets = room.planes2.offsets.copy()
    offsets[lone] += 0.3
    planes2 = PlaneSet(room.planes2.normals, offsets, masks=room.planes2.masks)
    scores2 = np.ones(len(planes2))
    scores2[lone] = 0.5
    pred = reconstruct(room.planes1, planes2, room.matches, room.pose, room.K,
                       scores=(np.ones(len(room.planes1)), scores2))
    npos = len(gt)
    ap = plane_ap_table(pred, gt)
    for c in PAPER_AP_SETTINGS:
        fails = c in ("ap_all_0.2m_5deg", "ap_minus_normal_0.2m_5deg")
        assert ap[c] == pytest.approx(100.0 * ((npos - 1) / npos if fails else 1.0), abs=1e-12), c


def test_a_wrong_pose_moves_view1_planes_out_of_the_strict_thresholds(room, gt):
    # translate camera 1 by 0.3 m along the normal of a view-1-only wall: that plane moves by 0.3 m
    lone = int(np.setdiff1d(np.arange(len(room.planes1)), room.matches[:, 0])[0])
    n2 = room.pose.R @ room.planes1.normals[lone]
    wrong = Pose(room.pose.R, room.pose.t + 0.3 * n2)
    pred = reconstruct(room.planes1, room.planes2, room.matches, wrong, room.K)
    counts = scene_ap_counts(pred, gt)
    strict = list(PAPER_AP_SETTINGS).index("ap_all_0.2m_5deg")
    loose = list(PAPER_AP_SETTINGS).index("ap_all_1m_30deg")
    entry = int(np.flatnonzero((pred.sources[:, 0] == lone) & (pred.sources[:, 1] < 0))[0])
    assert not counts.true_positives[strict, entry] and counts.true_positives[loose, entry]


def test_extents_lie_on_their_planes_and_project_back_to_their_pixels(room, gt):
    for k in range(len(gt)):
        ext = gt.extent(k)
        assert ext.dropped == 0 and ext.colours is None
        assert np.allclose(ext.points @ gt.normals[k], gt.offsets[k], atol=1e-9)
        expected = sum(int(planes.masks[s].sum()) for s, planes in zip(gt.sources[k], (gt.planes1, gt.planes2)) if s >= 0)
        assert len(ext.points) == expected
        for view in (1, 2):
            sel = ext.views == view
            if not sel.any():
                continue
            cam = gt.cameras[view - 1].inverse()
            X = cam.apply(ext.points[sel])
            W, H = room.mask_size
            scale = 640 / W
            px = X @ room.K.T
            px = (px[:, :2] / px[:, 2:] + 0.5) / scale - 0.5     # back to mask pixel coordinates
            assert np.allclose(px, ext.pixels[sel], atol=1e-7)


def test_merged_extent_carries_both_views_and_image_colours(room):
    img1 = np.full((480, 640, 3), 10, np.uint8)
    img2 = np.full((240, 320), 200, np.uint8)       # grey, half size: same field of view
    scene = reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K, images=(img1, img2))
    k = int(np.flatnonzero(scene.merged)[0])
    ext = scene.extent(k)
    assert set(np.unique(ext.views)) == {1, 2}
    assert np.all(ext.colours[ext.views == 1] == 10) and np.all(ext.colours[ext.views == 2] == 200)


def test_planes_without_masks_use_given_points(room):
    p1 = PlaneSet(room.planes1.normals, room.planes1.offsets)
    p2 = PlaneSet(room.planes2.normals, room.planes2.offsets)
    pts1 = points_on(room.planes1, 1)
    scene = reconstruct(p1, p2, room.matches, room.pose, room.K, points=(pts1, None))
    for k in range(len(scene)):
        ext = scene.extent(k)
        if scene.sources[k, 0] >= 0:
            assert ext.from_points and len(ext.points) == 1
            assert np.allclose(ext.points @ scene.normals[k], scene.offsets[k])
            X = pts1[scene.sources[k, 0]] @ room.K.T            # the given point's pixel in the K image
            assert np.allclose(ext.pixels[0], X[0, :2] / X[0, 2])
        else:
            assert len(ext.points) == 0


def test_gt_scene_rejects_disagreeing_correspondences(room):
    offsets = room.planes2.offsets.copy()
    offsets[room.matches[0, 1]] += 0.01
    bad = PlaneSet(room.planes2.normals, offsets, masks=room.planes2.masks)
    with pytest.raises(ValueError, match="disagree"):
        ground_truth_scene(room.planes1, bad, room.matches, room.pose, room.K)
    assert len(ground_truth_scene(room.planes1, bad, room.matches, room.pose, room.K, tol=0.02)) > 0


def test_scene_checks(room, gt):
    with pytest.raises(ValueError, match="sources"):
        PlanarScene(gt.normals, gt.offsets, gt.scores, gt.sources[:-1], gt.planes1, gt.planes2, *gt.cameras)
    with pytest.raises(ValueError, match="k"):
        gt.extent(len(gt))
    with pytest.raises(ValueError, match="view"):
        gt.plane_in_camera(0, 3)
    with pytest.raises(ValueError, match="masks"):
        bare = reconstruct(PlaneSet(room.planes1.normals, room.planes1.offsets), room.planes2, room.matches,
                           room.pose, room.K)
        plane_ap_table(bare, gt)
    bare = PlaneSet(room.planes1.normals, room.planes1.offsets)
    behind = [np.array([[0.0, 0.0, -1.0]])] * len(bare)
    with pytest.raises(ValueError, match="in front of camera 1"):
        reconstruct(bare, room.planes2, room.matches, room.pose, room.K, points=(behind, None))
    with pytest.raises(ValueError, match="images"):
        reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K, images=(np.zeros((4, 4, 3)), None))


@settings(max_examples=15)
@given(st.integers(0, 2**31 - 1), st.floats(-60, 60))
def test_any_room_pair_with_its_gt_pose_scores_100(seed, yaw):
    room = room_pair(yaw_deg=yaw, seed=seed, mask_size=(64, 48))
    gt = ground_truth_scene(room.planes1, room.planes2, room.matches, room.pose, room.K)
    pred = reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K)
    assert set(plane_ap_table(pred, gt).values()) == {100.0}
    for k in range(len(pred)):
        ext = pred.extent(k)
        assert np.allclose(ext.points @ pred.normals[k], pred.offsets[k], atol=1e-9)


def test_importing_the_reconstruction_and_metrics_loads_no_open3d_or_synth():
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, planegeom.reconstruct, planegeom.metrics_planes, planegeom.metrics_matching; "
            "print('open3d' in sys.modules, any(m.startswith('planegeom.synth') for m in sys.modules))")
    repo = Path(__file__).resolve().parents[3]
    out = subprocess.run([sys.executable, "-c", code], cwd=repo, check=True, capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]
