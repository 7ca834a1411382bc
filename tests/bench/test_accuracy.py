"""The accuracy benchmark (planegeom accuracy) and the posterior refiners' throughput bench on tiny sets."""

import json

import numpy as np
import pytest

from bench import cli
from bench.accuracy import ACCURACY_SETS, AccuracyConfig, accuracy_headline, format_accuracy, run_accuracy

pytest.importorskip("open3d")

QUICK = ("plane-map", "plane-map-upright", "closed-form")


def test_report_per_set_beside_the_paper_and_cached(tmp_path):
    config = AccuracyConfig(sets=("scannet-noise-0.1m-5deg", "mp3d-corrupted"), pairs=3, seed=4, methods=QUICK, chosen="plane-map",
                            cache_dir=str(tmp_path / "cache"), workers=1)
    report = run_accuracy(config)
    scannet, corrupted = report["sets"]["scannet-noise-0.1m-5deg"], report["sets"]["mp3d-corrupted"]
    assert scannet["pairs"] == 3 and scannet["source"].startswith("generated")
    assert scannet["paper"]["row"] == "(0.1m, 5°)" and corrupted["paper"]["table"] == "cam_pose"
    assert "summary" in scannet["methods"]["plane-map"] and "summary" in corrupted["methods"]["plane-map-upright"]
    assert "not upright" in scannet["methods"]["plane-map-upright"]["note"]   # ScanNet pairs are not upright
    # the cache gives the same set back
    again = run_accuracy(config)
    assert again["sets"]["mp3d-corrupted"]["source"] == "cache"
    assert again["sets"]["mp3d-corrupted"]["methods"]["closed-form"]["summary"] == corrupted["methods"]["closed-form"]["summary"]
    text = format_accuracy(report)
    assert "plane-map" in text and "paper" in text and "goal met on" in text
    assert accuracy_headline(report)["paper's rows beaten"].endswith("of 2 sets")


def test_a_cache_of_another_set_is_not_used(tmp_path):
    cache = tmp_path / "cache"
    base = dict(sets=("scannet-like",), methods=("closed-form",), chosen="closed-form", cache_dir=str(cache), workers=1)
    run_accuracy(AccuracyConfig(pairs=2, seed=5, **base))
    (path,) = cache.glob("*.npz")
    path.rename(cache / "scannet-like-seed6-n2.npz")          # a file claiming to be another seed's set
    report = run_accuracy(AccuracyConfig(pairs=2, seed=6, **base))
    assert report["sets"]["scannet-like"]["source"].startswith("generated")


def test_config_errors_name_the_argument():
    with pytest.raises(ValueError, match="sets"):
        AccuracyConfig(sets=("no-such-set",))
    with pytest.raises(ValueError, match="chosen"):
        AccuracyConfig(methods=("closed-form",), chosen="plane-map")
    with pytest.raises(ValueError, match="name"):
        AccuracyConfig(methods=("plane-map", "no-such-refiner"))
    with pytest.raises(ValueError, match="pairs"):
        AccuracyConfig(pairs=0)
    assert set(ACCURACY_SETS) >= {"mp3d-like", "scannet-noise-0.3m-15deg", "mp3d-realistic", "mp3d-corrupted"}


def test_accuracy_command_writes_json(tmp_path, capsys):
    path = tmp_path / "a.json"
    argv = ["accuracy", "--sets", "scannet-like", "--pairs", "2", "--seed", "3", "--methods", "plane-map", "closed-form",
            "--chosen", "plane-map", "--cache-dir", str(tmp_path / "c"), "--workers", "1", "--json", str(path), "--quiet"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "scannet-like" in out and "plane-map" in out
    rec = json.loads(path.read_text())
    assert rec["benchmark"] == "accuracy" and "plane-map scannet-like" in rec["headline"]
    assert rec["report"]["sets"]["scannet-like"]["methods"]["plane-map"]["summary"]["count"] == 2


def test_mapbench_reports_rates(tmp_path, capsys):
    path = tmp_path / "m.json"
    assert cli.main(["mapbench", "--pairs", "50", "--planes", "5", "--repeats", "1", "--json", str(path)]) == 0
    report = json.loads(path.read_text())["report"]
    for name in ("plane-map", "plane-map-upright"):
        r = report["refiners"][name]
        assert r["pairs_per_s"] > 0 and np.isfinite(r["cpu_pairs_per_s"])
    assert "pairs/s" in capsys.readouterr().out


def test_plane_map_tuning_pieces():
    from bench.plane_map_tune import fit_student_t, run_plane_map_tune, training_sets

    rng = np.random.default_rng(0)
    nu, c = 1.5, 0.3
    x = c * rng.standard_normal((20000, 3)) / np.sqrt(rng.chisquare(nu, (20000, 1)) / nu)
    fit_nu, fit_c = fit_student_t(x)
    assert abs(fit_nu - nu) < 0.1 and abs(fit_c - c) < 0.02
    assert len(training_sets()) == 10 and "mp3d-train corrupted" in training_sets()
    with pytest.raises(ValueError, match="test seed"):
        run_plane_map_tune(((0, 10),))


def test_nopesac_map_tuning_fits_the_head_errors_and_descends(monkeypatch):
    import bench.plane_map_tune as tune

    with pytest.raises(ValueError, match="test seed"):
        tune.run_nopesac_map_tune("mp3d", ((0, 10),))
    with pytest.raises(ValueError, match="family"):
        tune.run_nopesac_map_tune("kitti", ((1, 2),), progress=False)
    monkeypatch.setattr(tune, "PRIOR_STEPS", {"rotation_prior_scale_deg": 1.3})
    chosen, score, log = tune.run_nopesac_map_tune("scannet", ((1, 6),), rounds=1, progress=False)
    assert set(chosen) == {"rotation_prior_scale_deg"} and np.isfinite(score) and log[0].startswith("start")
    assert 0 < chosen["rotation_prior_scale_deg"] < 90
