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


def _without_seconds(report):
    return {**report, "refiners": {n: {k: v for k, v in r.items() if k != "seconds"} for n, r in report["refiners"].items()}}


def test_an_interrupted_run_resumes_from_its_checkpoint_to_the_same_counts(tmp_path, monkeypatch):
    import bench.fuzz as fz

    kwargs = dict(problems=90, slow_problems=30, refiners=["closed-form", "ransac-3pl", "plane-map"], chunk_size=20,
                  single_every=7, recheck_every=2, progress=False)
    whole = run_fuzz(**kwargs)
    ckpt = tmp_path / "fuzz-state.json"
    real = fz.make_problems

    def interrupted(seed, chunk, size):
        if chunk == 3:
            raise KeyboardInterrupt
        return real(seed, chunk, size)

    monkeypatch.setattr(fz, "make_problems", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_fuzz(**kwargs, checkpoint=ckpt)
    monkeypatch.setattr(fz, "make_problems", real)
    assert ckpt.exists() and '"done": 60' in ckpt.read_text()
    resumed = run_fuzz(**kwargs, checkpoint=ckpt)
    assert _without_seconds(resumed) == _without_seconds(whole)
    with pytest.raises(ValueError, match="checkpoint: .* other settings"):
        run_fuzz(**{**kwargs, "seed": 1}, checkpoint=ckpt)
    (tmp_path / "junk.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a fuzz checkpoint"):
        run_fuzz(**kwargs, checkpoint=tmp_path / "junk.json")


def test_the_cli_removes_its_checkpoint_when_the_run_completes(tmp_path, capsys):
    ckpt, rec = tmp_path / "state.json", tmp_path / "fuzz.json"
    assert cli.main(["fuzz", "--problems", "30", "--chunk", "10", "--methods", "closed-form", "--quiet",
                     "--checkpoint", str(ckpt), "--json", str(rec)]) == 0
    assert rec.exists() and not ckpt.exists()
    assert cli.main(["fuzz", "--problems", "30", "--methods", "closed-form", "--quiet",
                     "--checkpoint", str(tmp_path / "missing" / "state.json")]) == 2
    assert "checkpoint" in capsys.readouterr().err
