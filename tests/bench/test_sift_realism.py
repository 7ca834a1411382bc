"""The texture-realism measurement: depth planes' correspondences by the ground-truth pose, masks for a
view without depth, and the report on the real frames."""

import json

import numpy as np
import pytest

from planegeom import PlaneSet, Pose
from planegeom.planes import warp_planes

pytest.importorskip("cv2")

from bench import cli  # noqa: E402
from bench.sift_realism import (  # noqa: E402
    SiftRealismConfig, format_sift_realism, match_planes_by_pose, project_plane_masks,
    run_sift_realism, sift_realism_headline,
)

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
#: A wall 5 m ahead and a floor 1.2 m below the camera (OpenCV frame: y down), n . X = d, d > 0.
NORMALS = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
OFFSETS = np.array([5.0, 1.2])


def _render(normals, offsets):
    """Exact z-depth (H, W) and plane ids (H, W) of the nearest of the planes along each pixel ray."""
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    slope = rays @ normals.T
    z = np.where(slope > 1e-9, offsets / np.maximum(slope, 1e-9), np.inf)
    ids = np.argmin(z, axis=-1)
    depth = np.take_along_axis(z, ids[..., None], axis=-1)[..., 0]
    return np.where(np.isfinite(depth), depth, 0.0), ids


def _iou(a, b):
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def _second_view():
    c, s = np.cos(np.radians(15.0)), np.sin(np.radians(15.0))
    pose = Pose(np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]), np.array([0.4, 0.0, 0.3]))
    n2, d2 = warp_planes(NORMALS, OFFSETS, pose.R, pose.t)
    return pose, n2, d2


def test_planes_correspond_by_the_ground_truth_pose():
    depth1, ids1 = _render(NORMALS, OFFSETS)
    pose, n2, d2 = _second_view()
    depth2, ids2 = _render(n2, d2)
    # View 2 lists the planes in the other order, with a third plane (a ceiling) that view 1 lacks.
    view1 = PlaneSet(NORMALS, OFFSETS, masks=np.stack([ids1 == k for k in range(2)]))
    view2 = PlaneSet(np.r_[n2[::-1], [[0.0, -1.0, 0.0]]], np.r_[d2[::-1], 1.5],
                     masks=np.stack([ids2 == 1, ids2 == 0, np.zeros_like(ids2, bool)]))
    matches = match_planes_by_pose(view1, depth1, view2, depth2, pose, K)
    assert sorted(map(tuple, matches.tolist())) == [(0, 1), (1, 0)]
    # A pose 30 degrees further round and 0.5 m lower warps both planes elsewhere: nothing corresponds.
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    wrong = Pose(turn @ pose.R, pose.t + np.array([0.0, 0.5, 0.0]))
    assert len(match_planes_by_pose(view1, depth1, view2, depth2, wrong, K)) == 0
    empty = PlaneSet(np.zeros((0, 3)), np.zeros(0), masks=np.zeros((0, 480, 640), bool))
    assert match_planes_by_pose(empty, depth1, view2, depth2, pose, K).shape == (0, 2)


def test_masks_projected_into_a_view_without_depth():
    depth1, ids1 = _render(NORMALS, OFFSETS)
    pose, n2, d2 = _second_view()
    depth2, ids2 = _render(n2, d2)
    # The view-2 pixels whose surface point view 1 sees too (wall and floor hide nothing from each other).
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    X2 = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1) * depth2[..., None]
    X1 = (X2 - pose.t) @ pose.R
    x1 = X1 @ K.T
    col, row = x1[..., 0] / x1[..., 2], x1[..., 1] / x1[..., 2]
    seen = (X1[..., 2] > 0) & (col > -0.5) & (col < 639.5) & (row > -0.5) & (row < 479.5)
    masks1 = np.stack([ids1 == k for k in range(2)])
    masks2 = project_plane_masks(masks1, depth1, pose, K, (480, 640))
    assert masks2.shape == (2, 480, 640)
    for k in range(2):
        assert _iou(masks2[k], (ids2 == k) & seen) > 0.95


@pytest.fixture(scope="module")
def tum_report(shared_dir):
    return run_sift_realism(SiftRealismConfig(pairs=0, sources=("tum-fr3",),
                                              data_root=str(shared_dir / "data" / "external")))


def test_the_real_tum_pairs_have_correct_matches_on_their_planes(tum_report):
    pairs = tum_report["real"]["pairs"]
    assert len(pairs) == 8 and {p["source"] for p in pairs} == {"tum-fr3"}
    for p in pairs:
        assert len(p["correct"]) == p["planes"] and np.all(np.array(p["correct"]) <= np.array(p["putative"]))
    narrow = min(pairs, key=lambda p: p["rotation_deg"])
    assert narrow["rotation_deg"] < 8 and max(narrow["correct"]) >= 20      # the desk, 5 degrees apart
    assert narrow["homography_planes"] >= 1 and narrow["essential_inliers"] >= 15
    widest = max(pairs, key=lambda p: p["rotation_deg"])
    assert widest["rotation_deg"] > 100 and sum(widest["correct"]) <= 3      # little left in common
    summary = tum_report["real"]["summary"]["all"]
    assert summary["pairs"] == 8 and summary["planes"] == sum(p["planes"] for p in pairs)
    assert "real tum-fr3" in format_sift_realism(tum_report)


def test_the_report_is_data(tum_report):
    back = json.loads(json.dumps(tum_report))
    assert back["real"]["summary"]["all"]["planes"] == tum_report["real"]["summary"]["all"]["planes"]
    headline = sift_realism_headline(tum_report)
    assert list(headline) == ["real"] and "8 pairs" in headline["real"]


def test_bad_options_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="pairs"):
        SiftRealismConfig(pairs=-1)
    with pytest.raises(ValueError, match="tolerance_px"):
        SiftRealismConfig(tolerance_px=0.0)
    with pytest.raises(ValueError, match="textured_share"):
        SiftRealismConfig(textured_share=1.5)
    with pytest.raises(ValueError, match="preset"):
        SiftRealismConfig(preset="mp3d-lik")
    assert cli.main(["siftrealism", "--pairs", "0", "--data-root", str(tmp_path)]) == 2
    assert "data_root" in capsys.readouterr().err
