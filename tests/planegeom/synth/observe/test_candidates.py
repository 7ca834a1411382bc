"""Tests of planegeom.synth.observe.matching: oracle, corrupted and Sinkhorn matchers, precision and recall."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planegeom import Pose, geometric_affinity
from planegeom.synth.observe import (
    AppearanceModel,
    CandidateMatches,
    CorruptedMatcher,
    DetectionModel,
    MatchQuality,
    PlaneLabels,
    RegressionInit,
    SinkhornMatcher,
    match_quality,
    oracle_matches,
    true_matches,
)
from tests.planegeom.synth.observe._gt import gt_pair
from tests.strategies import seeds

DETECT = DetectionModel(miss_rate=0.2, spurious_rate=1.5, offset_noise_m=0.05, normal_noise_deg=2.0)
APPEARANCE = AppearanceModel()


def observed(seed, detect=DETECT, appearance=APPEARANCE, **gt_kw):
    """GT pair, detections of both views and their embeddings, all from one seed."""
    rng = np.random.default_rng(seed)
    g = gt_pair(rng, **gt_kw)
    d1, d2 = detect.detect(g.planes1, rng), detect.detect(g.planes2, rng)
    e1, e2 = appearance.embed(PlaneLabels.from_detections(d1, g.instance1, g.group1),
                              PlaneLabels.from_detections(d2, g.instance2, g.group2), rng)
    return g, d1, d2, e1, e2


@pytest.fixture(scope="module")
def pairs2000():
    small = AppearanceModel(dim=32)  # precision and recall do not depend on the embedding size
    return [observed(s, appearance=small) for s in range(2000)]


def test_true_matches_by_hand():
    source1 = np.array([4, -1, 0, 2])
    source2 = np.array([1, 3, -1, 0])
    gt = np.array([[0, 3], [2, 9], [4, 0], [5, 1]])  # GT plane 2 of view 1 pairs a missed plane
    np.testing.assert_array_equal(true_matches(source1, source2, gt), [[0, 3], [2, 1]])
    o = oracle_matches(source1, source2, gt)
    np.testing.assert_array_equal(o.matches, [[0, 3], [2, 1]])
    np.testing.assert_array_equal(o.scores, [1.0, 1.0])


def test_oracle_is_exactly_the_gt_correspondences_among_detections(pairs2000):
    for g, d1, d2, _, _ in pairs2000[:300]:
        corr = {tuple(c) for c in g.correspondences.tolist()}
        brute = {(a, b) for a in range(len(d1)) for b in range(len(d2))
                 if (d1.source[a], d2.source[b]) in corr}
        assert {tuple(m) for m in oracle_matches(d1.source, d2.source, g.correspondences).matches.tolist()} == brute


@pytest.mark.parametrize("precision, recall", [(0.5, 0.5), (0.8, 0.3)])
def test_corrupted_hits_precision_and_recall_on_2000_pairs(pairs2000, precision, recall):
    model = CorruptedMatcher(precision=precision, recall=recall)
    rng = np.random.default_rng(1)
    q = MatchQuality(0, 0, 0)
    for g, d1, d2, e1, e2 in pairs2000:
        m = model.match(d1.source, d2.source, g.correspondences, rng, embeddings1=e1, embeddings2=e2)
        q = q + match_quality(m.matches, true_matches(d1.source, d2.source, g.correspondences))
    assert abs(q.precision - precision) < 0.02 and abs(q.recall - recall) < 0.02


def test_corrupted_extremes(pairs2000):
    rng = np.random.default_rng(2)
    for g, d1, d2, e1, e2 in pairs2000[:200]:
        oracle = oracle_matches(d1.source, d2.source, g.correspondences)
        perfect = CorruptedMatcher(precision=1.0, recall=1.0).match(d1.source, d2.source, g.correspondences, rng)
        assert perfect.matches.tobytes() == oracle.matches.tobytes()
        assert perfect.scores.tobytes() == oracle.scores.tobytes()
        nothing = CorruptedMatcher(precision=1.0, recall=0.0).match(d1.source, d2.source, g.correspondences, rng)
        assert nothing.matches.shape == (0, 2) and nothing.scores.shape == (0,)


def test_corrupted_wrong_pairs_prefer_similar_looking_planes(pairs2000):
    rng = np.random.default_rng(3)
    model = CorruptedMatcher(precision=0.3, recall=1.0, similarity_temperature=0.1)
    chosen, available = [], []
    for g, d1, d2, e1, e2 in pairs2000[:500]:
        true = {tuple(t) for t in true_matches(d1.source, d2.source, g.correspondences).tolist()}
        C = e1 @ e2.T
        m = model.match(d1.source, d2.source, g.correspondences, rng, embeddings1=e1, embeddings2=e2)
        wrong = [tuple(p) for p in m.matches.tolist() if tuple(p) not in true]
        chosen += [C[a, b] for a, b in wrong]
        available += [C[a, b] for a in range(len(d1)) for b in range(len(d2)) if (a, b) not in true]
        np.testing.assert_allclose(m.scores, (1 + C[m.matches[:, 0], m.matches[:, 1]]) / 2)
    assert np.mean(chosen) > np.mean(available) + 0.15


@given(seed=seeds, precision=st.floats(0.05, 1.0), recall=st.floats(0.0, 1.0))
@settings(max_examples=25)
def test_corrupted_output_is_valid_and_deterministic(seed, precision, recall):
    g, d1, d2, e1, e2 = observed(seed % 1000)
    model = CorruptedMatcher(precision=precision, recall=recall)
    a = model.match(d1.source, d2.source, g.correspondences, np.random.default_rng(seed), embeddings1=e1, embeddings2=e2)
    b = model.match(d1.source, d2.source, g.correspondences, np.random.default_rng(seed), embeddings1=e1, embeddings2=e2)
    assert a.matches.tobytes() == b.matches.tobytes() and a.scores.tobytes() == b.scores.tobytes()
    assert np.unique(a.matches, axis=0).shape[0] == len(a)
    if len(a):
        assert a.matches[:, 0].max() < len(d1) and a.matches[:, 1].max() < len(d2)
        assert np.all((a.scores >= 0) & (a.scores <= 1))


def test_matchers_with_no_planes():
    empty = np.zeros(0, np.int64)
    rng = np.random.default_rng(0)
    for m in (oracle_matches(empty, np.array([0, 1]), np.array([[0, 1]])),
              CorruptedMatcher().match(empty, empty, np.zeros((0, 2), np.int64), rng)):
        assert m.matches.shape == (0, 2) and m.scores.shape == (0,)
    _, d1, _, e1, _ = observed(0)
    p1 = dataclasses.replace(d1.planes, embeddings=e1)
    p0 = dataclasses.replace(d1.planes.take(np.zeros(0, int)), embeddings=np.zeros((0, 256)))
    m = SinkhornMatcher().match(p0, p1, Pose.identity())
    assert m.matches.shape == (0, 2) and m.scores.shape == (0,)


def _sinkhorn_inputs(g, d1, d2, e1, e2, initial):
    return dataclasses.replace(d1.planes, embeddings=e1), dataclasses.replace(d2.planes, embeddings=e2), initial


def test_sinkhorn_finds_every_true_match_of_clean_observations():
    clean = AppearanceModel(group_share=0.0, view_noise=0.1)
    q = MatchQuality(0, 0, 0)
    for seed in range(40):
        g, d1, d2, e1, e2 = observed(seed, detect=DetectionModel(), appearance=clean, manhattan=True)
        m = SinkhornMatcher().match(*_sinkhorn_inputs(g, d1, d2, e1, e2, g.pose))
        q = q + match_quality(m.matches, true_matches(d1.source, d2.source, g.correspondences))
        assert np.all((m.scores > 0.2) & (m.scores <= 1.0))
    # A plane without a counterpart can still beat the dustbin (score 1) against a parallel plane nearby.
    assert q.recall == 1.0 and q.precision > 0.95


def test_sinkhorn_score_matrix_is_appearance_plus_geometry():
    g, d1, d2, e1, e2 = observed(3)
    p1, p2, pose = _sinkhorn_inputs(g, d1, d2, e1, e2, g.pose)
    S_g = geometric_affinity(p1.normals, p1.offsets, p2.normals, p2.offsets, pose.R, pose.t)
    np.testing.assert_allclose(SinkhornMatcher(embedding_scale=7.0).scores(p1, p2, pose), 7.0 * e1 @ e2.T + S_g, atol=1e-12)
    np.testing.assert_allclose(SinkhornMatcher(use_appearance=False).scores(d1.planes, d2.planes, pose), S_g)
    np.testing.assert_allclose(SinkhornMatcher(use_geometry=False).scores(p1, p2, pose), 16.0 * e1 @ e2.T, atol=1e-12)


def test_sinkhorn_matches_are_mutual_and_its_knobs_move_precision_and_recall():
    init = RegressionInit.preset("mp3d")
    quality = {}
    for noise in (0.5, 2.0):
        q = MatchQuality(0, 0, 0)
        for seed in range(40):
            g, d1, d2, e1, e2 = observed(seed, appearance=AppearanceModel(view_noise=noise), manhattan=True)
            pose = init.sample(g.pose, np.random.default_rng(seed)).pose
            p1, p2, _ = _sinkhorn_inputs(g, d1, d2, e1, e2, pose)
            m = SinkhornMatcher().match(p1, p2, pose)
            assert np.unique(m.matches[:, 0]).size == len(m) and np.unique(m.matches[:, 1]).size == len(m)
            q = q + match_quality(m.matches, true_matches(d1.source, d2.source, g.correspondences))
        quality[noise] = q
    assert quality[0.5].recall > quality[2.0].recall + 0.15  # measured 0.94 against 0.66
    assert quality[0.5].precision > 0.7



def test_sinkhorn_match_many_equals_match_pair_by_pair():
    init = RegressionInit.preset("mp3d")
    matcher = SinkhornMatcher(dustbin=-2.0)
    pairs = []
    for seed in range(12):
        g, d1, d2, e1, e2 = observed(seed, appearance=AppearanceModel(view_noise=2.0), manhattan=True)
        pose = init.sample(g.pose, np.random.default_rng(seed)).pose
        pairs.append(_sinkhorn_inputs(g, d1, d2, e1, e2, pose))
    # A pair with no plane in view 1 sits in the batch too.
    p1 = pairs[0][0]
    pairs.insert(5, (dataclasses.replace(p1.take(np.zeros(0, int)), embeddings=np.zeros((0, 256))), *pairs[0][1:]))
    assert len({len(p[0]) for p in pairs}) > 3   # sizes differ, so the batch is padded
    many = matcher.match_many(pairs)
    assert len(many) == len(pairs) and len(many[5]) == 0
    for p, m in zip(pairs, many):
        alone = matcher.match(*p)
        np.testing.assert_array_equal(m.matches, alone.matches)
        np.testing.assert_allclose(m.scores, alone.scores, rtol=0, atol=1e-12)
    one = matcher.match_many(pairs[1:2])[0]
    alone = matcher.match(*pairs[1])
    assert one.matches.tobytes() == alone.matches.tobytes() and one.scores.tobytes() == alone.scores.tobytes()
    assert matcher.match_many([]) == []

def test_match_quality_by_hand_and_pooled():
    q = match_quality(np.array([[0, 1], [2, 2], [3, 0]]), np.array([[0, 1], [3, 3]]))
    assert (q.true_positives, q.predicted, q.actual) == (1, 3, 2)
    assert q.precision == pytest.approx(1 / 3) and q.recall == pytest.approx(0.5)
    assert q.f_score == pytest.approx(2 * (1 / 3) * 0.5 / (1 / 3 + 0.5))
    all_gt = match_quality(np.array([[0, 1]]), np.array([[0, 1]]), num_true=4)
    assert all_gt.recall == 0.25
    pooled = q + all_gt
    assert (pooled.true_positives, pooled.predicted, pooled.actual) == (2, 4, 6)
    none = match_quality(np.zeros((0, 2), int), np.zeros((0, 2), int))
    assert np.isnan(none.precision) and np.isnan(none.recall) and np.isnan(none.f_score)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="source1"):
        true_matches(np.array([0, 0]), np.array([0]), np.array([[0, 0]]))
    with pytest.raises(ValueError, match="source2"):
        true_matches(np.array([0]), np.array([[0]]), np.array([[0, 0]]))
    with pytest.raises(ValueError, match="gt_correspondences"):
        true_matches(np.array([0]), np.array([0]), np.array([0, 0]))
    with pytest.raises(ValueError, match="gt_correspondences"):
        true_matches(np.array([0]), np.array([0]), np.array([[0, 0], [0, 1]]))
    with pytest.raises(ValueError, match="embeddings"):
        CorruptedMatcher().match(np.array([0]), np.array([0]), np.array([[0, 0]]), rng, embeddings1=np.ones((1, 4)))
    with pytest.raises(ValueError, match="embeddings"):
        CorruptedMatcher().match(np.array([0]), np.array([0]), np.array([[0, 0]]), rng,
                                 embeddings1=np.ones((2, 4)), embeddings2=np.ones((1, 4)))
    with pytest.raises(ValueError, match="rng"):
        CorruptedMatcher().match(np.array([0]), np.array([0]), np.array([[0, 0]]), 7)
    with pytest.raises(ValueError, match="repeated"):
        match_quality(np.array([[0, 1], [0, 1]]), np.array([[0, 1]]))
    with pytest.raises(ValueError, match="num_true"):
        match_quality(np.array([[0, 1]]), np.array([[0, 1], [1, 2]]), num_true=1)
    with pytest.raises(ValueError, match="scores"):
        CandidateMatches(np.array([[0, 1]]), np.array([1.5]))
    with pytest.raises(ValueError, match="scores"):
        CandidateMatches(np.array([[0, 1]]), np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="matches"):
        CandidateMatches(np.array([[0, -1]]), np.array([0.5]))
    _, d1, d2, _, _ = observed(1)
    with pytest.raises(ValueError, match="embeddings"):
        SinkhornMatcher().match(d1.planes, d2.planes, Pose.identity())
    with pytest.raises(ValueError, match="initial"):
        SinkhornMatcher(use_appearance=False).match(d1.planes, d2.planes, Pose.identity((2,)))


@pytest.mark.parametrize("cls, kw, word", [
    (CorruptedMatcher, {"precision": 0.0}, "precision"), (CorruptedMatcher, {"precision": 1.2}, "precision"),
    (CorruptedMatcher, {"recall": -0.1}, "recall"), (CorruptedMatcher, {"similarity_temperature": 0.0}, "similarity_temperature"),
    (SinkhornMatcher, {"threshold": 2.0}, "threshold"), (SinkhornMatcher, {"iters": 0}, "iters"),
    (SinkhornMatcher, {"embedding_scale": -1.0}, "embedding_scale"), (SinkhornMatcher, {"dustbin": float("nan")}, "dustbin"),
    (SinkhornMatcher, {"use_appearance": False, "use_geometry": False}, "use_appearance"),
    (SinkhornMatcher, {"use_geometry": 1}, "use_geometry"),
])
def test_bad_knobs(cls, kw, word):
    with pytest.raises(ValueError, match=word):
        cls(**kw)
