"""Readers of the Redwood / ICL-NUIM and TUM layouts: on small folders written here, and on the shared
real frames when they are present."""

import numpy as np
import pytest

import planegeom as pg
from planegeom.rgbd import load_rgbd_pairs, read_depth_png, read_trajectory_log, read_tum_trajectory
from planegeom.rgbd.datasets import TUM_FR3_K

from . import room


def _write_png(path, array):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def _log(poses):
    lines = []
    for i, T in poses.items():
        lines.append(f"{i} {i} {i + 1}")
        lines += [" ".join(repr(float(v)) for v in row) for row in T]
    return "\n".join(lines) + "\n"


def test_redwood_folder(tmp_path):
    c1, c2 = room.camera(0.0, [0.0, 0.0, 0.0]), room.camera(30.0, [0.5, 0.0, 0.2])
    (tmp_path / "camera_primesense.json").write_text(
        '{"width": 640, "height": 480, "intrinsic_matrix": [525.0, 0, 0, 0, 525.0, 0, 319.5, 239.5, 1]}')
    seq = tmp_path / "seq"
    for k, cam in ((0, c1), (15, c2)):
        depth, _, image = room.render(cam)
        _write_png(seq / "depth" / f"{k:05d}.png", np.rint(depth * 1000).astype(np.uint16))
        _write_png(seq / "image" / f"{k:05d}.jpg", image[..., ::-1])
    (seq / "trajectory.log").write_text(_log({0: c1.as_matrix(), 15: c2.as_matrix()}))
    (seq / "pairs.csv").write_text("# comment\nframe_a,frame_b,rot_deg\n0,15,30\n0,30,1\n")
    pairs = load_rgbd_pairs(tmp_path)
    assert [(p.dataset, p.name) for p in pairs] == [("seq", "0-15"), ("seq", "0-30")]
    good, missing = pairs
    np.testing.assert_allclose(good.gt_pose.as_matrix(), c2.inverse().compose(c1).as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(good.frame1.K, room.K)
    assert abs(good.frame1.depth.max() - room.render(c1)[0].max()) < 1e-3
    assert good.frame1.image.shape == (480, 640, 3)
    assert missing.frame1 is None and "frame 30 has no ground-truth pose" in missing.missing


def test_tum_folder_interpolates_the_trajectory(tmp_path):
    from scipy.spatial.transform import Rotation

    q0, q1 = Rotation.from_euler("y", [[0], [20]], degrees=True).as_quat()
    (tmp_path / "groundtruth.txt").write_text(
        f"# ground truth\n10.0 0 0 0 {' '.join(map(str, q0))}\n12.0 2 0 0 {' '.join(map(str, q1))}\n")
    depth = np.full((480, 640), 2.0)
    for t in ("10.5", "11.5"):
        _write_png(tmp_path / "depth" / f"{t}.png", np.full((480, 640), 2.0 * 5000, np.uint16))
        _write_png(tmp_path / "rgb" / f"{t}.png", np.zeros((480, 640, 3), np.uint8))
    (tmp_path / "pairs.csv").write_text("image_a,image_b,rot_deg\n10.5,11.5,10\n10.5,13.0,5\n")
    good, missing = load_rgbd_pairs(tmp_path, "tum")
    assert good.name == "10.5-11.5" and good.dataset == "tum"
    w_a = pg.Pose(Rotation.from_euler("y", 5, degrees=True).as_matrix(), [0.5, 0, 0])
    w_b = pg.Pose(Rotation.from_euler("y", 15, degrees=True).as_matrix(), [1.5, 0, 0])
    np.testing.assert_allclose(good.gt_pose.as_matrix(), w_b.inverse().compose(w_a).as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(good.frame1.K, TUM_FR3_K)
    np.testing.assert_allclose(good.frame2.depth, depth)
    assert "outside the ground-truth trajectory" in missing.missing and "13.0 has no depth" in missing.missing
    times, pos, quat = read_tum_trajectory(tmp_path / "groundtruth.txt")
    assert times.tolist() == [10.0, 12.0] and quat.shape == (2, 4)


def test_bad_folders_and_files(tmp_path):
    with pytest.raises(ValueError, match="no such directory"):
        load_rgbd_pairs(tmp_path / "none")
    with pytest.raises(ValueError, match="no pairs.csv"):
        load_rgbd_pairs(tmp_path)
    (tmp_path / "pairs.csv").write_text("a,b\n")
    with pytest.raises(ValueError, match="neither trajectory.log nor groundtruth.txt"):
        load_rgbd_pairs(tmp_path)
    (tmp_path / "t.log").write_text("0 0 1\n1 0 0 0\n")
    with pytest.raises(ValueError, match="blocks of 5 lines"):
        read_trajectory_log(tmp_path / "t.log")
    _write_png(tmp_path / "rgb.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="16-bit one-channel"):
        read_depth_png(tmp_path / "rgb.png", 1000)
    with pytest.raises(ValueError, match="scale"):
        read_depth_png(tmp_path / "rgb.png", 0)


def test_shared_real_frames(shared_dir):
    """The shared ICL-NUIM and TUM folders: pairs, intrinsics and ground truth as their READMEs give them."""
    ext = shared_dir / "data" / "external"
    pairs = load_rgbd_pairs(ext)
    by = {}
    for p in pairs:
        by.setdefault(p.dataset, []).append(p)
    assert len(by["icl_nuim_livingroom1_open3d/clean_micro"]) == 105
    assert len(by["icl_nuim_livingroom1_open3d/gt5"]) == 10
    tum = by["tum_fr3_long_office_household"]
    assert len(tum) == 28 and all("has no depth image" in p.missing for p in tum)  # one frame has depth, no GT
    p = next(p for p in by["icl_nuim_livingroom1_open3d/clean_micro"] if p.name == "60-180")
    assert abs(float(pg.rotation_angle_deg(p.gt_pose.R)) - 66.27) < 0.01            # pairs.csv: 66.27 deg, 1.468 m
    assert abs(float(np.linalg.norm(p.gt_pose.inverse().t)) - 1.468) < 1e-3
    np.testing.assert_allclose(p.frame1.K, [[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    assert 1.0 < np.median(p.frame1.depth[p.frame1.depth > 0]) < 3.0                  # millimetres read as metres
