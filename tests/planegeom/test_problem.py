"""PairProblem, RefineResult and padding of problems."""

import numpy as np
import pytest

from planegeom import MP3D_K, PairProblem, PlaneSet, Pose, pad_problems
from planegeom.synth import RandomPairsConfig
from planegeom.synth import random_pairs
from tests.strategies import offsets, rng_of, unit_vectors


def _planes(rng, m):
    return PlaneSet(unit_vectors(rng, (m,)), offsets(rng, (m,)))


def test_correspondences_follow_match_order():
    rng = rng_of(0)
    p1, p2 = _planes(rng, 4), _planes(rng, 5)
    matches = np.array([[3, 0], [1, 4]])
    prob = PairProblem(p1, p2, matches, Pose.identity())
    n1, d1, n2, d2 = prob.correspondences()
    np.testing.assert_array_equal(n1, p1.normals[[3, 1]])
    np.testing.assert_array_equal(d2, p2.offsets[[0, 4]])
    assert prob.num_matches == 2
    np.testing.assert_array_equal(prob.K, MP3D_K)


def test_no_matches_is_allowed():
    rng = rng_of(1)
    prob = PairProblem(_planes(rng, 2), _planes(rng, 3), np.zeros((0, 2), int), Pose.identity())
    assert prob.num_matches == 0 and prob.correspondences()[0].shape == (0, 3)
    prob = PairProblem(_planes(rng, 2), _planes(rng, 3), [], Pose.identity())
    assert prob.matches.shape == (0, 2)


def test_pad_problems_marks_padding():
    P = random_pairs(3, RandomPairsConfig(num_planes=4), seed=2)
    probs = P.problems()
    probs[1] = PairProblem(probs[1].planes1, probs[1].planes2, probs[1].matches[:2], probs[1].initial)
    R0, t0, n1, d1, n2, d2, valid = pad_problems(probs)
    assert n1.shape == (3, 4, 3) and valid.sum(axis=1).tolist() == [4, 2, 4]
    np.testing.assert_array_equal(n1[0], P.n1[0])
    np.testing.assert_array_equal(n1[1, 2:], [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(R0, P.R0)


@pytest.mark.parametrize("field, value, match", [
    ("matches", np.array([[0, 5]]), "matches"),
    ("matches", np.array([[-1, 0]]), "matches"),
    ("matches", np.array([[0.0, 1.0]]), "matches"),
    ("matches", np.array([0, 1, 2]), "matches"),
    ("K", np.eye(2), "K"),
    ("K", np.array([[500.0, 0, 320], [0, 500, 240], [0, 1, 1]]), "K"),
    ("K", np.array([[np.nan, 0, 320], [0, 500, 240], [0, 0, 1]]), "K"),
    ("image1", np.zeros((4, 4, 3), np.float32), "image1"),
    ("image2", np.zeros((4, 4, 4), np.uint8), "image2"),
    ("match_scores", np.array([0.5, 2.0]), "match_scores"),
    ("match_scores", np.array([0.5]), "match_scores"),
    ("initial", np.eye(4), "initial"),
    ("planes1", np.zeros((2, 3)), "planes1"),
])
def test_bad_input(field, value, match):
    rng = rng_of(3)
    kw = dict(planes1=_planes(rng, 3), planes2=_planes(rng, 3), matches=np.array([[0, 1], [2, 2]]),
              initial=Pose.identity())
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        PairProblem(**kw)


def test_pad_problems_rejects_other_objects():
    with pytest.raises(ValueError, match="problems"):
        pad_problems([object()])
