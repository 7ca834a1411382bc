"""The planegeom reconstruct command on a tiny synthetic set: files Open3D reads back, 100 % AP with
the GT pose on exact planes, pooled metrics, and one-line errors for bad input."""

import json

import numpy as np
import pytest

from bench import cli
from planegeom.reconstruct import FRUSTUM_COLOURS

o3d = pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("set") / "ml.npz"
    assert cli.main(["generate", "--preset", "mp3d-like", "--n", "2", "--seed", "4", "--out", str(path), "--quiet"]) == 0
    return path


def test_gt_pose_on_exact_planes_writes_the_scene_and_scores_100(data, tmp_path, capsys):
    from planegeom.synth import load_dataset

    out = tmp_path / "scene"
    assert cli.main(["reconstruct", "--data", str(data), "--pair", "1", "--method", "gt", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "100.00   100.00   100.00" in text and "precision 100.0 %" in text
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["ap_pct"].values()) == {100.0} and metrics["pairs"] == [1]
    item = load_dataset(data)[1]
    planes = len(item.problem.planes1) + len(item.problem.planes2) - len(item.problem.matches)
    assert metrics["npos"] == planes and metrics["detections"] == planes
    for name in ("scene.ply", "scene.glb"):
        mesh = o3d.io.read_triangle_mesh(str(out / name))
        assert len(mesh.triangles) > 0
        colours = {tuple(c) for c in np.round(np.asarray(mesh.vertex_colors) * 255).astype(int).tolist()}
        # a set without images is coloured by plane: one colour per scene plane, plus the two frustums
        assert set(FRUSTUM_COLOURS) <= colours and len(colours - set(FRUSTUM_COLOURS)) == planes
    image = o3d.io.read_image(str(out / "scene.png"))
    assert np.asarray(image).shape == (720, 960, 3)


def test_a_refiner_over_the_first_pairs(data, capsys, tmp_path):
    assert cli.main(["reconstruct", "--data", str(data), "--pairs", "2", "--method", "closed-form",
                     "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "the first 2 pairs" in text and "AP (%)" in text and "matching: precision" in text
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["pairs"] == [0, 1] and len(metrics["rot_err_deg"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


@pytest.mark.parametrize("argv, message", [
    (["--data", "/nonexistent.npz", "--pair", "0", "--out", "{tmp}"], "no such file"),
    (["--data", "{data}", "--pair", "2", "--out", "{tmp}"], "out of range"),
    (["--data", "{data}", "--pair", "-1", "--out", "{tmp}"], "out of range"),
    (["--data", "{data}", "--pair", "0", "--method", "nope", "--out", "{tmp}"], "no refiner called 'nope'"),
    (["--data", "{data}", "--pair", "0", "--method", "nume-ref-1", "--out", "{tmp}"], "needs images"),
    (["--data", "{data}", "--pair", "0", "--out", "{file}"], "not a directory"),
    (["--data", "{data}", "--pair", "0"], "give --out"),
])
def test_bad_input_is_a_one_line_error(data, tmp_path, capsys, argv, message):
    afile = tmp_path / "afile"
    afile.write_text("x")
    argv = [a.format(data=data, tmp=tmp_path / "o", file=afile) for a in argv]
    assert cli.main(["reconstruct"] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("planegeom: error:")


def test_an_unwritable_out_directory(data, capsys):
    import os

    target = "/proc/planegeom-reconstruct-test"          # no one may create a directory in /proc
    if not os.path.isdir("/proc") or os.path.exists(target):
        pytest.skip("needs a Linux /proc")
    assert cli.main(["reconstruct", "--data", str(data), "--pair", "0", "--out", target]) == 2
    err = capsys.readouterr().err
    assert "out: cannot create" in err and len(err.strip().splitlines()) == 1
