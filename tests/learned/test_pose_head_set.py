"""PoseHead(scoring="set") and nopesac-pi: order and padding invariance, gradients, config round trip, refiner weights."""

import copy

import numpy as np
import pytest
import torch

import learned
import learned.refiners as lr
from learned.configs import SMALL, SMALL_PI, TrainConfig, get_config
from planegeom import refiners

from .conftest import randomise
from .test_pose_head import random_inputs
from .test_refiners import expected

WIDTHS = dict(pose_dim=32, geo_dim=64, decoder_dim=64, score_hidden=32, score_dim=16)


def set_head(seed: int = 5) -> learned.PoseHead:
    """A small float64 set-scoring head with sensitive random weights (score outputs x 10, as conftest does)."""
    head = randomise(learned.PoseHead(scoring="set", **WIDTHS), seed=seed).double().eval()
    with torch.no_grad():
        head.rot_score_set.out.weight.mul_(10.0)
        head.trans_score_set.out.weight.mul_(10.0)
    return head


def permuted(inputs, perm):
    q, t, p1, p2, m = inputs
    return q, t, p1[:, perm], p2[:, perm], m


def test_scores_follow_a_permutation_of_the_correspondences():
    head = set_head()
    inputs = random_inputs(11, [7])
    perm = torch.tensor([3, 0, 6, 1, 5, 2, 4])
    rows = torch.cat([torch.zeros(1, dtype=torch.long), perm + 1])  # hypothesis row 1 + i comes from correspondence perm[i]
    with torch.no_grad():
        a, b = head(*inputs), head(*permuted(inputs, perm))
    for name in ("score_logit_rot", "score_logit_trans", "score_rot", "score_trans", "hyp_q", "hyp_t"):
        torch.testing.assert_close(getattr(b, name)[0], getattr(a, name)[0][rows], rtol=1e-9, atol=1e-12, msg=name)
    assert float(a.score_rot[0].max() - a.score_rot[0].min()) > 1e-3  # the scores do differ between hypotheses
    for fusion in ("soft", "max-score", "min-cost", "avg"):
        for x, y in zip(a.poses[fusion], b.poses[fusion]):
            torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-12)


def test_the_faithful_scoring_is_not_order_invariant(random_head):
    """Contrast: the official 50-column MLP sees the initial hypothesis' costs in column order."""
    inputs = random_inputs(11, [7])
    perm = torch.tensor([3, 0, 6, 1, 5, 2, 4])
    with torch.no_grad():
        a, b = random_head(*inputs), random_head(*permuted(inputs, perm))
    assert not torch.allclose(a.score_logit_rot[0, 0], b.score_logit_rot[0, 0], rtol=1e-6, atol=1e-9)


def test_padding_and_batch_mates_change_nothing():
    head = set_head()
    batch = random_inputs(12, [5, 9, 0, 1], width=12)  # rows past each count hold junk planes
    with torch.no_grad():
        together = head(*batch)
        for b, m in enumerate([5, 9, 0, 1]):
            q, t, p1, p2, _ = batch
            alone = head(q[b:b + 1], t[b:b + 1], p1[b:b + 1, :max(m, 1)], p2[b:b + 1, :max(m, 1)], torch.tensor([m]))
            for name in ("score_logit_rot", "score_logit_trans", "score_rot", "score_trans"):
                torch.testing.assert_close(getattr(together, name)[b, :m + 1], getattr(alone, name)[0, :m + 1],
                                           rtol=1e-9, atol=1e-12, msg=name)
            for fusion in ("soft", "max-score"):
                for x, y in zip(together.poses[fusion], alone.poses[fusion]):
                    torch.testing.assert_close(x[b], y[0], rtol=1e-9, atol=1e-12)


def test_gradients_reach_both_set_scorers():
    head = set_head().train()
    q, t, p1, p2, m = random_inputs(13, [4, 6])
    out = head(q, t, p1, p2, m)
    qs, ts = out.poses["soft"]
    (qs.square().sum() + ts.square().sum() + out.score_logit_rot.square().sum()).backward()
    for scorer in (head.rot_score_set, head.trans_score_set):
        for name, p in scorer.named_parameters():
            assert p.grad is not None and bool(torch.isfinite(p.grad).all()) and float(p.grad.abs().sum()) > 0, name


def test_scoring_option_and_state_dict_layouts():
    faithful = learned.PoseHead(**WIDTHS)
    assert faithful.scoring == "mlp50" and "rot_score_mlp.layers.0.weight" in faithful.state_dict()
    pi = learned.PoseHead(scoring="set", **WIDTHS)
    assert not any(k.startswith(("rot_score_mlp", "rot_score_out", "trans_score_mlp", "trans_score_out")) for k in pi.state_dict())
    with pytest.raises(ValueError, match="scoring: expected one of mlp50, set"):
        learned.PoseHead(scoring="attention")
    with pytest.raises(ValueError, match="scoring: expected one of"):
        SMALL.replace(scoring="mlp")


def test_small_pi_config_round_trips_through_weight_files(tmp_path):
    assert get_config("small-pi") is SMALL_PI and SMALL_PI.scoring == "set"
    assert SMALL_PI.replace(name="small", scoring="mlp50") == SMALL  # the same widths and schedule otherwise
    assert TrainConfig.from_dict(SMALL_PI.to_dict()) == SMALL_PI
    old = SMALL.to_dict()
    del old["scoring"]  # checkpoints written before the option read as the faithful head
    assert TrainConfig.from_dict(old) == SMALL
    torch.manual_seed(0)
    model = SMALL_PI.build_model()
    path = tmp_path / "pi.pt"
    learned.save_weights(model, path, SMALL_PI.to_dict())
    loaded = learned.load_weights(path)
    assert loaded.pose_head.scoring == "set"
    own, back = model.state_dict(), loaded.state_dict()
    assert own.keys() == back.keys() and all(torch.equal(own[k], back[k]) for k in own)


def test_train_cli_accepts_small_pi():
    from bench.cli import build_parser

    args = build_parser().parse_args(["train", "--config", "small-pi", "--out", "x"])
    assert args.config == "small-pi"


def test_nopesac_pi_needs_its_own_weights(monkeypatch, tmp_path, random_model_f64):
    monkeypatch.setattr(lr, "PI_WEIGHTS", {f: tmp_path / f"nopesac-pi-{f}.pt" for f in ("mp3d", "scannet")})
    cls = refiners.refiner_class("nopesac-pi")
    assert cls is lr.NopeSACPiRefiner and cls.fusion == "soft"
    assert "nopesac-pi-mp3d.pt" in cls.unavailable()
    with pytest.raises(ValueError, match="weights: no trained weights shipped yet"):
        refiners.get("nopesac-pi")
    faithful = tmp_path / "faithful.pt"
    learned.save_weights(copy.deepcopy(random_model_f64).float(), faithful)
    with pytest.raises(ValueError, match="holds a head with 'mlp50' hypothesis scoring; nopesac-pi needs 'set'"):
        refiners.get("nopesac-pi", weights=str(faithful))


def test_nopesac_pi_runs_the_set_head(tmp_path):
    import dataclasses

    import planegeom as pg
    import planegeom.synth

    head = set_head(seed=9).float().double()  # the file holds float32 weights
    config = SMALL_PI.replace(**WIDTHS, matcher_dim=32, matcher_heads=4, matcher_rounds=1)
    model = config.build_model()
    model.pose_head.load_state_dict(head.state_dict())
    path = tmp_path / "pi.pt"
    learned.save_weights(model, path, config.to_dict())
    P = pg.synth.random_pairs(4, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=2), seed=3)
    problems = [dataclasses.replace(p, matches=p.matches[:k]) for p, k in zip(P.problems(), (0, 1, 5, 8))]
    results = refiners.get("nopesac-pi", weights=str(path), dtype="float64").refine_batch(problems)
    R, t, _, _ = expected(head, problems, "soft")
    for b, r in enumerate(results):
        np.testing.assert_allclose(r.pose.R, R[b], atol=1e-9)
        np.testing.assert_allclose(r.pose.t, t[b], atol=1e-9)
