"""The side-by-side comparison (the main job) on a tiny set."""

import numpy as np
import pytest

from bench import cli
from bench.compare import CompareConfig, format_compare, run_compare

pytest.importorskip("open3d")


def test_compare_runs_every_requested_refiner_and_skips_what_cannot_run(capsys):
    config = CompareConfig(pairs=3, seed=2, rgb=False, slow_pairs=1,
                           methods=("initial", "closed-form", "nume-ref-1", "sparseplanes-discrete", "sparseplanes-exact"))
    items, runs, _, family = run_compare(config)
    by = {r.name: r for r in runs}
    assert by["nume-ref-1"].summary is None and "images" in by["nume-ref-1"].note
    assert by["sparseplanes-exact"].pairs == 1 and "slow" in by["sparseplanes-exact"].note
    assert by["closed-form"].pairs == 3 and by["sparseplanes-discrete"].pairs == 3
    # exact oracle planes: the closed form is at least as good as the initial pose on every pair
    assert np.all(by["closed-form"].rot_err_deg <= by["initial"].rot_err_deg + 1e-9)
    text = format_compare(config, items, runs, 1.0, family)
    assert "ms/pair" in text and "closed-form" in text and "skipped" in text
    assert family == "mp3d" and "the paper's Matterport3D rows" in text


def test_compare_command(capsys, tmp_path):
    # A ScanNet-like file is printed beside the paper's ScanNet rows: the file records its family.
    out = tmp_path / "s.npz"
    assert cli.main(["generate", "--preset", "scannet-like", "--n", "2", "--out", str(out), "--quiet"]) == 0
    assert cli.main(["compare", "--data", str(out), "--methods", "initial", "oneplane-soft", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "oneplane-soft" in text and "2 pairs" in text
    assert "the paper's ScanNet rows" in text and "Matterport3D" not in text


def test_generate_report_and_plot(capsys, tmp_path):
    png = tmp_path / "r.png"
    assert cli.main(["generate", "--preset", "scannet-like", "--n", "3", "--report", "--plot", str(png), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "initial rotation median (deg)" in text and png.stat().st_size > 1000
    assert cli.main(["generate", "--preset", "mp3d-like", "--n", "2", "--quiet"]) == 2  # nothing would be kept


def test_tune_reports_the_best_grid_setting():
    from bench.tune import GRIDS, format_tune, run_tune

    result, init = run_tune("mp3d-realistic-train", pairs=4, seed=9, refiners=["ransac-2pl"])
    opts, best, default = result["ransac-2pl"]
    assert set(opts) == set(GRIDS["ransac-2pl"]) and all(v in GRIDS["ransac-2pl"][k] for k, v in opts.items())
    assert np.all(np.isfinite(best)) and np.all(np.isfinite(default))
    assert "ransac-2pl" in format_tune(result, init, "mp3d-realistic-train", 4, 9)


def test_synthbench_reports_rates():
    from bench.synthetic_throughput import format_synthetic_report, run_synthetic_throughput

    report = run_synthetic_throughput(test_pairs=2, train_presets=("mp3d-train",), train_pairs=4, workers=1)
    assert report["test set, one core (pairs/s)"] > 0 and report["mp3d-train stream, one core (pairs/s)"] > 0
    assert "target" not in format_synthetic_report(report).splitlines()[-1]   # a one-core stream: no target
    # The stream target is shown beside streams with workers; the test set's beside the test set.
    lines = format_synthetic_report({"cpus": 2, "pinning": "pinned", "mp3d-train stream, 2 workers (pairs/s)": 600.0,
                                     "scannet-realistic-train stream, 2 workers: CPU per pair (ms)": 3.1,
                                     "test set, one core (pairs/s)": 20.0,
                                     "mp3d-train stream, one core (pairs/s)": 300.0}).splitlines()
    assert lines[1].endswith("target >= 500.0") and lines[3].endswith("target >= 16.7") and "target" not in lines[4]
    assert lines[2].endswith(" 3.10")                    # a diagnostic in ms: no target, two decimals
    assert len({len(line.split("   target")[0]) for line in lines[1:]}) == 1   # the values line up


def test_stream_diagnostics_account_for_the_workers_cpu_time():
    import os

    from bench.synthetic_throughput import _cpu_seconds, _stream_rate

    assert _cpu_seconds(os.getpid()) > 0
    assert _cpu_seconds(2**22 + 12345) is None          # beyond Linux's largest pid: no such process
    if not os.path.exists(f"/proc/{os.getpid()}/stat"):
        pytest.skip("no /proc to read CPU times from")
    rate, diag = _stream_rate("scannet-train", 480, 2, 0)
    assert rate > 0 and set(diag) == {"CPU per pair (ms)", "least busy worker (%)"}
    # Two workers of a CPU-bound stream: about a CPU each (CPU times come in 10 ms ticks, a few % of
    # the window), at 0.3 ms to a few ms of CPU per pair.
    assert 0.2 < diag["CPU per pair (ms)"] < 50 and 10 < diag["least busy worker (%)"] <= 110
    assert _stream_rate("scannet-train", 8, 1, 0)[1] == {}


def test_stage_times_sum_to_the_total():
    from bench.synthetic_throughput import format_stage_times, run_stage_times

    ms = run_stage_times("mp3d-train", pairs=8, seed=3)
    assert set(ms) == {"room (scene generation)", "ray casting", "screening (shared planes, overlap)", "ground truth",
                       "camera pairs, other", "observation models", "total"}
    assert all(v >= 0 for v in ms.values()) and ms["ray casting"] > 0 and ms["observation models"] > 0
    assert "ray casting" in format_stage_times("mp3d-train", ms)
    from planegeom.synth import camera_search, observations
    assert camera_search._render_pairs.__name__ == "_render_pairs"   # the wrappers are removed again
    assert observations.room_camera_pairs.__name__ == "room_camera_pairs"


def _observed_pairs(n, rgb):
    from tests.planegeom.io.synthetic_pairs import synthetic_observed

    return synthetic_observed(n, rgb)


def test_compare_reads_sparseplanes_json_and_skips_refiners_without_images(capsys, tmp_path):
    import planegeom.io as pio

    pairs, cameras = _observed_pairs(2, False)
    path = tmp_path / "pairs.json"
    pio.write_sparseplanes_json(path, pairs, cameras)
    assert cli.main(["compare", "--data", str(path), "--methods", "initial", "closed-form", "homo-ref", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 pairs of" in text and "homo-ref: skipped: the problems have no images" in text
    assert "start from the identity" in text and "oracle matching" in text
    config = CompareConfig(data=str(path), methods=("closed-form",))
    _, runs, _, _ = run_compare(config)
    # annotated planes and correspondences: the closed form recovers the ground truth
    assert runs[0].rot_err_deg.max() < 1e-6 and runs[0].trans_err_m.max() < 1e-6


def test_compare_reads_observation_files_and_leaves_out_pairs_without_truth(capsys, tmp_path):
    import dataclasses

    import planegeom.io as pio

    pairs, _ = _observed_pairs(2, True)
    with_initial = dataclasses.replace(pairs[0], initial=pairs[0].truth.pose)
    no_truth = dataclasses.replace(pairs[1], truth=None)
    path = tmp_path / "obs.npz"
    pio.save_observations(path, [with_initial, no_truth, pairs[1]])
    assert cli.main(["compare", "--data", str(path), "--methods", "initial", "homo-ref", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 pairs of" in text and "1 of 3 pairs have no ground-truth pose and are left out" in text
    assert "1 of 2 pairs have no initial pose" in text and "homo-ref: skipped" not in text
    pio.save_observations(path, [no_truth])
    assert cli.main(["compare", "--data", str(path), "--quiet"]) == 2
    assert "none of the 1 pairs" in capsys.readouterr().err
