"""The posterior refiners (plane-map, plane-map-upright) through the registry."""

import numpy as np
import pytest

import planegeom as pg
import planegeom.synth
from planegeom import refiners, validate
from planegeom.camera import MP3D_UP_AXIS
from tests.strategies import exact_correspondences, rng_of

NAMES = ["plane-map", "plane-map-upright"]


def _problems(seed, n=12):
    P = pg.synth.random_pairs(n, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=0.3, normal_noise_deg=4,
                                                          offset_noise_m=0.08), seed=seed)
    probs = P.problems()
    # other correspondence counts in the same batch: none, one, two, and all of them
    for b, m in ((0, 0), (1, 1), (2, 2), (3, 4)):
        probs[b] = pg.PairProblem(probs[b].planes1, probs[b].planes2, probs[b].matches[:m], probs[b].initial)
    return probs, P


@pytest.mark.parametrize("name", NAMES)
def test_registered_with_options(name):
    assert name in refiners.names()
    r = refiners.get(name, outlier_prior=0.2)
    assert r.options.outlier_prior == 0.2
    assert (r.options.upright_axis is None) == (name == "plane-map")
    with pytest.raises(ValueError, match="outlier_prior"):
        refiners.get(name, outlier_prior=2.0)
    with pytest.raises(ValueError, match="options"):
        refiners.get(name, huber_delta_m=0.1)


@pytest.mark.parametrize("name", NAMES)
def test_refine_batch_is_refine_per_problem_byte_for_byte(name):
    probs, _ = _problems(1)
    r = refiners.get(name)
    batch = r.refine_batch(probs)
    for p, res in zip(probs, batch):
        one = r.refine(p)
        assert np.array_equal(one.pose.R, res.pose.R) and np.array_equal(one.pose.t, res.pose.t)
        np.testing.assert_array_equal(one.inliers, res.inliers)
        assert one.status == res.status
    # and in another order, with the problems repeated
    again = r.refine_batch(probs[::-1] + probs[:3])
    for p_res, res in zip(again, batch[::-1] + batch[:3]):
        assert np.array_equal(p_res.pose.R, res.pose.R) and np.array_equal(p_res.pose.t, res.pose.t)


@pytest.mark.parametrize("name", NAMES)
def test_results_are_proper_poses_with_statuses(name):
    probs, _ = _problems(2)
    for p, res in zip(probs, refiners.get(name).refine_batch(probs)):
        validate.rotations(res.pose.R, "R")
        assert np.all(np.isfinite(res.pose.t))
        assert res.inliers.shape == (p.num_matches,)
        assert res.status == ("no-matches" if p.num_matches == 0 else "ok")
        if name == "plane-map-upright":
            np.testing.assert_allclose(res.pose.R @ np.array(MP3D_UP_AXIS), MP3D_UP_AXIS, atol=1e-9)
    assert refiners.get(name).refine_batch([]) == []


def test_no_matches_keep_the_initial_pose():
    probs, _ = _problems(3)
    res = refiners.get("plane-map").refine(probs[0])
    np.testing.assert_array_equal(res.pose.R, probs[0].initial.R)
    np.testing.assert_array_equal(res.pose.t, probs[0].initial.t)


def test_exact_problems_are_solved():
    rng = rng_of(4)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 7)
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_rotvec([0.1, -0.2, 0.15]).as_matrix() @ R
    prob = pg.PairProblem(pg.PlaneSet(n1, d1), pg.PlaneSet(n2, d2), np.stack([np.arange(7)] * 2, axis=1),
                          pg.Pose(R0, t + 0.5))
    res = refiners.get("plane-map").refine(prob)
    assert pg.rotation_error_deg(res.pose.R, R) < 1e-5 and pg.translation_error_m(res.pose.t, t) < 1e-5
    assert res.inliers.all()


def test_beats_the_initial_pose_on_noisy_random_pairs():
    P = pg.synth.random_pairs(200, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=3,
                                                            offset_noise_m=0.05, init_rot_noise_deg=15), seed=7)
    res = refiners.get("plane-map").refine_batch(P.problems())
    R = np.stack([r.pose.R for r in res])
    t = np.stack([r.pose.t for r in res])
    assert np.median(pg.rotation_error_deg(R, P.R_gt)) < 0.5 * np.median(pg.rotation_error_deg(P.R0, P.R_gt))
    assert np.median(pg.translation_error_m(t, P.t_gt)) < 0.5 * np.median(pg.translation_error_m(P.t0, P.t_gt))
