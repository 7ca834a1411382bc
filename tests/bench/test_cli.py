"""The planegeom command: version, demo, micro-benchmark, argument errors."""

import json

import pytest

import planegeom
from bench import cli
from bench.demo import DemoConfig, format_demo, run_demo


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"planegeom {planegeom.__version__}"


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2
    assert "demo" in capsys.readouterr().out


def test_demo_prints_every_quick_plane_only_method(capsys):
    assert cli.main(["demo", "--pairs", "60", "--planes", "6", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    for name in planegeom.refiners.names():
        cls = planegeom.refiners.refiner_class(name)
        assert (name in out) == (not cls.requires and not cls.slow), name
        if name in out and cls.unavailable():
            assert f"{name}: unavailable: {cls.unavailable()}" in out
    assert "Translation" in out and "Rotation" in out and "ms/pair" in out


def test_demo_refiners_beat_the_initial_pose():
    summaries, _, _ = run_demo(DemoConfig(pairs=300, seed=1))
    for name in ("ransac-3pl", "ransac-2pl", "oneplane-maxscore", "oneplane-soft", "oneplane-mincost"):
        assert summaries[name].rot_median_deg < summaries["initial"].rot_median_deg, name


def test_demo_is_deterministic():
    a, _, _ = run_demo(DemoConfig(pairs=50, seed=5))
    b, _, _ = run_demo(DemoConfig(pairs=50, seed=5))
    assert a == b


def test_format_demo_has_title():
    config = DemoConfig(pairs=20)
    s, ms, notes = run_demo(config)
    assert format_demo(config, s, ms, notes).splitlines()[0].startswith("planegeom")


def test_microbench_small(tmp_path, capsys):
    path = tmp_path / "r.json"
    assert cli.main(["microbench", "--pairs", "200", "--planes", "4", "--repeats", "1", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "pairs/s" in out and "closed form" in out
    report = json.loads(path.read_text())["report"]   # the results record holds the full report
    assert report["pairs"] == 200 and all(r["pairs_per_s"] > 0 for r in report["stages"].values())




@pytest.mark.parametrize("argv", [["demo", "--pairs", "0"], ["demo", "--planes", "x"], ["microbench", "--repeats", "-1"]])
def test_bad_arguments_exit_with_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "expected a positive integer" in err or "invalid int value" in err


def test_bad_values_report_the_argument(capsys):
    assert cli.main(["demo", "--pairs", "10", "--outliers", "1.5"]) == 2
    assert "outlier_ratio" in capsys.readouterr().err
