"""planegeom reproduce: protocols, the side-by-side rows, results files, baselines and --check."""

import json

import numpy as np
import pytest

from bench import cli
from bench.paper import paper_tables
from bench.reproduce import TABLES, ReproduceConfig, parse_options, run_reproduce
from bench.reproduce.check import baseline_record, check_against, worse
from bench.reproduce.engine import check_methods
from bench.reproduce.protocols import protocol

pytest.importorskip("open3d")


@pytest.mark.parametrize("family", ["mp3d", "scannet"])
def test_every_table_has_a_protocol_naming_registered_refiners(family):
    protos = [protocol(t, family, paper_tables()) for t in TABLES]
    check_methods(protos)                                   # raises on an unknown refiner
    for p in protos:
        assert p.reason or p.rows, p.table
        for row in p.rows:
            assert row.reason or row.method, (p.table, row)
            if row.paper_row is not None and p.table in paper_tables():
                section = {"mp3d": "Matterport3D", "scannet": "ScanNet"}[family]
                rows = paper_tables()[p.table]["sections"].get(section) or paper_tables()[p.table]["sections"]["all"]
                assert row.paper_row in {r["row"] for r in rows}, (p.table, row.paper_row)
    with pytest.raises(ValueError, match="table: no table 'nope'"):
        protocol("nope", family, paper_tables())


@pytest.mark.parametrize("family", ["mp3d", "scannet"])
def test_the_aim_and_warping_ablation_runs_the_ablated_heads(family):
    from bench.reproduce import NOT_REPRODUCED

    p = protocol("cam_AIM_warpPlane_ab", family, paper_tables())
    assert "cam_AIM_warpPlane_ab" not in NOT_REPRODUCED and p.measure == "pose" and not p.reason
    rows = {r.paper_row: r for r in p.rows}
    assert {k: rows[k].method for k in ("AIM", "Warp Plane", "AIM + Warp Plane")} == {
        "AIM": "nopesac-nowarp", "Warp Plane": "nopesac-noaim", "AIM + Warp Plane": "nopesac-soft"}
    assert {r.data.preset for r in p.rows} == {f"{family}-realistic"}


def test_options_are_parsed_and_checked_before_anything_runs():
    assert parse_options(["oneplane-soft.temperature=0.5", "oneplane-soft.rot_scale=0.3", "ransac-3pl.offset_threshold_m=1"]) == (
        ("oneplane-soft", (("rot_scale", 0.3), ("temperature", 0.5))), ("ransac-3pl", (("offset_threshold_m", 1.0),)))
    for bad, match in (("oneplane-soft", "expected REFINER.KEY=VALUE"), ("nope.x=1", "no refiner called 'nope'"),
                       ("oneplane-soft.nope=1", "has no option 'nope'"), ("oneplane-soft.temperature=-1", "temperature"),
                       ("oneplane-soft.temperature=1,2", "one value per option"),
                       ("oneplane-soft.temperature=warm", "expected a number")):
        with pytest.raises(ValueError, match=match):
            parse_options([bad])


def test_a_table_reproduced_side_by_side(tmp_path):
    config = ReproduceConfig(pairs=4, seed=3, cache=str(tmp_path / "sets"))
    results, payload = run_reproduce(["plane_noise_ab"], config)
    (t,) = results
    paper = {r["row"]: r for r in paper_tables()["plane_noise_ab"]["sections"]["Matterport3D"]}
    rows = {r.row.name: r for r in t.rows}
    init = rows["initial"]
    assert init.paper["rot_median_deg"] == paper["Initial Pose"]["rot_median_deg"] and init.pairs == 4
    assert init.values["rot_median_deg"] > 0 and init.per_pair["rot_err_deg"]
    exact = rows["closed-form (w/ GT)"]
    assert exact.row.paper_row is None and exact.values["trans_median_m"] < 1e-6   # exact planes, rank-3 pairs
    rec = payload["tables"][0]
    row = next(r for r in rec["rows"] if r["label"] == "initial")
    assert row["diff"]["rot_median_deg"] == pytest.approx(row["values"]["rot_median_deg"] - row["paper"]["rot_median_deg"])
    # a second run reads the cached sets and gives the same numbers (timings aside)
    again = run_reproduce(["plane_noise_ab"], config)[1]

    def numbers(p):
        return [({c: r["values"].get(c) for c in p["tables"][0]["columns"]}, r["per_pair"].get("rot_err_deg"))
                for r in p["tables"][0]["rows"]]

    assert numbers(again) == numbers(payload)


def test_command_writes_results_and_keeps_stdout_for_tables(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["reproduce", "plane_noise_ab", "MLPs", "--pairs", "3", "--out", str(out), "--quiet", "--plot",
                     "--json", str(tmp_path / "reproduce.json")]) == 0
    captured = capsys.readouterr()
    assert "tab:plane_noise_ab" in captured.out and "paper" in captured.out and "Δ" in captured.out
    assert "not reproduced: an architecture listing" in captured.out
    assert "wrote" not in captured.out and "wrote" in captured.err
    payload = json.loads((out / "results.json").read_text())
    assert [t["table"] for t in payload["tables"]] == ["plane_noise_ab", "MLPs"]
    csv = (out / "results.csv").read_text().splitlines()
    assert csv[0].startswith("table,family,paper_row") and any(",rot_median_deg," in line for line in csv)
    assert (out / "plane_noise_ab-mp3d-vs-paper.png").stat().st_size > 1000
    assert (out / "plane_noise_ab-mp3d-cdf.png").stat().st_size > 1000
    # the record fills the README's results block: per row the paper's and our medians
    from bench.results import BLOCK, update_readme_block

    readme = tmp_path / "README.md"
    readme.write_text(f"x\n{BLOCK[0]}\n{BLOCK[1]}\n")
    block = update_readme_block(readme, json.loads((tmp_path / "reproduce.json").read_text()))
    assert "`tab:plane_noise_ab`" in block and "| Initial Pose | initial | 0.69 / " in block and "`mp3d-like`" in block
    assert "tab:MLPs" not in block        # a table not reproduced has no rows there
    assert cli.main(["reproduce", "nope", "--out", str(out)]) == 2
    assert cli.main(["reproduce", "--option", "closed-form.rank_tol=-1", "--out", str(out)]) == 2
    assert "rank_tol" in capsys.readouterr().err


def test_check_passes_on_the_same_code_and_fails_on_a_degraded_refiner(tmp_path, capsys, monkeypatch):
    out, base = tmp_path / "r", tmp_path / "baseline.json"
    args = ["reproduce", "plane_noise_ab", "--pairs", "4", "--out", str(out), "--quiet"]
    assert cli.main(args + ["--write-baseline", str(base), "--seeds", "0", "1"]) == 0
    assert cli.main(["reproduce", "--check", str(base), "--out", str(out), "--quiet"]) == 0
    assert "no regression" in capsys.readouterr().out

    from planegeom.pose import Pose
    from planegeom.refiners.analytic import ClosedFormRefiner

    solve = ClosedFormRefiner._solve

    def degraded(self, problems):   # every translation 0.5 m off
        return [type(r)(Pose.trusted(r.pose.R, r.pose.t + 0.5), status=r.status) for r in solve(self, problems)]

    monkeypatch.setattr(ClosedFormRefiner, "_solve", degraded)
    assert cli.main(["reproduce", "--check", str(base), "--out", str(out), "--quiet"]) == 1
    text = capsys.readouterr().out.split("regressions against", 1)[1]
    assert "closed-form" in text and "trans_median_m" in text
    assert "nopesac-soft" not in text                       # only the degraded refiner's rows


def test_tolerances_follow_the_seed_spread():
    def run(v):
        return {"tables": [{"table": "t", "family": "mp3d", "columns": ["rot_median_deg", "trans_le_0.5m_pct"],
                            "rows": [{"paper_row": None, "label": "x",
                                                                       "values": {"rot_median_deg": v, "trans_le_0.5m_pct": 50.0}}]}]}

    base = baseline_record([run(2.0), run(2.4)], {"seeds": [0, 1]})
    assert base["tolerance"]["t|mp3d|None|x"]["rot_median_deg"] == pytest.approx(0.8)
    assert base["tolerance"]["t|mp3d|None|x"]["trans_le_0.5m_pct"] == 0.5   # no spread: the floor
    assert check_against(base, run(2.7)) == []                              # within tolerance
    assert len(check_against(base, run(2.9))) == 1
    assert check_against(base, run(0.5)) == []                              # better is no regression
    assert worse("trans_le_0.5m_pct", -1.0) and not worse("rot_median_deg", -1.0)
    assert np.isfinite(base["tolerance"]["t|mp3d|None|x"]["rot_median_deg"])
