"""Initial pose, matching and the whole path on two views of the synthetic box room."""

import numpy as np
import pytest

import planegeom as pg
from planegeom.rgbd import (InitialPoseOptions, PlaneMatchingOptions, RGBDFrame, colour_histograms, depth_agreement,
                            initial_pose, lift_depth, match_planes, observe_frame, rgbd_problem)

from . import room

pytest.importorskip("open3d")

CAM1 = room.camera(20.0, [-0.8, 0.2, -1.0])
CAM2 = room.camera(65.0, [-1.0, 0.0, 0.5], pitch_deg=5.0)
GT = CAM2.inverse().compose(CAM1)


@pytest.fixture(scope="module")
def views():
    (f1, _), (f2, _) = room.frame(CAM1, "view 1"), room.frame(CAM2, "view 2")
    return observe_frame(f1), observe_frame(f2)


def _err(pose, gt=GT):
    return float(pg.rotation_error_deg(pose.R, gt.R)), float(pg.translation_error_m(pose.t, gt.t))


def test_initial_pose_recovers_a_wide_motion(views):
    v1, v2 = views
    assert pg.rotation_angle_deg(GT.R) > 40
    init = initial_pose(v1.planes, v2.planes, v1.frame.depth, v2.frame.depth, room.K)
    r, t = _err(init.pose)
    assert r < 0.05 and t < 0.005 and init.status == "ok"
    assert init.agreement > 0.2 * init.points and init.hypotheses > 10


def test_two_shared_directions_slide_to_the_depth():
    """The views share the floor and the back wall (and planes parallel to them) only: the planes leave
    the slide along the wall free, and the depth fixes it to the finer slide grid (2.5 cm)."""
    cam2 = room.camera(-15.0, [0.8, 0.0, -1.5], pitch_deg=5.0)
    gt = cam2.inverse().compose(CAM1)
    (f1, _), (f2, pid2) = room.frame(CAM1), room.frame(cam2)
    assert 1 not in pid2  # the right wall is out of view 2
    v1, v2 = observe_frame(f1), observe_frame(f2)
    init = initial_pose(v1.planes, v2.planes, f1.depth, f2.depth, room.K)
    r, t = _err(init.pose, gt)
    assert r < 0.05 and t < 0.03


def test_depth_agreement_is_highest_at_the_true_pose(views):
    v1, v2 = views
    X, valid = lift_depth(v1.frame.depth, room.K, 10)
    X = X[valid]
    wrong = pg.Pose.from_quat_wxyz([np.cos(0.05), 0, np.sin(0.05), 0], GT.t)
    R = np.stack([GT.R, GT.compose(wrong).R, np.eye(3)])
    t = np.stack([GT.t, GT.t + [0.3, 0, 0], np.zeros(3)])
    score = depth_agreement(R, t, X, v2.frame.depth, room.K, 0.03, 0.02)
    assert score[0] > 0.25 * len(X) and score[0] > score[1] and score[0] > score[2]


def test_matching_under_the_true_pose_pairs_the_same_planes(views):
    v1, v2 = views
    matches, probs = match_planes(v1.planes, v2.planes, GT)
    assert len(matches) >= 3 and np.all((probs > 0.2) & (probs <= 1))
    nw, dw = pg.warp_planes(v1.planes.normals[matches[:, 0]], v1.planes.offsets[matches[:, 0]], GT.R, GT.t)
    np.testing.assert_allclose(nw, v2.planes.normals[matches[:, 1]], atol=1e-3)
    np.testing.assert_allclose(dw, v2.planes.offsets[matches[:, 1]], atol=5e-3)
    # a far-off pose matches nothing that the true pose would not
    far = pg.Pose.from_quat_wxyz([0.0, 0.0, 1.0, 0.0], [2.0, 0.0, 0.0])
    bad, _ = match_planes(v1.planes, v2.planes, far)
    assert len({tuple(m) for m in bad.tolist()} & {tuple(m) for m in matches.tolist()}) < len(matches)


def test_whole_path_and_refiners(views):
    v1, v2 = views
    res = rgbd_problem(v1, v2)
    p = res.problem
    assert p.num_matches >= 3 and p.image1 is v1.frame.image and p.match_scores.shape == (p.num_matches,)
    for name in ("closed-form", "oneplane-soft", "nume-ref-2"):
        r, t = _err(pg.refiners.get(name).refine(p).pose)
        assert r < 0.5 and t < 0.02, name
    given = rgbd_problem(v1, v2, initial=GT)
    assert given.initial.status == "given" and given.problem.initial is GT
    assert set(res.seconds) == {"planes1", "planes2", "initial", "matching"}


def test_colour_histograms_tell_the_planes_apart(views):
    v1, v2 = views
    e1, e2 = v1.planes.embeddings, v2.planes.embeddings
    np.testing.assert_allclose(np.linalg.norm(e1, axis=1), 1.0)
    matches, _ = match_planes(v1.planes, v2.planes, GT, PlaneMatchingOptions(appearance_weight=0.0))
    same = (e1[matches[:, 0]] * e2[matches[:, 1]]).sum(axis=1)
    assert same.min() > 0.9
    others = e1 @ e2.T
    others[matches[:, 0], matches[:, 1]] = 0
    assert np.median(others) < 0.5
    blank = colour_histograms(v1.frame.image, np.zeros((1,) + v1.frame.image.shape[:2], bool))
    np.testing.assert_allclose(blank, 1 / np.sqrt(blank.shape[1]))


def test_no_hypotheses_without_two_plane_pairs():
    flat = RGBDFrame(np.full((480, 640), 2.0), room.K)
    v = observe_frame(flat)
    assert len(v.planes) == 1
    init = initial_pose(v.planes, v.planes, flat.depth, flat.depth, room.K)
    assert init.status == "no-hypotheses" and np.array_equal(init.pose.R, np.eye(3))


def test_bad_inputs(views):
    v1, v2 = views
    with pytest.raises(ValueError, match="options: expected InitialPoseOptions"):
        initial_pose(v1.planes, v2.planes, v1.frame.depth, v2.frame.depth, room.K, options=PlaneMatchingOptions())
    with pytest.raises(ValueError, match="angle_tol_deg"):
        InitialPoseOptions(angle_tol_deg=-1)
    with pytest.raises(ValueError, match="pose: expected an unbatched Pose"):
        match_planes(v1.planes, v2.planes, np.eye(4))
    other = RGBDFrame(v2.frame.depth, room.K * [[1.1], [1.1], [1]], None)
    with pytest.raises(ValueError, match="different intrinsics"):
        rgbd_problem(v1, other)
    with pytest.raises(ValueError, match="frame2: expected an RGBDFrame or an ObservedFrame"):
        rgbd_problem(v1, "view")
    with pytest.raises(ValueError, match="initial: expected an unbatched Pose"):
        rgbd_problem(v1, v2, initial=np.eye(3))


def test_two_threads_give_the_same_problem():
    (f1, _), (f2, _) = room.frame(CAM1), room.frame(CAM2)
    a, b = rgbd_problem(f1, f2), rgbd_problem(f1, f2, threads=2)
    np.testing.assert_array_equal(a.problem.matches, b.problem.matches)
    np.testing.assert_array_equal(a.problem.initial.R, b.problem.initial.R)
    np.testing.assert_array_equal(a.problem.planes2.masks, b.problem.planes2.masks)
    with pytest.raises(ValueError, match="threads"):
        rgbd_problem(f1, f2, threads=0)
