"""The RGB-D benchmark and its command, on a synthetic folder and on the shared real frames."""

import json

import numpy as np
import pytest

from bench import cli
from bench.rgbd import RGBDBenchConfig, format_rgbd, run_rgbd_bench
from tests.planegeom.rgbd import room
from tests.planegeom.rgbd.test_datasets import _log, _write_png

pytest.importorskip("open3d")


def _room_folder(tmp_path):
    tmp_path.mkdir(parents=True)
    (tmp_path / "camera_primesense.json").write_text(
        '{"width": 640, "height": 480, "intrinsic_matrix": [525.0, 0, 0, 0, 525.0, 0, 319.5, 239.5, 1]}')
    seq = tmp_path / "room"
    cams = {0: room.camera(20.0, [-0.8, 0.2, -1.0]), 1: room.camera(65.0, [-1.0, 0.0, 0.5], pitch_deg=5.0)}
    for k, cam in cams.items():
        depth, _, image = room.render(cam)
        _write_png(seq / "depth" / f"{k:05d}.png", np.rint(depth * 1000).astype(np.uint16))
        _write_png(seq / "image" / f"{k:05d}.png", image[..., ::-1])
    (seq / "trajectory.log").write_text(_log({k: c.as_matrix() for k, c in cams.items()}))
    (seq / "pairs.csv").write_text("frame_a,frame_b\n0,1\n0,7\n")
    return tmp_path


def test_benchmark_on_a_synthetic_folder(tmp_path, capsys):
    folder = _room_folder(tmp_path / "data")
    out = tmp_path / "out"
    assert cli.main(["rgbd", "--dataset", str(folder), "--out", str(out), "--refiners", "initial", "closed-form",
                     "--quiet"]) == 0
    text = capsys.readouterr().out
    report = json.loads((out / "rgbd.json").read_text())
    (pair,) = report["pairs"]
    assert pair["pair"] == "0-1" and pair["planes1"] >= 4 and pair["matches"] >= 3
    assert pair["matches_confirmed"] == pair["gt_pose_matches"] == pair["matches"]
    for name in ("initial", "closed-form"):
        m = pair["methods"][name]
        assert m["rot_deg"] < 0.05 and m["trans_m"] < 0.005 and m["scene_m"] < 0.01 and m["seconds"] > 0
        assert pair["gt_matched"][name]["rot_deg"] < 0.05
    b = pair["baseline"]
    assert 0 <= b["rot_deg"] <= 180 and b["seconds"] > 0 and 0 <= b["fitness"] <= 1  # FPFH may fail on a bare box
    assert report["skipped"][0]["pair"] == "0-7" and "no ground-truth pose" in report["skipped"][0]["reason"]
    rows = {r["method"]: r for r in report["summary"]["all"]}
    assert rows["planes + initial"]["success"] == 1 and rows["open3d-fpfh"]["pairs"] == 1
    assert "skipped: frame 7 has no ground-truth pose" in text and "open3d-fpfh" in text


def test_benchmark_rejects_unknown_refiners(tmp_path):
    with pytest.raises(ValueError, match="no refiner called 'magic'"):
        run_rgbd_bench(RGBDBenchConfig(dataset=str(tmp_path), refiners=("magic",)))


def test_real_pairs_end_to_end(shared_dir):
    """Three wide ICL-NUIM pairs (41 to 66 degrees, 1.1 to 1.5 m): the planar path meets 10 deg / 0.2 m."""
    import planegeom as pg
    from planegeom.rgbd import load_rgbd_pairs, rgbd_problem

    pairs = {p.name: p for p in load_rgbd_pairs(shared_dir / "data/external/icl_nuim_livingroom1_open3d/clean_micro")}
    for name in ("60-180", "45-135", "30-165"):
        p = pairs[name]
        res = rgbd_problem(p.frame1, p.frame2)
        assert len(res.problem.planes1) >= 5 and res.problem.num_matches >= 3
        pose = pg.refiners.get("oneplane-soft").refine(res.problem).pose
        assert float(pg.rotation_error_deg(pose.R, p.gt_pose.R)) <= 10, name
        assert float(pg.translation_error_m(pose.t, p.gt_pose.t)) <= 0.2, name


def test_format_handles_an_empty_report():
    report = {"config": {"dataset": "d", "refiners": ["initial"], "method": "patches"}, "pairs": [], "skipped": [],
              "summary": {"all": []}, "scene_ap": None}
    assert "best planar refiner: initial" in format_rgbd(report)
