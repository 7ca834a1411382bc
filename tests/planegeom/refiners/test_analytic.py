"""The core's analytic and numerical refiners through the registry: exact recovery, small M, degenerate normals."""

import numpy as np
import pytest

import planegeom as pg
import planegeom.synth
from planegeom import refiners
from planegeom.camera import MP3D_UP_AXIS
from planegeom.solvers.upright import nearest_rotation_about_axis
from tests.strategies import exact_correspondences, rng_of

UPRIGHT = ["closed-form-upright", "oneplane-avg-upright", "oneplane-maxscore-upright", "oneplane-mincost-upright",
           "oneplane-soft-upright"]
ALL = ["closed-form", "initial", "nume-ref-2", "oneplane-avg", "oneplane-maxscore", "oneplane-mincost", "oneplane-soft",
       "ransac-2pl", "ransac-3pl"] + UPRIGHT


def _problem(n1, d1, n2, d2, R0, t0):
    M = len(d1)
    return pg.PairProblem(pg.PlaneSet(n1, d1), pg.PlaneSet(n2, d2), np.stack([np.arange(M)] * 2, axis=1),
                          pg.Pose(R0, t0))


def _perturbed(rng, R, t, deg=8.0, metres=0.4):
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(deg) * axis).as_matrix() @ R, t + rng.normal(0, metres, 3)


@pytest.mark.parametrize("name", ["closed-form", "ransac-3pl", "ransac-2pl"])
def test_exact_data_recovers_ground_truth(name):
    rng = rng_of(10)
    probs, truth = [], []
    for _ in range(5):
        R, t, n1, d1, n2, d2 = exact_correspondences(rng, 6)
        probs.append(_problem(n1, d1, n2, d2, *_perturbed(rng, R, t)))
        truth.append((R, t))
    for res, (R, t) in zip(refiners.get(name).refine_batch(probs), truth):
        assert pg.rotation_error_deg(res.pose.R, R) < 1e-6
        assert pg.translation_error_m(res.pose.t, t) < 1e-6


def test_ransac_rejects_wrong_matches():
    rng = rng_of(11)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 10)
    wrong = np.array([1, 4, 7, 8])
    n2[wrong] = np.roll(n2[wrong], 1, axis=0)
    d2[wrong] = np.roll(d2[wrong], 1) + 1.0
    res = refiners.get("ransac-3pl").refine(_problem(n1, d1, n2, d2, *_perturbed(rng, R, t)))
    assert pg.rotation_error_deg(res.pose.R, R) < 1e-6
    expected = np.ones(10, bool)
    expected[wrong] = False
    np.testing.assert_array_equal(res.inliers, expected)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("M", [0, 1, 2])
def test_small_sets_keep_a_proper_pose(name, M):
    rng = rng_of(12 + M)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
    R0, t0 = _perturbed(rng, R, t)
    res = refiners.get(name).refine(_problem(n1, d1, n2, d2, R0, t0))
    assert np.all(np.isfinite(res.pose.R)) and np.all(np.isfinite(res.pose.t))
    np.testing.assert_allclose(res.pose.R.T @ res.pose.R, np.eye(3), atol=1e-9)
    if M == 0:
        # upright refiners keep the initial rotation's projection onto the yaws about their axis
        expected = nearest_rotation_about_axis(R0, MP3D_UP_AXIS) if name in UPRIGHT else R0
        np.testing.assert_allclose(res.pose.R, expected, atol=1e-12)
        np.testing.assert_allclose(res.pose.t, t0, atol=1e-12)
        assert res.status in ("ok", "no-matches")
    cr, ct = pg.plane_costs(res.pose.R[None], res.pose.t[None], n1, d1, n2, d2)
    if M == 1 and (name == "closed-form" or name.startswith("oneplane")) and name not in UPRIGHT:
        # one exact correspondence: its plane is matched exactly (the official m = 1 rule for one-plane)
        assert cr[0, 0] < 1e-9 and ct[0, 0] < 1e-9
    if M == 2 and name == "closed-form":
        assert np.all(cr < 1e-9)  # two non-parallel normals fix the rotation
    if name.startswith("ransac") and M < 3:
        # no minimal set of three: the initial pose, refitted on its inliers when it has any
        if res.inliers.any():
            assert np.all(cr[0, res.inliers] < 1e-9)
        else:
            np.testing.assert_allclose(res.pose.R, R0, atol=1e-12)


@pytest.mark.parametrize("name", ALL)
def test_parallel_normals_keep_initial_along_free_directions(name):
    """All normals parallel: rotation about the normal and translation across it stay at the initial pose."""
    rng = rng_of(20)
    R, t, _, _, _, _ = exact_correspondences(rng, 1)
    n = np.array([0.0, 0.0, 1.0])
    n1 = np.tile(n, (4, 1))
    d1 = np.array([1.0, 2.0, 3.0, 4.0])
    n2 = np.tile(R @ n, (4, 1))
    d2 = d1 + n2 @ t
    ok = d2 > 0.2
    prob = _problem(n1[ok], d1[ok], n2[ok], d2[ok], R, t + np.cross(R @ n, [1.0, 0.0, 0.0]) * 0.3)
    res = refiners.get(name).refine(prob)
    np.testing.assert_allclose(res.pose.R.T @ res.pose.R, np.eye(3), atol=1e-9)
    # the component of t along the normal is observable, the rest comes from the initial pose
    if name in ("closed-form", "ransac-3pl", "ransac-2pl"):
        np.testing.assert_allclose(res.pose.t, prob.initial.t, atol=1e-9)


def test_one_plane_refiners_return_hypotheses_and_scores():
    P = pg.synth.random_pairs(4, pg.synth.RandomPairsConfig(num_planes=5), seed=5)
    for name in ("oneplane-avg", "oneplane-soft", "oneplane-maxscore", "oneplane-mincost"):
        for res, prob in zip(refiners.get(name).refine_batch(P.problems()), P.problems()):
            assert res.hypotheses.shape == (6,)
            np.testing.assert_allclose(res.hypotheses.R[0], prob.initial.R)
            np.testing.assert_allclose(res.scores[0].sum(), 1.0)


def test_batch_with_mixed_match_counts_equals_one_by_one():
    P = pg.synth.random_pairs(4, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=0.3, normal_noise_deg=2), seed=6)
    probs = P.problems()
    probs[2] = pg.PairProblem(probs[2].planes1, probs[2].planes2, probs[2].matches[:3], probs[2].initial)
    for name in ALL:
        r = refiners.get(name)
        batch = r.refine_batch(probs)
        for b, prob in enumerate(probs):
            one = r.refine(prob)
            np.testing.assert_allclose(batch[b].pose.R, one.pose.R, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(batch[b].pose.t, one.pose.t, atol=1e-12, err_msg=name)


def test_refiners_improve_noisy_rotations():
    P = pg.synth.random_pairs(200, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=3,
                                                  offset_noise_m=0.05, init_rot_noise_deg=15), seed=7)
    base = np.median(pg.rotation_error_deg(P.R0, P.R_gt))
    for name in ("ransac-3pl", "ransac-2pl", "oneplane-maxscore", "oneplane-mincost", "oneplane-soft"):
        R = np.stack([r.pose.R for r in refiners.get(name).refine_batch(P.problems())])
        assert np.median(pg.rotation_error_deg(R, P.R_gt)) < 0.6 * base, name


def _upright_problems(n, seed, *, outliers=0.0, noise_deg=0.0):
    from planegeom.solvers.upright import rotation_about_axis

    rng = rng_of(seed)
    axis = np.array(MP3D_UP_AXIS)
    P = pg.synth.random_pairs(n, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=outliers, normal_noise_deg=noise_deg,
                                                init_rot_noise_deg=12, max_rotation_deg=0.0), seed=seed)
    out, gts = [], []
    for prob, t_gt in zip(P.problems(), P.t_gt):
        R_gt = rotation_about_axis(axis, rng.uniform(-np.pi, np.pi))
        # Re-express the pair with an upright ground truth: view-2 planes warped by (R_gt, t_gt).
        n1, d1 = prob.planes1.normals, prob.planes1.offsets
        n2, d2 = pg.warp_planes(n1, d1, R_gt, t_gt)
        keep = d2 > 0.1
        R0, t0 = _perturbed(rng, R_gt, t_gt, deg=12.0, metres=0.3)
        out.append(_problem(n1[keep], d1[keep], n2[keep], d2[keep], R0, t0))
        gts.append(R_gt)
    return out, np.stack(gts)


@pytest.mark.parametrize("name", UPRIGHT)
def test_upright_refiners_recover_the_yaw_and_stay_upright(name):
    probs, R_gt = _upright_problems(20, 30)
    R = np.stack([r.pose.R for r in refiners.get(name).refine_batch(probs)])
    np.testing.assert_allclose(R @ np.array(MP3D_UP_AXIS), np.broadcast_to(MP3D_UP_AXIS, (20, 3)), atol=1e-9)
    err = pg.rotation_error_deg(R, R_gt)
    # Avg and Soft fuse the (wrong) initial yaw with the exact hypotheses; the others pick exact ones.
    assert np.median(err) < (3.0 if name in ("oneplane-avg-upright", "oneplane-soft-upright") else 1e-6), name


def test_upright_prior_beats_the_free_rotation_on_noisy_upright_data():
    probs, R_gt = _upright_problems(200, 31, noise_deg=4.0)
    free = np.stack([r.pose.R for r in refiners.get("closed-form").refine_batch(probs)])
    up = np.stack([r.pose.R for r in refiners.get("closed-form-upright").refine_batch(probs)])
    assert np.median(pg.rotation_error_deg(up, R_gt)) < 0.8 * np.median(pg.rotation_error_deg(free, R_gt))
