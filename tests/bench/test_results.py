"""Benchmark records and bench/RESULTS.md."""

import json

import pytest

from bench import cli
from bench.results import load_records, record, render_results, update_results, write_record
from tests.killed_writer import kill_while_writing, leftovers


def test_a_record_carries_its_command_code_and_headline(tmp_path):
    rec = record("demo-bench", "planegeom demo", {"rate": "12 pairs/s"}, {"raw": [1, 2]})
    assert rec["benchmark"] == "demo-bench" and rec["headline"] == {"rate": "12 pairs/s"}
    assert {"planegeom", "commit", "date", "machine", "report", "command"} <= set(rec)
    write_record(tmp_path / "demo-bench.json", rec)
    assert load_records(tmp_path) == [json.loads((tmp_path / "demo-bench.json").read_text())]


def test_results_markdown_has_one_row_per_benchmark(tmp_path):
    for name in ("b-bench", "a-bench"):
        write_record(tmp_path / f"{name}.json", record(name, f"planegeom {name}", {"x": "1"}, {}))
    text = update_results(tmp_path, tmp_path / "RESULTS.md")
    rows = [line for line in text.splitlines() if line.startswith(("| a-", "| b-"))]
    assert [r.split(" | ")[0] for r in rows] == ["| a-bench", "| b-bench"]
    assert (tmp_path / "RESULTS.md").read_text() == text
    assert "`planegeom a-bench`" in text and "x: 1" in text


def test_a_file_that_is_not_a_record_is_named(tmp_path):
    (tmp_path / "odd.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="odd.json is not a benchmark record"):
        load_records(tmp_path)


def test_benchmark_json_and_the_results_command(tmp_path, capsys):
    out = tmp_path / "microbench.json"
    assert cli.main(["microbench", "--pairs", "200", "--planes", "6", "--repeats", "1", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["benchmark"] == "microbench" and "slowest one-plane pipeline" in rec["headline"]
    assert rec["command"].startswith("planegeom microbench --pairs 200")
    md = tmp_path / "R.md"
    assert cli.main(["results", "--dir", str(tmp_path), "--out", str(md)]) == 0
    assert "| microbench |" in md.read_text()
    # a bad --json path fails before the benchmark runs
    assert cli.main(["microbench", "--pairs", "200", "--json", str(tmp_path / "no" / "x.json")]) == 2
    assert "json: the folder" in capsys.readouterr().err


def test_the_committed_results_render():
    records = load_records()
    assert render_results(records).startswith("# Benchmark results")


def test_reproduce_baselines_beside_the_records_are_not_records(tmp_path):
    write_record(tmp_path / "microbench.json", record("microbench", "planegeom microbench", {"pairs/s": "1"}, {}))
    (tmp_path / "baseline-main-mp3d.json").write_text(json.dumps({"format": 1, "values": {}}))
    assert [r["benchmark"] for r in load_records(tmp_path)] == ["microbench"]
    (tmp_path / "stray.json").write_text("[]")
    with pytest.raises(ValueError, match="stray.json is not a benchmark record"):
        load_records(tmp_path)


def test_the_main_jobs_record_fills_the_readme_block(tmp_path):
    from bench.results import BLOCK, update_readme_block

    path = tmp_path / "compare.json"
    assert cli.main(["compare", "--preset", "random", "--pairs", "6", "--methods", "initial", "closed-form",
                     "nume-ref-1", "--quiet", "--json", str(path)]) == 0
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{BLOCK[0]}\nold table\n{BLOCK[1]}\nafter\n")
    text = update_readme_block(readme, json.loads(path.read_text()))
    assert text.startswith("intro\n") and text.endswith(f"{BLOCK[1]}\nafter\n") and "old table" not in text
    assert "| initial |" in text and "| closed-form |" in text and "`nume-ref-1` (skipped" in text
    readme.write_text("no block")
    with pytest.raises(ValueError, match="has no results block"):
        update_readme_block(readme, json.loads(path.read_text()))


def test_the_accuracy_record_fills_its_readme_block(tmp_path):
    from bench.results import ACCURACY_BLOCK, RESULTS_DIR, update_readme_block

    path = RESULTS_DIR / "accuracy.json"
    if not path.is_file():
        pytest.skip("no committed accuracy record")
    readme = tmp_path / "README.md"
    readme.write_text(f"a\n{ACCURACY_BLOCK[0]}\nold\n{ACCURACY_BLOCK[1]}\nb\n")
    text = update_readme_block(readme, json.loads(path.read_text()))
    assert "| `mp3d-noise-0.1m-5deg` |" in text and "old" not in text and text.endswith(f"{ACCURACY_BLOCK[1]}\nb\n")


_KILLED_WRITER = """
import sys, time
import planegeom.files as files
from bench.results import record, write_record

def hang(fd):                      # the new record is written, not yet renamed: the parent kills us here
    print("writing", flush=True)
    time.sleep(60)
files.os.fsync = hang
write_record(sys.argv[1], record("microbench", "planegeom microbench", {"pairs/s": "new"}, {"x": list(range(100000))}))
"""


def test_a_kill_during_a_record_write_leaves_the_old_record(tmp_path):
    target = tmp_path / "microbench.json"
    write_record(target, record("microbench", "planegeom microbench", {"pairs/s": "old"}, {}))
    old = target.read_bytes()
    kill_while_writing(_KILLED_WRITER, str(target))
    assert target.read_bytes() == old
    assert leftovers(tmp_path, "microbench.json") == []
