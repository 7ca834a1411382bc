"""The side-by-side comparison (the main job) on a tiny set."""

import numpy as np
import pytest

from bench import cli
from bench.compare import CompareConfig, format_compare, run_compare

pytest.importorskip("open3d")


def test_compare_runs_every_requested_refiner_and_skips_what_cannot_run(capsys):
    config = CompareConfig(pairs=3, seed=2, rgb=False, slow_pairs=1,
                           methods=("initial", "closed-form", "nume-ref-1", "sparseplanes-discrete", "sparseplanes-exact"))
    items, runs, _ = run_compare(config)
    by = {r.name: r for r in runs}
    assert by["nume-ref-1"].summary is None and "images" in by["nume-ref-1"].note
    assert by["sparseplanes-exact"].pairs == 1 and "slow" in by["sparseplanes-exact"].note
    assert by["closed-form"].pairs == 3 and by["sparseplanes-discrete"].pairs == 3
    # exact oracle planes: the closed form is at least as good as the initial pose on every pair
    assert np.all(by["closed-form"].rot_err_deg <= by["initial"].rot_err_deg + 1e-9)
    text = format_compare(config, items, runs, 1.0)
    assert "ms/pair" in text and "closed-form" in text and "skipped" in text


def test_compare_command(capsys, tmp_path):
    out = tmp_path / "s.npz"
    assert cli.main(["generate", "--preset", "mp3d-like", "--n", "2", "--out", str(out), "--quiet"]) == 0
    assert cli.main(["compare", "--data", str(out), "--methods", "initial", "oneplane-soft", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "oneplane-soft" in text and "2 pairs" in text


def test_generate_report_and_plot(capsys, tmp_path):
    png = tmp_path / "r.png"
    assert cli.main(["generate", "--preset", "scannet-like", "--n", "3", "--report", "--plot", str(png), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "initial rotation median (deg)" in text and png.stat().st_size > 1000
    assert cli.main(["generate", "--preset", "mp3d-like", "--n", "2", "--quiet"]) == 2  # nothing would be kept
