"""Merge rules of the reconstruction on hand-made pairs: order, merged normal and offset, pose filter."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planegeom import PlaneSet, Pose
from planegeom.reconstruct import merge_plane_pairs, merged_layout, pose_consistent_matches, reconstruct

unit = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: v / np.linalg.norm(v))


def test_layout_is_unmatched_view1_then_unmatched_view2_then_matches_row_major():
    src = merged_layout(4, 3, np.array([[3, 0], [1, 2]]))
    assert src.tolist() == [[0, -1], [2, -1], [-1, 1], [1, 2], [3, 0]]
    assert merged_layout(0, 2, np.zeros((0, 2), int)).tolist() == [[-1, 0], [-1, 1]]
    # a plane in two matches is merged in each (as the official code with a many-to-one assignment)
    assert merged_layout(1, 2, np.array([[0, 1], [0, 0]])).tolist() == [[0, 0], [0, 1]]


@given(unit, unit, st.floats(0.1, 10), st.floats(0.1, 10))
def test_merged_plane_is_the_principal_direction_and_mean_offset(na, nb, da, db):
    n, d = merge_plane_pairs(na[None], [da], nb[None], [db])
    assert d[0] == pytest.approx((da + db) / 2)
    assert np.linalg.norm(n[0]) == pytest.approx(1.0)
    assert n[0] @ na + n[0] @ nb >= -1e-12
    gram = np.outer(na, na) + np.outer(nb, nb)
    top = np.linalg.eigvalsh(gram)[-1]
    assert n[0] @ gram @ n[0] == pytest.approx(top, abs=1e-9)
    if na @ nb > 1e-3:    # the bisector of two normals within 90 degrees
        bis = (na + nb) / np.linalg.norm(na + nb)
        assert np.allclose(n[0], bis, atol=1e-9)


def test_merged_plane_of_identical_planes_is_that_plane():
    n = np.array([[0.0, 0.6, 0.8]])
    out_n, out_d = merge_plane_pairs(n, [2.0], n, [2.0])
    assert np.allclose(out_n, n, atol=1e-15) and out_d[0] == 2.0


def test_reconstruct_merges_with_max_score_and_warps_view1():
    R = Rotation.from_euler("y", 30, degrees=True).as_matrix()
    pose = Pose(R, [0.5, 0.0, -0.2])
    p1 = PlaneSet(np.array([[0.0, 0, 1], [1.0, 0, 0]]), np.array([3.0, 2.0]))
    n_w = p1.normals @ R.T
    d_w = p1.offsets + n_w @ pose.t
    p2 = PlaneSet(np.array([n_w[0], [0.0, 1, 0]]), np.array([d_w[0] + 0.2, 1.5]))
    scene = reconstruct(p1, p2, np.array([[0, 0]]), pose, scores=(np.array([0.3, 0.9]), np.array([0.8, 0.4])))
    assert scene.sources.tolist() == [[1, -1], [-1, 1], [0, 0]]
    assert np.allclose(scene.normals[0], n_w[1]) and scene.offsets[0] == pytest.approx(d_w[1])
    assert np.allclose(scene.normals[2], n_w[0]) and scene.offsets[2] == pytest.approx(d_w[0] + 0.1)
    assert scene.scores.tolist() == [0.9, 0.4, 0.8]
    assert scene.world_from_cam1 is pose and np.array_equal(scene.world_from_cam2.R, np.eye(3))
    # view1 merge (the GT side) keeps view 1's plane
    gt_side = reconstruct(p1, p2, np.array([[0, 0]]), pose, merge="view1")
    assert np.allclose(gt_side.normals[2], n_w[0]) and gt_side.offsets[2] == pytest.approx(d_w[0])


def test_a_view1_plane_behind_camera2_is_flipped_to_a_positive_offset():
    pose = Pose(np.eye(3), [0.0, 0.0, -3.0])      # camera 2 is 3 m in front of camera 1
    p1 = PlaneSet(np.array([[0.0, 0, 1]]), np.array([1.0]))
    scene = reconstruct(p1, PlaneSet(np.zeros((0, 3)), np.zeros(0)), np.zeros((0, 2), int), pose)
    assert np.allclose(scene.normals[0], [0, 0, -1]) and scene.offsets[0] == pytest.approx(2.0)


def test_score_threshold_drops_planes_and_their_matches():
    p = PlaneSet(np.array([[0.0, 0, 1], [1.0, 0, 0], [0.0, 1, 0]]), np.array([1.0, 2.0, 3.0]))
    scene = reconstruct(p, p, np.array([[0, 0], [1, 1], [2, 2]]), Pose.identity(),
                        scores=(np.array([0.9, 0.5, 0.8]), np.array([0.9, 0.9, 0.7])), score_threshold=0.7)
    # view 1 keeps planes 0 and 2, view 2 planes 0 and 1 (0.7 is not above 0.7)
    assert len(scene.planes1) == 2 and len(scene.planes2) == 2
    assert scene.sources.tolist() == [[1, -1], [-1, 1], [0, 0]]


def test_pose_filter_keeps_pairs_within_45_degrees_and_1_metre():
    pose = Pose(np.eye(3), np.zeros(3))
    n1 = np.array([[0.0, 0, 1]] * 4)
    p1 = PlaneSet(n1, np.array([2.0, 2.0, 2.0, 2.0]))
    tilt = lambda deg: [np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))]
    p2 = PlaneSet(np.array([tilt(44), tilt(46), tilt(0), tilt(0)]), np.array([2.0, 2.0, 2.9, 3.1]))
    keep = pose_consistent_matches(p1, p2, np.array([[0, 0], [1, 1], [2, 2], [3, 3]]), pose)
    assert keep.tolist() == [True, False, True, False]
    # a plane seen from the other side: offset gap |d'| + d2
    p2b = PlaneSet(np.array([[0.0, 0, -1]]), np.array([0.1]))
    assert not pose_consistent_matches(p1, p2b, np.array([[0, 0]]), pose, max_angle_deg=180.0)[0]
    # in the caller's order
    assert pose_consistent_matches(p1, p2, np.array([[3, 3], [0, 0]]), pose).tolist() == [False, True]


def test_bad_inputs():
    p = PlaneSet(np.array([[0.0, 0, 1]]), np.array([1.0]))
    with pytest.raises(ValueError, match="repeated pair"):
        reconstruct(p, p, np.array([[0, 0], [0, 0]]), Pose.identity())
    with pytest.raises(ValueError, match="column 1"):
        reconstruct(p, p, np.array([[0, 1]]), Pose.identity())
    with pytest.raises(ValueError, match="matches"):
        reconstruct(p, p, np.array([[0.0, 0.0]]), Pose.identity())
    with pytest.raises(ValueError, match="pose"):
        reconstruct(p, p, np.zeros((0, 2), int), np.eye(4))
    with pytest.raises(ValueError, match="planes2"):
        reconstruct(p, "x", np.zeros((0, 2), int), Pose.identity())
    with pytest.raises(ValueError, match="merge"):
        reconstruct(p, p, np.zeros((0, 2), int), Pose.identity(), merge="max")
    with pytest.raises(ValueError, match="scores"):
        reconstruct(p, p, np.zeros((0, 2), int), Pose.identity(), scores=(np.ones(2), np.ones(1)))
    with pytest.raises(ValueError, match="max_angle_deg"):
        pose_consistent_matches(p, p, np.array([[0, 0]]), Pose.identity(), max_angle_deg=0)
