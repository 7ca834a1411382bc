"""Every user error of the planegeom command is one line on stderr naming the argument or file, exit status 2;
a bug keeps its traceback; nothing is generated or trained before the outputs are known to be writable."""

import os

import numpy as np
import pytest

import bench.generate
import bench.tune
import planegeom.synth
from bench import cli

UNWRITABLE = "/sys/planegeom-test"   # even root may not create files in sysfs


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a pair is generated or a training step runs (the error must come first)."""
    def forbidden(*args, **kwargs):
        raise AssertionError("work started before the error")
    # every module that binds the name at import is imported above, so the patches are undone with the test
    for module in (planegeom.synth, bench.generate, bench.tune):
        monkeypatch.setattr(module, "generate", forbidden)
    import learned.train
    monkeypatch.setattr(learned.train, "training_data", forbidden)


@pytest.fixture(scope="module")
def set_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("set") / "good.npz"
    items = planegeom.synth.generate("mp3d-like", 3, 0)
    planegeom.synth.save_dataset(path, items, planegeom.synth.preset_meta(planegeom.synth.get_preset("mp3d-like"), 0, 3))
    return path


def _without(set_file, tmp_path, field):
    with np.load(set_file, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != field}
    path = tmp_path / f"no-{field}.npz"
    np.savez(path, **arrays)
    return str(path)


def _cases():
    """(id, argv builder taking tmp_path, expected start of the message)."""
    out = [
        ("generate --out in a missing folder", lambda d: ["generate", "--out", str(d / "no" / "x.npz")], "out: the folder"),
        ("generate --out a folder", lambda d: ["generate", "--out", str(d)], "out: "),
        ("generate --out unwritable", lambda d: ["generate", "--out", f"{UNWRITABLE}.npz"], "out: "),
        ("generate --out without .npz", lambda d: ["generate", "--out", str(d / "nosuffix")], "out: expected a file name ending in .npz"),
        ("generate --plot in a missing folder", lambda d: ["generate", "--plot", str(d / "no" / "x.png")], "plot: the folder"),
        ("generate --plot a folder", lambda d: ["generate", "--plot", str(d)], "plot: "),
        ("generate --plot unwritable", lambda d: ["generate", "--plot", f"{UNWRITABLE}.png"], "plot: "),
        ("generate --report beside an unwritable --out", lambda d: ["generate", "--report", "--out", f"{UNWRITABLE}.npz"], "out: "),
        ("microbench --json in a missing folder", lambda d: ["microbench", "--json", str(d / "no" / "r.json")], "json: the folder"),
        ("microbench --json a folder", lambda d: ["microbench", "--json", str(d)], "json: "),
        ("microbench --json unwritable", lambda d: ["microbench", "--json", f"{UNWRITABLE}.json"], "json: "),
        ("compare --json unwritable", lambda d: ["compare", "--json", f"{UNWRITABLE}.json"], "json: "),
        ("results --out in a missing folder", lambda d: ["results", "--dir", str(d), "--out", str(d / "no" / "R.md")], "out: the folder"),
        ("tune an unknown method", lambda d: ["tune", "--methods", "no-such-refiner"], "methods: no tuning grid for 'no-such-refiner'"),
        ("train --out an existing file", lambda d: ["train", "--out", str(_touch(d / "file"))], "out_dir: "),
        ("train --out unwritable", lambda d: ["train", "--out", f"{UNWRITABLE}/run"], "out_dir: "),
        ("compare --data a missing file", lambda d: ["compare", "--data", str(d / "none.npz")], "path: no such file"),
    ]
    return out


def _touch(path):
    path.write_text("")
    return path


@pytest.mark.parametrize("case", _cases(), ids=[c[0] for c in _cases()])
def test_a_user_error_is_one_line_and_status_2(case, tmp_path, capsys, no_work):
    _, argv, message = case
    args = argv(tmp_path)
    before = sorted(os.listdir(tmp_path))
    assert cli.main(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"planegeom: error: {message}"), lines[0]
    assert "Traceback" not in captured.err
    assert sorted(os.listdir(tmp_path)) == before   # nothing written, not even a temporary file


REQUIRED = ["meta", "template_set", "overlap", "pose_R", "K", "mask_shape", "matches", "matches_count", "det1_masks",
            "det2_embeddings", "source1"]


@pytest.mark.parametrize("field", REQUIRED)
def test_a_set_file_missing_an_array_is_one_line(field, set_file, tmp_path, capsys):
    path = _without(set_file, tmp_path, field)
    assert cli.main(["compare", "--data", path, "--methods", "initial", "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planegeom: error: path: ") and f"'{field}' is missing" in lines[0]
    assert os.path.basename(path) in lines[0]


def test_generate_refuses_a_set_too_large_for_memory_before_generating_it(tmp_path, capsys, monkeypatch):
    made = []
    real = bench.generate.generate
    monkeypatch.setattr(bench.generate, "generate", lambda preset, n, seed, **kw: made.append(n) or real(preset, n, seed, **kw))
    assert cli.main(["generate", "--n", "1000000000", "--out", str(tmp_path / "big.npz")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planegeom: error: n: 1000000000 pairs of mp3d-like need about")
    assert "generate at most" in lines[0]
    assert made == [1]   # only the one pair that measures a pair's memory
    assert os.listdir(tmp_path) == []


def test_a_bug_keeps_its_traceback(monkeypatch):
    def bug(args):
        raise RuntimeError("a bug")
    monkeypatch.setattr(cli, "_demo", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["demo"])


def test_ctrl_c_is_one_line_and_status_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_demo", interrupted)
    assert cli.main(["demo"]) == 130
    assert capsys.readouterr().err.strip() == "planegeom: interrupted"
