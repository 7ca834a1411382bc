"""The training loop (a few-iteration smoke run of each config), checkpoints, resume, configs and the CLI."""

import json

import pytest
import torch

import learned
from bench.cli import main
from learned.configs import CONFIGS, Stage, TrainConfig, family_of, get_config
from learned.train import evaluate, load_checkpoint, prepare, train
from planegeom.synth import generate

#: 3 iterations: one without and two with the refinement, the learning-rate step inside the second stage
SMOKE = {"stages": (Stage("pose-init", 1, (), False), Stage("refine", 3, (1,), True)), "batch_size": 4,
             "log_every": 1, "eval_every": 3, "checkpoint_every": 1}


@pytest.fixture(scope="module")
def data():
    """8 training pairs (half exact, half realistic) of seed 1 and 4 validation pairs of seed 2."""
    train_items = generate("mp3d-train", 4, 1) + generate("mp3d-realistic-train", 4, 1)
    val_items = generate("mp3d-train", 2, 2) + generate("mp3d-realistic-train", 2, 2)
    return prepare(train_items), prepare(val_items)


def _smoke(name: str, **changes) -> TrainConfig:
    config = get_config(name).replace(**{**SMOKE, **changes})
    if name == "paper":  # the official widths, with fewer Sinkhorn iterations to keep CI fast
        config = config.replace(sinkhorn_iters=20, matcher_rounds=2, batch_size=2)
    return config


def _state(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def _check_log(metrics):
    logged = [row for row in metrics if "loss" in row]
    assert [row["iteration"] for row in logged] == [1, 2, 3]
    assert all(torch.isfinite(torch.tensor(row["loss"])) for row in logged)
    assert "ref_true_rec_soft_trans" not in logged[0] and "ref_true_rec_soft_trans" in logged[1]
    assert [row["lr"] for row in logged] == [1e-4, 1e-4, 1e-5]


def test_small_smoke_run_checkpoint_and_exact_resume(data, tmp_path):
    config = _smoke("small")
    straight = train(config, "mp3d-like", tmp_path / "a", data=data, max_iterations=3, progress=False)
    assert straight.iteration == 3
    _check_log(straight.metrics)
    assert "validation" in straight.metrics[-1]
    ck = load_checkpoint(tmp_path / "a" / "last.pt")
    assert ck.config == config and ck.family == "mp3d" and ck.iteration == 3
    for k, v in straight.model.state_dict().items():
        assert torch.equal(ck.model.state_dict()[k], v), k

    # 2 iterations, then resume to 3: the same weights as the uninterrupted run
    train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=2, progress=False)
    resumed = train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=3, resume=True, progress=False)
    for k, v in straight.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[k], v), k
    lines = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in lines if "loss" in r] == [1, 2, 3]


@pytest.mark.parametrize("name", ["small-noaim", "small-nowarp"])
def test_ablated_configs_train_resume_exactly_and_save_their_switches(name, data, tmp_path):
    config = _smoke(name)
    straight = train(config, "mp3d-like", tmp_path / "a", data=data, progress=False)
    logged = [row for row in straight.metrics if "loss" in row]
    assert all(torch.isfinite(torch.tensor(row["loss"])) for row in logged)
    # without the AIM: no L_rec, and only the runs from the given start pose
    assert ("rec_random_trans" in logged[0]) == config.aim and "ref_true_given_soft_trans" in logged[1]
    assert ("ref_true_rec_soft_trans" in logged[1]) == config.aim
    train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=2, progress=False)
    resumed = train(config, "mp3d-like", tmp_path / "b", data=data, resume=True, progress=False)
    for k, v in straight.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[k], v), k
    head = learned.load_weights(tmp_path / "a" / "weights.pt").pose_head
    assert (head.uses_aim, head.warp_planes) == (config.aim, config.warp_planes)


def test_paper_smoke_run_checkpoint_and_resume(data, tmp_path):
    """The official widths: 2 iterations, a checkpoint, a resumed third (checkpoints only at the stops:
    one holds about 350 MB with the AdamW moments)."""
    config = _smoke("paper", checkpoint_every=100)
    first = train(config, "mp3d-like", tmp_path, data=data, max_iterations=2, progress=False)
    ck = load_checkpoint(tmp_path / "last.pt")
    assert ck.iteration == 2 and ck.config == config and ck.optimizer_state["state"]
    for k, v in first.model.state_dict().items():
        assert torch.equal(ck.model.state_dict()[k], v), k
    resumed = train(config, "mp3d-like", tmp_path, data=data, max_iterations=3, resume=True, progress=False)
    assert resumed.iteration == 3
    _check_log(resumed.metrics)
    assert not torch.equal(resumed.model.state_dict()["pose_head.g_in.layers.0.weight"], ck.model.state_dict()["pose_head.g_in.layers.0.weight"])


def test_finished_run_writes_loadable_weights(data, tmp_path):
    config = _smoke("small")
    result = train(config, "scannet-like", tmp_path, data=data, progress=False)
    assert result.iteration == config.iterations == 4
    assert (tmp_path / "best.pt").is_file() and (tmp_path / "weights.pt").is_file()
    assert json.loads((tmp_path / "config.json").read_text())["family"] == "scannet"
    sd = learned.read_weights(tmp_path / "weights.pt")
    assert sd["planegeom_format"] == learned.FORMAT
    model = config.build_model()
    model.load_state_dict(sd["state_dict"])
    metrics = evaluate(model, data[1], config, "scannet")
    assert set(metrics) >= {"init_rot_med_deg", "soft_rot_med_deg", "soft_trans_med_m", "objective"}
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())


def test_same_seed_same_bytes_and_guards(data, tmp_path):
    config = _smoke("small")
    a = train(config, "mp3d-like", tmp_path / "a", data=data, max_iterations=2, progress=False)
    b = train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=2, progress=False)
    c = train(config.replace(seed=1), "mp3d-like", tmp_path / "c", data=data, max_iterations=2, progress=False)
    key = "pose_head.linear_trans.weight"
    assert torch.equal(a.model.state_dict()[key], b.model.state_dict()[key])
    assert not torch.equal(a.model.state_dict()[key], c.model.state_dict()[key])
    with pytest.raises(ValueError, match="already holds a run"):
        train(config, "mp3d-like", tmp_path / "a", data=data, max_iterations=1, progress=False)
    with pytest.raises(ValueError, match="resume: .* differs"):
        train(config.replace(seed=3), "mp3d-like", tmp_path / "a", data=data, resume=True, progress=False)
    with pytest.raises(ValueError, match="not a readable torch weights file|no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="not a planegeom training checkpoint"):
        load_checkpoint(tmp_path / "a" / "weights.pt" if (tmp_path / "a" / "weights.pt").exists() else _weights(tmp_path))


def _weights(tmp_path):
    path = tmp_path / "w.pt"
    learned.save_weights(_smoke("small").build_model(), path)
    return path


def test_configs():
    small, paper = CONFIGS["small"], CONFIGS["paper"]
    assert TrainConfig.from_dict(json.loads(json.dumps(small.to_dict()))) == small
    assert paper.stages[0].iterations == 50_000 and paper.stages[1].lr_steps == (6_000,) and paper.batch_size == 16
    assert (paper.lr, paper.weight_decay) == (1e-4, 1e-4)
    n_small = sum(p.numel() for p in small.build_model().parameters())
    assert n_small * 4 < 10e6  # ships in under 10 MB as float32
    official = learned.NopeSAC().state_dict()
    assert {k: v.shape for k, v in paper.build_model().state_dict().items()} == {k: v.shape for k, v in official.items()}
    with pytest.raises(ValueError, match="lr_steps"):
        Stage("x", 10, (12,), True)
    with pytest.raises(ValueError, match="matcher_heads"):
        small.replace(matcher_heads=5)
    with pytest.raises(ValueError, match="config: no training config"):
        get_config("huge")
    with pytest.raises(ValueError, match="config: unknown keys"):
        TrainConfig.from_dict({**small.to_dict(), "colour": 1})
    with pytest.raises(ValueError, match="pose_dim: expected a positive integer"):
        learned.PoseHead(pose_dim=0)


def test_family_of():
    assert family_of("mp3d-like") == "mp3d" and family_of("scannet-realistic-train") == "scannet"
    assert family_of("scannet") == "scannet"
    with pytest.raises(ValueError, match="preset: no preset called 'nyu-like'"):
        family_of("nyu-like")


def test_cli_train_rejects_an_unknown_family(tmp_path, capsys):
    assert main(["train", "--preset", "nyu-like", "--config", "small", "--out", str(tmp_path)]) == 2
    assert "no preset called 'nyu-like'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--config", "huge", "--out", str(tmp_path)])


def test_cached_pair_sets_are_refused_when_made_by_another_generator(data, tmp_path):
    from learned.train import _load_prepared, _save_prepared
    from planegeom.synth import DATA_VERSION

    meta = {"preset": "mp3d-train", "seed": 1, "n": 8, "data_version": DATA_VERSION}
    path = tmp_path / "cache.pt"
    _save_prepared(path, data[0], meta)
    assert len(_load_prepared(path, meta)) == len(data[0])
    with pytest.raises(ValueError, match="not a cached pair set"):
        _load_prepared(path, {**meta, "data_version": DATA_VERSION - 1})


def _interrupt_at(monkeypatch, call: int):
    """Send this process SIGINT (Ctrl-C) during the ``call``-th training step (1-based)."""
    import os
    import signal

    import learned.train as lt

    real, calls = lt.training_terms, []

    def terms(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(lt, "training_terms", terms)


def test_ctrl_c_finishes_the_iteration_saves_a_checkpoint_and_resumes_exactly(data, tmp_path, monkeypatch):
    from learned.train import TrainingInterrupted

    config = _smoke("small", checkpoint_every=100)   # no regular checkpoint before the end
    straight = train(config, "mp3d-like", tmp_path / "a", data=data, max_iterations=3, progress=False)
    _interrupt_at(monkeypatch, 2)
    with pytest.raises(TrainingInterrupted, match=r"interrupted after iteration 2; checkpoint saved to .*last\.pt") as exc:
        train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=3, progress=False)
    assert exc.value.iteration == 2 and load_checkpoint(tmp_path / "b" / "last.pt").iteration == 2
    monkeypatch.undo()
    resumed = train(config, "mp3d-like", tmp_path / "b", data=data, max_iterations=3, resume=True, progress=False)
    for k, v in straight.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[k], v), k


def test_cli_ctrl_c_is_one_line(data, tmp_path, monkeypatch, capsys):
    import learned.configs
    import learned.train as lt

    monkeypatch.setattr(learned.configs, "get_config", lambda name: _smoke("small", checkpoint_every=100))
    monkeypatch.setattr(lt, "training_data", lambda *a, **k: data)
    _interrupt_at(monkeypatch, 1)
    assert main(["train", "--out", str(tmp_path / "run"), "--max-iterations", "3", "--quiet"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("planegeom: training interrupted after iteration 1; checkpoint saved to")
    assert "--resume" in err[0]
    assert load_checkpoint(tmp_path / "run" / "last.pt").iteration == 1


def test_resume_trims_the_metrics_to_the_checkpoint(data, tmp_path):
    config = _smoke("small")
    train(config, "mp3d-like", tmp_path, data=data, max_iterations=2, progress=False)
    with (tmp_path / "metrics.jsonl").open("a") as f:   # a run killed after logging iteration 3, before its checkpoint
        f.write(json.dumps({"iteration": 3, "stage": "refine", "loss": 1.0}) + "\n" + '{"iteration": 4, "sta')
    train(config, "mp3d-like", tmp_path, data=data, max_iterations=3, resume=True, progress=False)
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in lines if "loss" in r] == [1, 2, 3]
    assert [r["iteration"] for r in lines if "validation" in r] == [3]


def test_the_weights_loader_reads_the_checkpoints_training_writes(data, tmp_path):
    from planegeom.synth import random_pairs

    config = _smoke("small", eval_every=1)
    result = train(config, "mp3d-like", tmp_path, data=data, max_iterations=2, progress=False)
    for name in ("last.pt", "best.pt"):
        model = learned.load_weights(tmp_path / name)
        ck = load_checkpoint(tmp_path / name)
        for k, v in ck.model.state_dict().items():
            assert torch.equal(model.state_dict()[k], v), (name, k)
    for k, v in result.model.state_dict().items():
        assert torch.equal(learned.load_weights(tmp_path / "last.pt").state_dict()[k], v), k
    problem = random_pairs(1).problems()[0]
    assert pg_refine(str(tmp_path / "last.pt"), problem).status in ("ok", "worse-than-initial")


def pg_refine(weights, problem):
    import planegeom as pg

    return pg.refiners.get("nopesac-soft", weights=weights).refine(problem)
