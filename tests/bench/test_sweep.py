"""planegeom sweep: grid expansion, option parsing, cache keys, resuming after a kill, and the same bytes
serially, with joblib and on a Dask LocalCluster."""

import ast
import csv
import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import planegeom as pg
from bench import cli
from bench.sweep import SweepConfig, expand, parse_option, run_sweep
from bench.sweep import cell as sweep_cell
from bench.sweep import version
from bench.sweep.cache import cell_key, load_cell
from bench.sweep.grid import grid_points
from planegeom.synth import random_pairs

REPO = Path(__file__).resolve().parents[2]

#: 2 noise levels x 2 outlier ratios x (closed-form + oneplane-soft at two temperatures) = 12 cells.
SMALL = SweepConfig(normal_noise_deg=(0.0, 2.0), offset_noise_m=(0.0, 0.05), outlier_ratio=(0.0, 0.3),
                    num_planes=(6,), methods=("closed-form", "oneplane-soft"),
                    options=(("oneplane-soft", "temperature", (0.5, 2.0)),), pairs=12, seed=3)


def _keys(config):
    return [cell_key(s.inputs(), version.code_version(s.method)) for s in expand(config)]


def _bytes(out: Path) -> tuple[bytes, bytes]:
    return (out / "sweep.json").read_bytes(), (out / "sweep.csv").read_bytes()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """SMALL run serially into a fresh folder: (folder, SweepRun)."""
    out = tmp_path_factory.mktemp("reference")
    return out, run_sweep(SMALL, out)


@pytest.fixture
def count_cells(monkeypatch):
    """Count the cells computed in this process (the serial path); returns the list of their methods."""
    calls = []
    real = sweep_cell.compute_cell

    def counted(spec, code):
        calls.append(spec.method)
        return real(spec, code)

    monkeypatch.setattr(sweep_cell, "compute_cell", counted)
    return calls


# --- the grid ---------------------------------------------------------------------------------------------

def test_grid_expands_in_order_paired_and_crossed():
    specs = expand(SMALL)
    assert len(specs) == 2 * 2 * 3
    assert [(s.point.normal_noise_deg, s.point.offset_noise_m) for s in specs[::6]] == [(0.0, 0.0), (2.0, 0.05)]
    assert [(s.method, s.options) for s in specs[:3]] == [
        ("closed-form", ()), ("oneplane-soft", (("temperature", 0.5),)), ("oneplane-soft", (("temperature", 2.0),))]
    crossed = dataclasses.replace(SMALL, noise="crossed")
    assert [(p.normal_noise_deg, p.offset_noise_m) for p in grid_points(crossed)][::2] == [
        (0.0, 0.0), (0.0, 0.05), (2.0, 0.0), (2.0, 0.05)]
    assert len(expand(crossed)) == 4 * 2 * 3


def test_options_of_one_method_are_crossed():
    config = dataclasses.replace(SMALL, options=(("oneplane-soft", "temperature", (0.5, 2.0)),
                                                 ("oneplane-soft", "rot_scale", (0.1, 0.2, 0.3))))
    mine = {s.options for s in expand(config) if s.method == "oneplane-soft"}
    assert len(mine) == 6 and (("temperature", 2.0), ("rot_scale", 0.3)) in mine


def test_a_cell_seed_comes_from_the_cell_not_its_position():
    specs = expand(SMALL)
    by_point = {}
    for s in specs:
        by_point.setdefault(s.point, set()).add(s.problem_seed)
    assert all(len(seeds) == 1 for seeds in by_point.values())   # every method at a point sees the same pairs
    assert len({next(iter(v)) for v in by_point.values()}) == len(by_point)
    reordered = dataclasses.replace(SMALL, outlier_ratio=(0.3, 0.0), methods=("oneplane-soft", "closed-form"))
    assert {(s.point, s.method, s.options, s.problem_seed) for s in expand(reordered)} == \
           {(s.point, s.method, s.options, s.problem_seed) for s in specs}
    assert {s.problem_seed for s in expand(dataclasses.replace(SMALL, seed=4))}.isdisjoint({s.problem_seed for s in specs})


# --- options ----------------------------------------------------------------------------------------------

def test_option_values_take_the_field_types():
    assert parse_option("oneplane-soft.temperature=0.5,1,2", ["oneplane-soft"]) == ("oneplane-soft", "temperature", (0.5, 1.0, 2.0))
    _, _, values = parse_option("ransac-3pl.max_samples=64,128", ["ransac-3pl"])
    assert values == (64, 128) and all(type(v) is int for v in values)
    assert parse_option("closed-form.upright_axis=(0,-1,0), none", ["closed-form"])[2] == ((0.0, -1.0, 0.0), None)
    assert parse_option("sparseplanes-exact.max_nfev=none,10", ["sparseplanes-exact"])[2] == (None, 10)
    assert parse_option("sparseplanes-exact.sift.sigma=0.8,1.2", ["sparseplanes-exact"])[1:] == ("sift.sigma", (0.8, 1.2))
    assert parse_option("sparseplanes-discrete.prune=true,False", ["sparseplanes-discrete"])[2] == (True, False)


@pytest.mark.parametrize("text, message", [
    ("oneplane-soft.temperature", "expected METHOD.KEY=V1,V2"),
    ("temperature=1", "expected METHOD.KEY=V1,V2"),
    ("closed-form.rank_tol=0.1", "the method 'closed-form' is not swept"),
    ("oneplane-soft.temprature=1", "has no option 'temprature'; its options are rot_scale, trans_scale, temperature"),
    ("oneplane-soft.temperature=hot", "expected a number, got 'hot'"),
    ("oneplane-soft.temperature=1,,2", "empty value"),
    ("oneplane-soft.temperature=1,1.0", "the same value is given twice"),
    ("ransac-3pl.max_samples=1.5", "expected an integer, got '1.5'"),
    ("closed-form.upright_axis=0,-1,0", "expected a tuple in parentheses"),
    ("closed-form.upright_axis=(0,-1)", "expected 3 values in parentheses"),
    ("closed-form.upright_axis=(0,-1,0", "unbalanced '('"),
    ("sparseplanes-exact.sift=1", "'sift' is a group of options; set one of its fields"),
    ("sparseplanes-exact.max_nfev.x=1", "has no fields"),
])
def test_bad_options_are_named(text, message):
    methods = ["oneplane-soft", "ransac-3pl", "sparseplanes-exact"] + (["closed-form"] if "upright" in text else [])
    with pytest.raises(ValueError, match="option") as exc:
        parse_option(text, methods)
    assert message in str(exc.value)


@pytest.mark.parametrize("change, message", [
    (dict(methods=("closed-form", "no-such")), "methods: no refiner called 'no-such'; choices: "),
    (dict(methods=("closed-form", "nume-ref-1")), "needs images, masks"),
    (dict(methods=("closed-form", "closed-form")), "methods: the same value is given twice"),
    (dict(normal_noise_deg=(0.0,)), "'paired' pairs the i-th normal noise"),
    (dict(outlier_ratio=(0.0, 1.5)), "outlier_ratio: expected values in [0, 1]"),
    (dict(offset_noise_m=(0.0, -0.1)), "offset_noise_m: expected a non-negative number"),
    (dict(num_planes=(0,)), "num_planes: expected a positive integer"),
    (dict(noise="diagonal"), "noise: expected one of"),
    (dict(pairs=0), "pairs: expected a positive integer"),
    (dict(options=(("oneplane-soft", "temperature", (0.5, -1.0)),)), "option oneplane-soft temperature=-1.0: temperature"),
    (dict(options=(("oneplane-soft", "temperature", (1.0,)), ("oneplane-soft", "temperature", (2.0,)))), "given twice"),
    (dict(options=(("oneplane-soft", "temperature", ("0.5",)),)), "option oneplane-soft.temperature: expected float, got '0.5'"),
    (dict(options=(("oneplane-soft", "temperature", (1, 1.0)),)), "the same value is given twice"),
    (dict(options=(("oneplane-soft", "temprature", (1.0,)),)), "has no option 'temprature'"),
    (dict(options=(("ransac-3pl", "max_samples", (8,)),)), "option ransac-3pl.max_samples: the method 'ransac-3pl' is not swept"),
])
def test_bad_sweeps_are_refused_when_built(change, message):
    with pytest.raises(ValueError) as exc:
        dataclasses.replace(SMALL, **change)
    assert message in str(exc.value)


def test_option_values_given_in_code_are_typed_like_the_command_lines():
    config = dataclasses.replace(SMALL, options=(("oneplane-soft", "temperature", (1, 2)),))
    assert config.options == (("oneplane-soft", "temperature", (1.0, 2.0)),)
    assert all(type(v) is float for v in config.options[0][2])


def test_the_command_checks_everything_before_any_cell_runs(tmp_path, capsys, count_cells):
    for argv, message in [
        (["--methods", "closed-form", "nope"], "no refiner called 'nope'; choices: "),
        (["--methods", "oneplane-soft", "--option", "oneplane-soft.temperature=1,-2"], "temperature"),
        (["--option", "ransac-3pl.max_samples=8"], "the method 'ransac-3pl' is not swept"),
        (["--plot", str(tmp_path / "plot.jpg")], "plot: expected a file name ending in .png"),
        (["--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "give --jobs or --scheduler, not both"),
    ]:
        out = tmp_path / "never"
        assert cli.main(["sweep", "--out", str(out), "--pairs", "3", "--quiet", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("planegeom: error: ") and message in err and "\n" not in err, err
        assert not out.exists()
    assert count_cells == []


def test_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--help"])
    out = capsys.readouterr().out
    assert "(default: 0,1,3)" in out and "(default: 50)" in out and "(default: paired)" in out


# --- cache keys -------------------------------------------------------------------------------------------

def test_keys_name_the_inputs():
    keys = _keys(SMALL)
    assert len(set(keys)) == len(keys) and keys == _keys(SMALL)
    spelled = dataclasses.replace(SMALL, options=(("oneplane-soft", "temperature", (0.5, 1.0)),))
    default = dataclasses.replace(SMALL, options=())
    # spelling a default out names the same cell as leaving it out
    assert _keys(spelled)[2::3] == _keys(default)[1::2]
    assert set(_keys(dataclasses.replace(SMALL, pairs=13))).isdisjoint(keys)
    assert set(_keys(dataclasses.replace(SMALL, seed=4))).isdisjoint(keys)


def test_changing_a_refiners_option_changes_only_its_cells_keys():
    other = dataclasses.replace(SMALL, options=(("oneplane-soft", "temperature", (0.5, 3.0)),))
    methods = [s.method for s in expand(SMALL)]
    changed = [a != b for a, b in zip(_keys(SMALL), _keys(other))]
    assert changed == [m == "oneplane-soft" and i % 3 == 2 for i, m in enumerate(methods)]


@pytest.fixture
def edited_module(monkeypatch):
    """Pretend the source of planegeom/refiners/numerical.py changed (the hash of its file differs)."""
    real = version.source_hash

    def edited(path):
        return real(path)[::-1] if Path(path).name == "numerical.py" else real(path)

    def clear():
        for f in (version.refiner_source_hash, version.problems_source_hash, version.cell_source_hash):
            f.cache_clear()

    def edit():
        monkeypatch.setattr(version, "source_hash", edited)
        clear()

    yield edit
    monkeypatch.undo()
    clear()


def test_a_changed_refiner_module_recomputes_only_its_cells(tmp_path, edited_module, count_cells):
    config = dataclasses.replace(SMALL, methods=("closed-form", "nume-ref-2"), options=(), pairs=4)
    before = _keys(config)
    first = run_sweep(config, tmp_path)
    assert len(count_cells) == 4 * 2 and first.cached == ()
    edited_module()
    after = _keys(config)
    assert [a != b for a, b in zip(before, after)] == [s.method == "nume-ref-2" for s in expand(config)]
    count_cells.clear()
    second = run_sweep(config, tmp_path)
    assert count_cells == ["nume-ref-2"] * 4
    assert set(second.cached) == {k for k, s in zip(before, expand(config)) if s.method == "closed-form"}


# --- resuming ---------------------------------------------------------------------------------------------

def test_an_interrupted_sweep_resumes_with_the_missing_cells_only(tmp_path, reference, monkeypatch):
    real, calls = sweep_cell.compute_cell, []

    def dies_after_five(spec, code):
        if len(calls) == 5:
            raise KeyboardInterrupt   # as a Ctrl-C or a crash in the sixth cell
        calls.append(spec.method)
        return real(spec, code)

    monkeypatch.setattr(sweep_cell, "compute_cell", dies_after_five)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(SMALL, tmp_path)
    assert len(list((tmp_path / "cells").glob("*.json"))) == 5 and not (tmp_path / "sweep.json").exists()
    calls.clear()
    monkeypatch.setattr(sweep_cell, "compute_cell", lambda spec, code: calls.append(spec.method) or real(spec, code))
    run = run_sweep(SMALL, tmp_path)
    assert len(calls) == 12 - 5 and len(run.cached) == 5 and len(run.computed) == 7
    assert _bytes(tmp_path) == _bytes(reference[0])


KILLED = ["--normal-noise", "0,2", "--offset-noise", "0,0.05", "--outliers", "0,0.2,0.4", "--matches", "6",
          "--methods", "nume-ref-2", "--pairs", "25", "--seed", "7"]


def test_a_killed_sweep_resumes_with_the_missing_cells_only(tmp_path, count_cells, capsys):
    killed, fresh = tmp_path / "killed", tmp_path / "fresh"
    child = subprocess.Popen([sys.executable, "-m", "bench.cli", "sweep", *KILLED, "--out", str(killed), "--quiet"],
                             cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while len(list((killed / "cells").glob("*.json"))) < 2 and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL, child.stderr.read().decode()
    done = list((killed / "cells").glob("*.json"))
    assert 2 <= len(done) < 6, "the sweep finished before it was killed: make its cells slower"
    assert not (killed / "sweep.json").exists()
    for path in done:   # every cell file there is complete (written atomically)
        assert load_cell(path, path.stem)["summary"]["count"] == 25
    assert cli.main(["sweep", *KILLED, "--out", str(killed), "--quiet"]) == 0
    assert len(count_cells) == 6 - len(done)
    count_cells.clear()
    assert cli.main(["sweep", *KILLED, "--out", str(fresh), "--quiet"]) == 0
    assert len(count_cells) == 6
    assert _bytes(killed) == _bytes(fresh)
    capsys.readouterr()


def test_a_damaged_cell_file_is_named_not_trusted(tmp_path, reference, capsys):
    out = tmp_path / "copy"
    (out / "cells").mkdir(parents=True)
    key = reference[1].document["cells"][4]["key"]
    for name in reference[1].cached + reference[1].computed:
        (out / "cells" / f"{name}.json").write_bytes((reference[0] / "cells" / f"{name}.json").read_bytes())
    damaged = out / "cells" / f"{key}.json"
    record = json.loads(damaged.read_text())
    record["inputs"]["pairs"] = 99
    damaged.write_text(json.dumps(record))
    with pytest.raises(ValueError, match=f"{key}.json' holds another cell than its name says; delete"):
        run_sweep(SMALL, out)
    damaged.write_text("{")
    with pytest.raises(ValueError, match="is not valid JSON"):
        run_sweep(SMALL, out)


# --- the same bytes wherever cells run ---------------------------------------------------------------------

def test_joblib_gives_the_serial_bytes(tmp_path, reference):
    run = run_sweep(SMALL, tmp_path, jobs=2)
    assert len(run.computed) == 12
    assert _bytes(tmp_path) == _bytes(reference[0])


def test_a_dask_cluster_gives_the_local_bytes(tmp_path, reference):
    distributed = pytest.importorskip("dask.distributed", reason="dask.distributed is not installed "
                                      "(pip install 'planegeom[distributed]'); the Dask path is not tested")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster:
        run = run_sweep(SMALL, tmp_path, scheduler=cluster.scheduler_address)
    assert len(run.computed) == 12
    assert _bytes(tmp_path) == _bytes(reference[0])


def test_a_worker_with_other_code_refuses_the_cell():
    spec = expand(SMALL)[0]
    code = {**version.code_version(spec.method), "refiner_source": "0" * 64}
    with pytest.raises(ValueError, match="this worker's refiner_source differs"):
        sweep_cell.compute_cell(spec, code)


# --- what is written --------------------------------------------------------------------------------------

def test_sweep_json_holds_every_cell_right(reference):
    out, run = reference
    doc = json.loads((out / "sweep.json").read_text())
    assert doc == json.loads(json.dumps(run.document))
    assert doc["config"]["methods"] == ["closed-form", "oneplane-soft"] and doc["config"]["pairs"] == 12
    assert doc["code"]["planegeom"] == pg.__version__ and set(doc["code"]["refiner_source"]) == set(SMALL.methods)
    specs = expand(SMALL)
    assert [c["method"] for c in doc["cells"]] == [s.method for s in specs]
    for c, spec in zip(doc["cells"], specs):
        rot, trans = np.array(c["per_pair"]["rot_err_deg"]), np.array(c["per_pair"]["trans_err_m"])
        assert rot.shape == trans.shape == (12,) and len(c["per_pair"]["status"]) == 12
        assert c["summary"] == pg.pose_summary(rot, trans).as_dict()
        assert sum(c["statuses"].values()) == 12 and "timing" not in c
    # one cell recomputed here from its inputs alone: the record is the refiner's errors on those pairs
    c, spec = doc["cells"][5], specs[5]
    assert (c["method"], c["options"], c["outlier_ratio"]) == ("oneplane-soft", {"temperature": 2.0}, 0.3)
    P = random_pairs(12, spec.point.problems_config(), seed=c["problem_seed"])
    results = pg.refiners.get("oneplane-soft", temperature=2.0).refine_batch(P.problems())
    R, t = np.stack([r.pose.R for r in results]), np.stack([r.pose.t for r in results])
    assert c["per_pair"]["rot_err_deg"] == pg.rotation_error_deg(R, P.R_gt).tolist()
    assert c["per_pair"]["trans_err_m"] == pg.translation_error_m(t, P.t_gt).tolist()
    exact = doc["cells"][0]   # closed form on exact planes with no wrong match: the true pose
    assert exact["summary"]["rot_median_deg"] < 1e-6 and exact["summary"]["trans_median_m"] < 1e-9
    timing = json.loads((out / "timing.json").read_text())["cells"]
    assert set(timing) == {c["key"] for c in doc["cells"]}
    assert all(len(v["seconds_per_pair"]) == 12 and v["ms_per_pair_median"] > 0 for v in timing.values())


def test_sweep_csv_has_a_row_per_cell(reference):
    out, run = reference
    rows = list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))
    cells = run.document["cells"]
    assert len(rows) == len(cells)
    for row, c in zip(rows, cells):
        assert (row["method"], row["options"], row["key"]) == (c["method"], c["options_text"], c["key"])
        assert float(row["outlier_ratio"]) == c["outlier_ratio"] and int(row["num_planes"]) == 6
        assert float(row["rot_median_deg"]) == c["summary"]["rot_median_deg"]
        assert float(row["trans_le_0.5m_pct"]) == c["summary"]["trans_le_0.5m_pct"]
    assert rows[1]["options"] == "temperature=0.5" and rows[0]["statuses"] == "ok:12"


def test_the_command_prints_the_table_alone_and_resumes(tmp_path, capsys, reference):
    argv = ["sweep", "--normal-noise", "0,2", "--offset-noise", "0,0.05", "--outliers", "0,0.3", "--matches", "6",
            "--methods", "closed-form", "oneplane-soft", "--option", "oneplane-soft.temperature=0.5,2",
            "--pairs", "12", "--seed", "3", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].startswith("planegeom sweep: 12 cells of 12 random plane pairs") and len(lines) == 3 + 12
    assert "r med" in lines[1] and "ms/pair" in lines[1]
    assert "sweep cells" in captured.err and "12 cells computed, 0 read from the cache" in captured.err
    assert _bytes(tmp_path) == _bytes(reference[0])
    assert cli.main(argv + ["--quiet"]) == 0
    captured = capsys.readouterr()
    assert "0 cells computed, 12 read from the cache" in captured.err and "sweep cells" not in captured.err


def test_plot_writes_a_png(tmp_path, reference):
    pytest.importorskip("matplotlib", reason="matplotlib is not installed (pip install 'planegeom[plot]')")
    from bench.sweep.output import plot_sweep

    path = plot_sweep(tmp_path / "sweep.png", reference[1].document)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_core_never_imports_joblib_or_dask():
    offenders = []
    for path in sorted((REPO / "planegeom").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            offenders += [f"{path.relative_to(REPO)}: {n}" for n in names
                          if n.split(".")[0] in ("joblib", "dask", "distributed")]
    assert not offenders, offenders
