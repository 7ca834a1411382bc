"""PlaneMatcher: padded batches equal per-pair runs, Sinkhorn and extraction equal the numpy core, gradients, input checks."""

import copy

import numpy as np
import pytest
import torch

from learned import log_sinkhorn, mutual_assignment
from planegeom import mutual_matches, sinkhorn

from ..strategies import rng_of


def view_pair(rng, K1: int, K2: int):
    """Appearance embeddings and planes of one pair of views (float64 numpy), half of view 2 echoing view 1."""
    app1 = rng.standard_normal((K1, 256))
    app2 = rng.standard_normal((K2, 256))
    k = min(K1, K2) // 2
    app2[:k] = app1[:k] + 0.5 * rng.standard_normal((k, 256))
    n = rng.standard_normal((K1 + K2, 3))
    p = n / np.linalg.norm(n, axis=1, keepdims=True) * rng.uniform(0.5, 4.0, (K1 + K2, 1))
    return app1, app2, p[:K1], p[K1:]


def pose(rng):
    q = rng.standard_normal(4)
    return q / np.linalg.norm(q), rng.normal(0.0, 1.5, 3)


def padded_batch(pairs, poses):
    B = len(pairs)
    K1 = max(a.shape[0] for a, *_ in pairs)
    K2 = max(b.shape[0] for _, b, *_ in pairs)
    app1, app2 = np.zeros((B, K1, 256)), np.zeros((B, K2, 256))
    p1, p2 = np.zeros((B, K1, 3)), np.zeros((B, K2, 3))
    v1, v2 = np.zeros((B, K1), bool), np.zeros((B, K2), bool)
    for i, (a1, a2, q1, q2) in enumerate(pairs):
        app1[i, :len(a1)], app2[i, :len(a2)], p1[i, :len(a1)], p2[i, :len(a2)] = a1, a2, q1, q2
        v1[i, :len(a1)], v2[i, :len(a2)] = True, True
    q = np.stack([p[0] for p in poses])
    t = np.stack([p[1] for p in poses])
    return [torch.tensor(x) for x in (app1, app2, p1, p2, q, t, v1, v2)]


def test_padded_batch_equals_each_pair_alone(random_model_f64):
    matcher = random_model_f64.matcher
    rng = rng_of(4)
    sizes = [(3, 5), (7, 2), (1, 1), (6, 6), (4, 0)]
    pairs = [view_pair(rng, *s) for s in sizes]
    poses = [pose(rng) for _ in sizes]
    with torch.no_grad():
        batch = matcher(*padded_batch(pairs, poses))
    assert int(batch.assignment.sum()) >= 5  # the comparison below is not vacuous
    with torch.no_grad():
        for b, ((k1, k2), (a1, a2, q1, q2), (q, t)) in enumerate(zip(sizes, pairs, poses)):
            assert bool(torch.isfinite(batch.scores).all())
            if k2 == 0:  # an empty view: nothing to match, nothing undefined
                assert not bool(batch.assignment[b].any())
                assert bool(torch.isneginf(batch.log_assignment[b, :, :-1]).all())
                continue
            one = matcher(*(torch.tensor(x)[None] for x in (a1, a2, q1, q2, q, t)))
            torch.testing.assert_close(batch.scores[b, :k1, :k2], one.scores[0], atol=1e-11, rtol=1e-11)
            logp = batch.log_assignment[b]
            inner = torch.cat([torch.cat([logp[:k1, :k2], logp[:k1, -1:]], 1), torch.cat([logp[-1:, :k2], logp[-1:, -1:]], 1)])
            torch.testing.assert_close(inner, one.log_assignment[0], atol=1e-10, rtol=1e-10)
            assert torch.equal(batch.assignment[b, :k1, :k2], one.assignment[0])
            assert not bool(batch.assignment[b, k1:].any() or batch.assignment[b, :, k2:].any())


def test_sinkhorn_and_extraction_equal_the_numpy_core():
    rng = rng_of(12)
    B, K1, K2 = 4, 6, 5
    S = rng.normal(0.0, 3.0, (B, K1, K2))
    v1 = rng.random((B, K1)) < 0.8
    v2 = rng.random((B, K2)) < 0.8
    v1[:, 0] = v2[:, 0] = True
    ours = log_sinkhorn(torch.tensor(S), torch.tensor(0.7, dtype=torch.float64), torch.tensor(v1), torch.tensor(v2)).numpy()
    core = sinkhorn(S, 0.7, row_valid=v1, col_valid=v2)
    finite = np.isfinite(core)
    np.testing.assert_array_equal(np.isfinite(ours), finite)
    np.testing.assert_allclose(ours[finite], core[finite], atol=1e-10)
    P = np.exp(ours)  # real rows and columns carry unit mass (columns exactly: v is updated last)
    np.testing.assert_allclose(P[:, :-1, :].sum(-1)[v1], 1.0, atol=1e-3)
    np.testing.assert_allclose(P[:, :, :-1].sum(-2)[v2], 1.0, atol=1e-9)
    for threshold in (0.05, 0.2, 0.5):
        A = mutual_assignment(torch.tensor(ours), threshold).numpy()
        np.testing.assert_array_equal(A, mutual_matches(np.where(np.isfinite(ours), ours, -np.inf), threshold))


def test_geometric_term_is_detached_and_backward_reaches_every_parameter(random_model_f64):
    matcher = copy.deepcopy(random_model_f64.matcher).train()
    rng = rng_of(1)
    a1, a2, q1, q2 = view_pair(rng, 5, 4)
    q, t = pose(rng)
    p1 = torch.tensor(q1)[None].requires_grad_(True)
    out = matcher(torch.tensor(a1)[None], torch.tensor(a2)[None], p1, torch.tensor(q2)[None], torch.tensor(q)[None], torch.tensor(t)[None])
    # the official matching loss on a ground-truth assignment (two pairs, one dustbin entry)
    gt = torch.zeros(1, 6, 5, dtype=torch.bool)
    gt[0, 0, 0] = gt[0, 1, 2] = gt[0, 2, 4] = True
    loss = 2.0 * (-out.log_assignment[gt].clamp(max=0.0)).mean()
    loss.backward()
    assert p1.grad is None
    dead = [n for n, p in matcher.named_parameters() if p.grad is None or not bool(p.grad.abs().sum() > 0)]
    assert not dead, dead


def test_assignment_is_one_to_one_and_above_threshold(random_model_f64):
    rng = rng_of(30)
    pairs = [view_pair(rng, 8, 9) for _ in range(3)]
    with torch.no_grad():
        out = random_model_f64.matcher(*padded_batch(pairs, [pose(rng) for _ in range(3)]))
    A = out.assignment
    assert int(A.sum()) >= 6
    assert int(A.sum(-1).max()) <= 1 and int(A.sum(-2).max()) <= 1
    assert bool((out.log_assignment[:, :-1, :-1][A].exp() > 0.2).all())


def test_bad_inputs(random_model_f64):
    matcher = random_model_f64.matcher
    rng = rng_of(0)
    args = [torch.tensor(x)[None] for x in (*view_pair(rng, 3, 4), *pose(rng))]
    app1, app2, p1, p2, q, t = args
    cases = [
        ((app1[..., :128], app2, p1, p2, q, t), r"app1: expected shape \(B, M, 256\)"),
        ((app1, app2, p1[:, :2], p2, q, t), "p1, p2: expected 3 and 4 planes"),
        ((app1, app2, p1, p2, q * 3, t), "q: expected unit quaternions"),
        ((app1, app2.new_full(app2.shape, float("inf")), p1, p2, q, t), "app2: contains NaN or infinite"),
        ((app1, app2, p1, p2, q, t.expand(2, 3)), "batch sizes differ"),
        ((app1, app2, p1, p2, q, t, torch.ones(1, 3)), "valid1: expected a boolean mask"),
        ((app1, app2, p1, p2, q, t, None, torch.ones(1, 3, dtype=torch.bool)), r"valid2: expected shape \(1, 4\)"),
        ((app1, app2, p1 * 0, p2, q, t), "p1: zero-length plane vector"),
    ]
    for a, message in cases:
        with pytest.raises(ValueError, match=message):
            matcher(*a)
