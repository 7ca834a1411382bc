"""planegeom membench: peak memory per refiner and number of matches, one process each."""

import json

from bench import cli
from bench.memory import format_memory, memory_headline, run_memory


def test_one_cell_per_refiner_and_size_with_refusals_named():
    report = run_memory(["closed-form", "nopesac-soft"], (10, 60), progress=False)
    cells = report["refiners"]
    assert set(cells) == {"closed-form", "nopesac-soft"} and set(cells["closed-form"]) == {"10", "60"}
    for cell in cells["closed-form"].values():
        assert cell["added_mb"] >= 0 and cell["peak_mb"] > 0 and cell["status"] in ("ok", "degenerate")
    assert "added_mb" in cells["nopesac-soft"]["10"] and "at most 50" in cells["nopesac-soft"]["60"]["refused"]
    text = format_memory(report)
    assert "M = 60" in text and "refused" in text and "nopesac-soft: problems: item 0 has 60 matches" in text
    assert "(closed-form)" in str(memory_headline(report))   # the only refiner measured at M = 60


def test_cli_writes_a_record(tmp_path, capsys):
    path = tmp_path / "membench.json"
    assert cli.main(["membench", "--matches", "20", "--methods", "ransac-2pl", "--quiet", "--json", str(path)]) == 0
    rec = json.loads(path.read_text())
    assert rec["benchmark"] == "membench" and "added_mb" in rec["report"]["refiners"]["ransac-2pl"]["20"]
    assert cli.main(["membench", "--methods", "sift-5pt"]) == 2
    assert "methods: 'sift-5pt' cannot run on planes alone" in capsys.readouterr().err
