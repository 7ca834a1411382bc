"""PoseHead: valid-rows computation equals the official 50-row padded one, batching, fusion rules, gradients, input checks."""

import copy

import numpy as np
import pytest
import torch
from torch.nn import functional as F

import learned
from learned.geometry import geometry_rows, hypothesis_costs, quat_wxyz_to_matrix
from planegeom import adapters, fuse_max_score, fuse_min_cost

from ..strategies import rng_of


def random_inputs(seed: int, counts, width: int | None = None):
    """(q_init (B, 4), t_init (B, 3), p1, p2 (B, N, 3), counts) float64; rows past a count hold junk planes."""
    rng = rng_of(seed)
    B, N = len(counts), width or max(max(counts), 1)
    q = rng.standard_normal((B, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = rng.normal(0.0, 2.0, (B, 3))
    n = rng.standard_normal((2, B, N, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    p = n * rng.uniform(0.3, 4.0, (2, B, N, 1))
    return (torch.tensor(q), torch.tensor(t), torch.tensor(p[0]), torch.tensor(p[1]), torch.tensor(counts))


def official_padded(head: learned.PoseHead, q_init, t_init, p1, p2, m: int):
    """One pair the official way: 50 zero-padded rows through G ... D, 51 x 50 masked costs and scores."""
    N = head.num_queries
    aim = head.aim(q_init[None], t_init[None])
    P1 = torch.zeros(N, 3, dtype=p1.dtype)
    P2 = torch.zeros(N, 3, dtype=p1.dtype)
    P1[:m], P2[:m] = p1[:m], p2[:m]
    rows = torch.zeros(N, 8, dtype=p1.dtype)
    if m:
        rows[:m] = geometry_rows(P1[:m], P2[:m], quat_wxyz_to_matrix(aim.q).expand(m, 3, 3), aim.t.expand(m, 3))[0]
    g = head.g_out(head.g_in(rows))
    e_r = head.e_r(g)
    e_t = head.e_t_out(head.e_t_in(torch.cat([g, e_r], -1)))
    h_r = F.relu(head.d_r(torch.cat([aim.feat_rot.expand(N, -1), e_r], -1)))
    h_t = F.relu(head.d_t(torch.cat([aim.feat_trans.expand(N, -1), e_t], -1)))
    Q = torch.cat([aim.q, F.normalize(head.linear_rot(h_r), dim=-1)])
    Tr = torch.cat([aim.t, head.linear_trans(h_t)])
    mask = ((torch.arange(N + 1)[:, None] <= m) & (torch.arange(N)[None] < m)).to(p1.dtype)
    c_r, c_t = hypothesis_costs(P1.expand(N + 1, N, 3), P2.expand(N + 1, N, 3), quat_wxyz_to_matrix(Q), Tr)
    c_r, c_t = c_r * mask, c_t * mask
    z_r = head.rot_score_out(head.rot_score_mlp(torch.exp(-c_r) * mask))[:, 0]
    z_t = head.trans_score_out(head.trans_score_mlp(torch.exp(-c_t) * mask))[:, 0]
    s_r, s_t = torch.softmax(z_r[:m + 1], 0), torch.softmax(z_t[:m + 1], 0)
    F_r = torch.cat([aim.feat_rot, h_r])[:m + 1]
    F_t = torch.cat([aim.feat_trans, h_t])[:m + 1]
    soft = (F.normalize(head.linear_rot(s_r @ F_r), dim=-1), head.linear_trans(s_t @ F_t))
    return dict(hyp_q=Q[:m + 1], hyp_t=Tr[:m + 1], cost_rot=c_r[:m + 1, :m], cost_trans=c_t[:m + 1, :m],
                logit_rot=z_r[:m + 1], logit_trans=z_t[:m + 1], score_rot=s_r, score_trans=s_t, soft=soft)


def test_valid_rows_equal_the_padded_official_computation(random_head):
    counts = [0, 1, 2, 4, 9, 50]
    q, t, p1, p2, m = random_inputs(3, counts)
    with torch.no_grad():
        out = random_head(q, t, p1, p2, m)
        for b, mb in enumerate(counts):
            ref = official_padded(random_head, q[b], t[b], p1[b], p2[b], mb)
            opts = dict(atol=1e-11, rtol=1e-11)
            torch.testing.assert_close(out.hyp_q[b, :mb + 1], ref["hyp_q"], **opts)
            torch.testing.assert_close(out.hyp_t[b, :mb + 1], ref["hyp_t"], **opts)
            torch.testing.assert_close(out.cost_rot[b, :mb + 1, :mb], ref["cost_rot"], **opts)
            torch.testing.assert_close(out.cost_trans[b, :mb + 1, :mb], ref["cost_trans"], **opts)
            torch.testing.assert_close(out.score_logit_rot[b, :mb + 1], ref["logit_rot"], **opts)
            torch.testing.assert_close(out.score_logit_trans[b, :mb + 1], ref["logit_trans"], **opts)
            torch.testing.assert_close(out.score_rot[b, :mb + 1], ref["score_rot"], **opts)
            torch.testing.assert_close(out.score_trans[b, :mb + 1], ref["score_trans"], **opts)
            if mb >= 2:
                torch.testing.assert_close(out.poses["soft"][0][b], ref["soft"][0], **opts)
                torch.testing.assert_close(out.poses["soft"][1][b], ref["soft"][1], **opts)
            # outside the valid block everything is zero
            assert not bool(out.hyp_q[b, mb + 1:].any() or out.cost_rot[b, :, mb:].any() or out.score_rot[b, mb + 1:].any())


def test_batched_equals_per_pair_and_ignores_rows_past_the_count(random_head):
    counts = [3, 0, 7, 1, 12, 2]
    q, t, p1, p2, m = random_inputs(11, counts, width=15)
    with torch.no_grad():
        batch = random_head(q, t, p1, p2, m)
        for b, mb in enumerate(counts):
            one = random_head(q[b:b + 1], t[b:b + 1], p1[b:b + 1, :mb], p2[b:b + 1, :mb], m[b:b + 1])
            torch.testing.assert_close(batch.hyp_q[b, :mb + 1], one.hyp_q[0], atol=1e-12, rtol=1e-12)
            torch.testing.assert_close(batch.score_trans[b, :mb + 1], one.score_trans[0], atol=1e-12, rtol=1e-12)
            torch.testing.assert_close(batch.cost_trans[b, :mb + 1, :mb], one.cost_trans[0], atol=1e-12, rtol=1e-12)
            for name in learned.FUSIONS:
                torch.testing.assert_close(batch.poses[name][0][b], one.poses[name][0][0], atol=1e-12, rtol=1e-12)
                torch.testing.assert_close(batch.poses[name][1][b], one.poses[name][1][0], atol=1e-12, rtol=1e-12)


def test_same_inputs_give_the_same_bytes(random_head):
    args = random_inputs(5, [4, 2, 6])
    with torch.no_grad():
        a, b = random_head(*args), random_head(*args)
    for name in learned.FUSIONS:
        assert a.poses[name][0].numpy().tobytes() == b.poses[name][0].numpy().tobytes()
    assert a.score_rot.numpy().tobytes() == b.score_rot.numpy().tobytes()


def test_inference_rules_for_zero_and_one_match(random_head):
    """m = 0: every fusion returns the AIM pose; m = 1: the single hypothesis; m >= 2: the fusions differ."""
    q, t, p1, p2, m = random_inputs(8, [0, 1, 5])
    with torch.no_grad():
        out = random_head(q, t, p1, p2, m)
    for name in learned.FUSIONS:
        fq, ft = out.poses[name]
        torch.testing.assert_close(fq[0], out.aim.q[0], atol=0, rtol=0)
        torch.testing.assert_close(ft[0], out.aim.t[0], atol=0, rtol=0)
        torch.testing.assert_close(fq[1], out.hyp_q[1, 1], atol=0, rtol=0)
        torch.testing.assert_close(ft[1], out.hyp_t[1, 1], atol=0, rtol=0)
    finals = torch.stack([out.poses[name][1][2] for name in learned.FUSIONS])
    assert float(torch.cdist(finals, finals).max()) > 1e-3
    assert bool(torch.all(out.score_rot[0, :1] == 1.0)) and float(out.score_rot[2].sum()) == pytest.approx(1.0)


def test_fusions_select_and_average_as_specified(random_head):
    """Avg includes the initial pose at inference; min-cost / max-score pick the rows the core's fusions pick."""
    counts = [2, 6, 11]
    q, t, p1, p2, m = random_inputs(21, counts)
    with torch.no_grad():
        out = random_head(q, t, p1, p2, m)
        for b, mb in enumerate(counts):
            avg_q, avg_t = random_head._decode(out.hyp_feat_rot[b, :mb + 1].mean(0), out.hyp_feat_trans[b, :mb + 1].mean(0))
            torch.testing.assert_close(out.poses["avg"][0][b], avg_q, atol=1e-12, rtol=1e-9)
            torch.testing.assert_close(out.poses["avg"][1][b], avg_t, atol=1e-12, rtol=1e-9)
    R = adapters.pose_from_habitat(quat_wxyz_to_matrix(out.hyp_q).numpy(), out.hyp_t.numpy())
    valid = out.hyp_valid.numpy()
    R_cv, t_cv = R
    for name, (i_r, i_t) in (
        ("min-cost", fuse_min_cost(R_cv, t_cv, out.cost_rot.numpy(), out.cost_trans.numpy(), valid, return_index=True)[2:]),
        ("max-score", fuse_max_score(R_cv, t_cv, out.score_rot.numpy(), out.score_trans.numpy(), valid, return_index=True)[2:]),
    ):
        batch = np.arange(len(counts))
        np.testing.assert_array_equal(out.poses[name][0].numpy(), out.hyp_q.numpy()[batch, i_r])
        np.testing.assert_array_equal(out.poses[name][1].numpy(), out.hyp_t.numpy()[batch, i_t])


def test_training_semantics(random_head):
    """Training: scores clamped to [0.01, 0.9] and renormalised, Avg over rows 1..m, no single-match rule."""
    head = random_head.train()
    q, t, p1, p2, m = random_inputs(4, [1, 3, 8])
    with torch.no_grad():
        out = head(q, t, p1, p2, m)
    s = out.score_rot
    assert float(s.max()) <= 0.9 / (0.9 + 0.01) + 1e-12
    torch.testing.assert_close(s.sum(-1), torch.ones(3, dtype=s.dtype), atol=1e-9, rtol=0)
    assert float(torch.linalg.vector_norm(out.poses["soft"][1][0] - out.hyp_t[0, 1])) > 1e-6  # m = 1 fuses rows 0 and 1
    for b, mb in enumerate([1, 3, 8]):
        _, avg_t = head._decode(out.hyp_feat_rot[b, 1:mb + 1].mean(0), out.hyp_feat_trans[b, 1:mb + 1].mean(0))
        torch.testing.assert_close(out.poses["avg"][1][b], avg_t, atol=1e-12, rtol=1e-9)
    with pytest.raises(ValueError, match="num_matches: the training forward needs at least one"):
        head(q, t, p1, p2, torch.tensor([0, 3, 8]))


def test_backward_reaches_every_parameter(random_head):
    head = random_head.train()
    q, t, p1, p2, m = random_inputs(9, [2, 5, 3])
    out = head(q, t, p1, p2, m)
    gen = torch.Generator().manual_seed(0)
    loss = sum((torch.randn(x.shape, generator=gen, dtype=x.dtype) * x).sum()
               for name in ("soft", "avg") for x in out.poses[name])
    loss = loss + out.cost_trans.sum()  # the self-consistency term of the official training
    loss.backward()
    dead = [n for n, p in head.named_parameters() if p.grad is None or not bool(p.grad.abs().sum() > 0)]
    assert not dead, dead


def test_float32_module_matches_float64(random_model_f64):
    head64 = random_model_f64.pose_head
    head32 = copy.deepcopy(head64).float()
    args = random_inputs(2, [3, 6])
    with torch.no_grad():
        a = head64(*args)
        b = head32(*args)
    assert b.hyp_q.dtype == torch.float32
    torch.testing.assert_close(b.hyp_t.double(), a.hyp_t, atol=2e-4, rtol=1e-4)


def test_bad_inputs(random_head):
    q, t, p1, p2, m = random_inputs(1, [2, 3])
    cases = [
        ((q[:, :3], t, p1, p2, m), r"q_init: expected shape \(B, 4\)"),
        ((q * 2, t, p1, p2, m), "q_init: expected unit quaternions"),
        ((q.new_full(q.shape, float("nan")), t, p1, p2, m), "q_init: contains NaN"),
        ((q, t[:1], p1, p2, m), "batch sizes differ"),
        ((q, t, p1[..., :2], p2, m), r"p1: expected shape \(B, M, 3\)"),
        ((q, t, p1, p2[:, :2], m), "p1, p2: expected the same shape"),
        ((q, t, p1, p2, m.double()), "num_matches: expected an integer"),
        ((q, t, p1, p2, torch.tensor([2, 4])), "num_matches: a count of 4 exceeds the 3 rows"),
        ((q, t, p1, p2, torch.tensor([-1, 2])), "num_matches: counts must be non-negative"),
        ((q, t, p1, p2, torch.tensor([2])), r"num_matches: expected shape \(2,\)"),
        ((q, t, torch.where(torch.arange(3)[None, :, None] == 1, 0.0, p1), p2, m), "p1: zero-length plane vector"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            random_head(*args)
    # a zero plane past the count is padding, not an error
    random_head(q, t, torch.where(torch.arange(3)[None, :, None] == 2, 0.0, p1), p2, torch.tensor([2, 2]))
    q51, t51, a51, b51, _ = random_inputs(1, [51])
    with pytest.raises(ValueError, match="num_matches: pair 0 has 51 correspondences; .* at most 50"):
        random_head(q51, t51, a51, b51, torch.tensor([51]))
    with pytest.raises(ValueError, match="aim: expected an AimOutput"):
        random_head.refine((q, t), p1, p2, m)
