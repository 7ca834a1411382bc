"""NopeSAC end to end (AIM -> matcher -> refinement -> post-filter): batching, pair order, no-match pairs."""

import torch

import learned
from learned.geometry import post_filter

from ..strategies import rng_of
from .test_matcher import padded_batch, pose, view_pair


def test_matched_pairs_are_in_nonzero_order():
    A = torch.zeros(2, 4, 5, dtype=torch.bool)
    A[0, 3, 1] = A[0, 0, 4] = A[0, 2, 0] = True
    A[1, 1, 1] = True
    pairs, counts = learned.matched_pairs(A)
    assert counts.tolist() == [3, 1]
    assert pairs[0].tolist() == [[0, 4], [2, 0], [3, 1]]
    assert pairs[1].tolist() == [[1, 1], [-1, -1], [-1, -1]]


def test_batched_pipeline_equals_each_pair_alone(random_model_f64):
    model = random_model_f64
    rng = rng_of(4)
    sizes = [(3, 5), (7, 2), (1, 1), (6, 6), (4, 3)]
    pairs = [view_pair(rng, *s) for s in sizes]
    poses = [pose(rng) for _ in sizes]
    app1, app2, p1, p2, q, t, v1, v2 = padded_batch(pairs, poses)
    with torch.no_grad():
        batch = model(q, t, p1, p2, app1, app2, v1, v2)
    assert int(batch.head.num_matches.sum()) >= 5
    for b, ((k1, k2), (a1, a2, q1, q2), (qb, tb)) in enumerate(zip(sizes, pairs, poses)):
        with torch.no_grad():
            one = model(*(torch.tensor(x)[None] for x in (qb, tb, q1, q2, a1, a2)))
        m = int(one.head.num_matches[0])
        assert int(batch.head.num_matches[b]) == m
        assert torch.equal(batch.pairs[b, :m], one.pairs[0])
        for name in learned.FUSIONS:
            torch.testing.assert_close(batch.head.poses[name][0][b], one.head.poses[name][0][0], atol=1e-11, rtol=1e-11)
            torch.testing.assert_close(batch.head.poses[name][1][b], one.head.poses[name][1][0], atol=1e-11, rtol=1e-11)
            assert torch.equal(batch.assignment_post[name][b, :k1, :k2], one.assignment_post[name][0])
            assert torch.equal(batch.keep[name][b, :m], one.keep[name][0])


def test_post_filter_is_applied_to_the_matched_pairs(random_model_f64):
    rng = rng_of(9)
    a1, a2, q1, q2 = view_pair(rng, 6, 6)
    q, t = pose(rng)
    with torch.no_grad():
        out = random_model_f64(*(torch.tensor(x)[None] for x in (q, t, q1, q2, a1, a2)))
    pairs = out.pairs[0]
    assert len(pairs) > 0
    for name in learned.FUSIONS:
        fq, ft = out.head.poses[name]
        keep = post_filter(torch.tensor(q1)[pairs[:, 0]], torch.tensor(q2)[pairs[:, 1]], fq, ft)
        assert torch.equal(out.keep[name][0], keep)
        post = out.assignment_post[name][0]
        assert torch.equal(post, out.matching.assignment[0] & post)
        assert int(post.sum()) == int(keep.sum())


def test_pairs_without_matches_return_the_aim_pose(random_model_f64):
    """A view with no valid plane gives m = 0: every fusion returns the AIM reconstruction, alone or in a batch."""
    rng = rng_of(2)
    pairs = [view_pair(rng, 6, 6), view_pair(rng, 3, 4)]
    app1, app2, p1, p2, q, t, v1, v2 = padded_batch(pairs, [pose(rng), pose(rng)])
    v2[1] = False
    with torch.no_grad():
        mixed = random_model_f64(q, t, p1, p2, app1, app2, v1, v2)
        alone = random_model_f64(q[1:], t[1:], p1[1:], p2[1:], app1[1:], app2[1:], v1[1:], v2[1:])
    assert int(mixed.head.num_matches[0]) > 0 and int(mixed.head.num_matches[1]) == 0
    assert alone.pairs.shape == (1, 0, 2)
    for name in learned.FUSIONS:
        for out, b in ((mixed, 1), (alone, 0)):
            assert torch.equal(out.head.poses[name][0][b], out.head.aim.q[b])
            assert torch.equal(out.head.poses[name][1][b], out.head.aim.t[b])
            assert not bool(out.assignment_post[name][b].any())


def test_views_without_planes(random_model_f64):
    """Zero planes in a view (an empty tensor, not padding): no matches, the AIM pose, dustbin-only transport."""
    rng = rng_of(5)
    a1, _, q1, _ = view_pair(rng, 3, 1)
    q, t = pose(rng)
    empty_p, empty_a = torch.zeros(1, 0, 3, dtype=torch.float64), torch.zeros(1, 0, 256, dtype=torch.float64)
    with torch.no_grad():
        out = random_model_f64(torch.tensor(q)[None], torch.tensor(t)[None], torch.tensor(q1)[None], empty_p,
                               torch.tensor(a1)[None], empty_a)
    assert out.matching.assignment.shape == (1, 3, 0) and out.pairs.shape == (1, 0, 2)
    assert torch.equal(out.matching.log_assignment[0, :, 0], torch.tensor([0.0, 0.0, 0.0, float("-inf")], dtype=torch.float64))
    for name in learned.FUSIONS:
        assert torch.equal(out.head.poses[name][0], out.head.aim.q)
