"""The NOPE-SAC training losses: zero at the ground truth, the official weighting, finite gradients, checks."""

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import learned
from learned import losses

from .conftest import randomise


def _poses(rng, n):
    q = Rotation.random(n, random_state=rng).as_quat(scalar_first=True)
    q = q * np.where(q[:, :1] >= 0, 1.0, -1.0)
    return torch.tensor(q), torch.tensor(rng.normal(size=(n, 3)))


def _head_out(seed=3, counts=(1, 3, 5)):
    head = randomise(learned.PoseHead(pose_dim=32, geo_dim=64, decoder_dim=32), seed).double().train()
    rng = np.random.default_rng(seed)
    B, M = len(counts), max(counts)
    q, t = _poses(rng, B)
    n = rng.normal(size=(B, M, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    p1 = torch.tensor(n * rng.uniform(1, 3, size=(B, M, 1)))
    p2 = torch.tensor(n[..., ::-1].copy() * rng.uniform(1, 3, size=(B, M, 1)))
    return head, head(q, t, p1, p2, torch.tensor(counts)), q, t


def test_pose_loss_is_zero_at_the_ground_truth_with_finite_gradients():
    q, t = _poses(np.random.default_rng(0), 4)
    qp, tp = q.clone().requires_grad_(), t.clone().requires_grad_()
    l_t, l_q = losses.pose_loss(qp, tp, q, t)
    assert float(l_t.detach()) == 0.0 and float(l_q.detach()) < 1e-15
    (l_t + l_q).backward()
    assert torch.isfinite(qp.grad).all() and torch.isfinite(tp.grad).all()


def test_pose_loss_is_the_mean_plain_norm_and_keeps_the_sign():
    q, t = _poses(np.random.default_rng(1), 3)
    shift = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], dtype=t.dtype)
    l_t, l_q = losses.pose_loss(-2.0 * q, t + shift, q, t)  # scale is normalised away, the sign is not
    assert float(l_t) == pytest.approx(2.0)
    assert float(l_q) == pytest.approx(2.0)


@pytest.mark.parametrize("bad, match", [
    ({"q_pred": torch.zeros(2, 3)}, "q_pred: expected a tensor of shape"),
    ({"t_gt": torch.zeros(3, 3)}, "same non-zero batch size"),
    ({"q_gt": torch.zeros(2, 4)}, "zero quaternion"),
])
def test_pose_loss_rejects_bad_input(bad, match):
    args = {"q_pred": torch.tensor([[1.0, 0, 0, 0]] * 2), "t_pred": torch.zeros(2, 3),
                "q_gt": torch.tensor([[1.0, 0, 0, 0]] * 2), "t_gt": torch.zeros(2, 3)}
    with pytest.raises(ValueError, match=match):
        losses.pose_loss(**{**args, **bad})


def test_random_poses_follow_the_official_sampler():
    q, t = losses.random_poses(2000, np.random.default_rng(5), dtype=torch.float64)
    assert q.shape == (2000, 4) and t.shape == (2000, 3)
    torch.testing.assert_close(torch.linalg.vector_norm(q, dim=-1), torch.ones(2000, dtype=torch.float64))
    assert bool((q[:, 0] >= 0).all())
    assert float(t.abs().max()) <= 2.5 and float(t.abs().max()) > 2.4
    angles = 2 * torch.acos(q[:, 0].clamp(max=1.0))
    assert float(angles.max()) > 3.0  # |rotvec| reaches sqrt(3) * 2.5 > pi, folded by the w >= 0 flip
    q2, t2 = losses.random_poses(2000, np.random.default_rng(5), dtype=torch.float64)
    assert torch.equal(q, q2) and torch.equal(t, t2)
    with pytest.raises(ValueError, match="n: expected a positive integer"):
        losses.random_poses(0, np.random.default_rng(0))


def test_reconstruction_loss_matches_the_aim_and_has_gradients():
    head = learned.PoseHead(pose_dim=32, geo_dim=32, decoder_dim=32).double()
    q, t = _poses(np.random.default_rng(2), 5)
    q = -q  # the target is the sign-fixed input
    terms = losses.reconstruction_loss(head, q, t, "rec")
    with torch.no_grad():
        aim = head.aim(q, t)
    assert float(terms["rec_trans"].detach()) == pytest.approx(float(torch.linalg.vector_norm(aim.t - t, dim=-1).mean()))
    assert float(terms["rec_rot"].detach()) == pytest.approx(float(torch.linalg.vector_norm(aim.q - (-q), dim=-1).mean()))
    losses.total(terms).backward()
    grads = [p.grad for p in head.rot_enc.parameters()] + [p.grad for p in head.linear_trans.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert float(head.linear_trans.weight.grad.abs().sum()) > 0


def test_refinement_loss_official_weighting():
    head, out, _, _ = _head_out()
    q_gt, t_gt = _poses(np.random.default_rng(9), 3)
    W = 0.5
    terms = losses.refinement_loss(out, q_gt, t_gt, W, "r_")
    vals = {k: float(v.detach()) for k, v in terms.items()}
    assert set(terms) == {f"r_{k}" for k in ("soft_trans", "soft_rot", "avg_trans", "avg_rot", "score_rot", "score_trans", "self_consistency")}
    for name in ("soft", "avg"):
        with torch.no_grad():
            l_t, l_q = losses.pose_loss(*out.poses[name], q_gt, t_gt)
        assert vals[f"r_{name}_trans"] == pytest.approx(W * float(l_t))
        assert vals[f"r_{name}_rot"] == pytest.approx(W * float(l_q))
    s_rot, s_trans, sc = [], [], []
    hq, ht, sr, st, ct = (x.detach() for x in (out.hyp_q, out.hyp_t, out.score_rot, out.score_trans, out.cost_trans))
    for b, m in enumerate([1, 3, 5]):
        k_r = int(np.argmin([float(torch.linalg.vector_norm(q_gt[b] - hq[b, k])) for k in range(m + 1)]))
        k_t = int(np.argmin([float(torch.linalg.vector_norm(t_gt[b] - ht[b, k])) for k in range(m + 1)]))
        s_rot.append(abs(1 - float(sr[b, k_r])))
        s_trans.append(abs(1 - float(st[b, k_t])))
        sc.append(np.mean([float(ct[b, j + 1, j]) for j in range(m)]))
    assert vals["r_score_rot"] == pytest.approx(0.01 * W * np.mean(s_rot))
    assert vals["r_score_trans"] == pytest.approx(0.02 * W * np.mean(s_trans))
    assert vals["r_self_consistency"] == pytest.approx(0.1 * W * np.mean(sc))
    losses.total(terms).backward()
    for name, p in head.named_parameters():
        assert p.grad is None or torch.isfinite(p.grad).all(), name
    assert float(head.trans_score_mlp.layers[0].weight.grad.abs().sum()) > 0  # the scoring loss reaches the scorer
    assert float(head.g_in.layers[0].weight.grad.abs().sum()) > 0


def test_refinement_loss_is_zero_where_every_prediction_is_exact():
    _, out, _, _ = _head_out()
    q_s, t_s = out.poses["soft"]
    exact = dataclasses.replace(
        out, poses={**out.poses, "avg": (q_s, t_s)}, cost_trans=torch.zeros_like(out.cost_trans),
        hyp_q=out.hyp_q.clone(), score_rot=torch.where(out.hyp_valid, 1.0, 0.0).to(out.score_rot.dtype) * (torch.arange(out.hyp_valid.shape[1]) == 0),
        score_trans=torch.where(out.hyp_valid, 1.0, 0.0).to(out.score_rot.dtype) * (torch.arange(out.hyp_valid.shape[1]) == 0),
        hyp_t=out.hyp_t.clone())
    exact.hyp_q[:, 0], exact.hyp_t[:, 0] = q_s.detach(), t_s.detach()  # the ground truth is hypothesis 0 with score 1
    terms = losses.refinement_loss(exact, q_s.detach(), t_s.detach(), 1.0, "")
    vals = {k: float(v.detach()) for k, v in terms.items()}
    assert all(abs(v) < 1e-12 for v in vals.values()), vals


def test_refinement_loss_rejects_pairs_without_correspondences_and_bad_weights():
    _, out, q, t = _head_out()
    with pytest.raises(ValueError, match="weight: expected a finite non-negative number"):
        losses.refinement_loss(out, q, t, float("nan"), "")
    bad = dataclasses.replace(out, num_matches=torch.tensor([0, 3, 5]))
    with pytest.raises(ValueError, match="at least one correspondence"):
        losses.refinement_loss(bad, q, t, 1.0, "")


def test_matching_loss_targets_matches_and_dustbins():
    # 2 + 1 view-1 planes (one padded), 2 view-2 planes; plane 0 <-> 1 matched, the others go to the dustbins.
    matches = torch.zeros(1, 3, 2, dtype=torch.bool)
    matches[0, 0, 1] = True
    v1, v2 = torch.tensor([[True, True, False]]), torch.tensor([[True, True]])
    perfect = torch.full((1, 4, 3), -30.0, dtype=torch.float64)
    for i, j in ((0, 1), (1, 2), (3, 0)):
        perfect[0, i, j] = 0.0
    assert float(losses.matching_loss(perfect, matches, v1, v2)["matching"]) == 0.0
    logp = perfect.clone().requires_grad_()
    with torch.no_grad():
        logp[0, 0, 1] = -1.0
        logp[0, 3, 0] = -2.0
    value = losses.matching_loss(logp, matches, v1, v2)["matching"]
    assert float(value.detach()) == pytest.approx(2.0 * (1.0 + 0.0 + 2.0) / 3)
    value.backward()
    assert torch.isfinite(logp.grad).all() and float(logp.grad[0, 0, 0]) == 0.0
    with pytest.raises(ValueError, match="involves a padded plane"):
        bad = matches.clone()
        bad[0, 2, 0] = True
        losses.matching_loss(perfect, bad, v1, v2)


def test_matching_loss_through_the_matcher_has_finite_gradients():
    matcher = learned.PlaneMatcher(32, 4, 2, sinkhorn_iters=20).double()
    rng = np.random.default_rng(4)
    p = torch.tensor(rng.normal(size=(2, 5, 3)))
    app = torch.tensor(rng.normal(size=(2, 5, 256)))
    q = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    out = matcher(app, app, p, p, q, torch.zeros(2, 3, dtype=torch.float64))
    matches = torch.eye(5, dtype=torch.bool).expand(2, 5, 5)
    valid = torch.ones(2, 5, dtype=torch.bool)
    losses.total(losses.matching_loss(out.log_assignment, matches, valid, valid)).backward()
    grads = [p.grad for p in matcher.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert matcher.dustbin.grad is not None and float(matcher.dustbin.grad.abs()) > 0
