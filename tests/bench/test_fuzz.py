"""planegeom fuzz, the short version: every plane-only refiner on every family, nothing that must never happen."""

import pytest

from bench import cli
from bench.fuzz import FAMILIES, format_fuzz, make_problems, run_fuzz


def test_the_families_make_valid_problems_of_each_kind():
    items = make_problems(0, 0, 200)
    assert {name for name, _ in items} == set(FAMILIES)
    assert {kind for kind, _ in FAMILIES.values()} == {"random", "degenerate", "hostile"}
    assert max(p.num_matches for _, p in items) <= 50
    assert make_problems(0, 0, 5)[3][1].planes1.normals.tobytes() == items[3][1].planes1.normals.tobytes()


@pytest.fixture
def one_torch_thread():
    """The learned heads on one thread (two oversubscribe a shared machine many times over)."""
    try:
        import torch
    except ModuleNotFoundError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_every_plane_only_refiner_survives_the_short_fuzz(one_torch_thread):
    report = run_fuzz(problems=96, slow_problems=16, chunk_size=96, single_every=8, progress=False)
    text = format_fuzz(report)
    for name, r in report["refiners"].items():
        assert (r["nan"], r["non_rotation"], r["exceptions"], r["batch_mismatch"]) == (0, 0, 0, 0), (name, text)
        assert r["problems"] == (96 if name.startswith(("closed-form", "initial", "oneplane", "ransac")) else 16)
        assert r["compared"] == r["problems"] and r["compared_alone"] > 0
        assert sum(r["statuses"].values()) == r["problems"]


def test_cli(capsys):
    assert cli.main(["fuzz", "--problems", "40", "--methods", "closed-form", "initial", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "closed-form" in out and "batch-dependent" in out
    assert cli.main(["fuzz", "--methods", "homo-ref"]) == 2
