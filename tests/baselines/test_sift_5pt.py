"""sift-5pt: the 5-point solver on exact points, the refiner on box-room pairs, failures, bad input."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

import planegeom as pg
from baselines.sift_5pt import Sift5ptOptions, Sift5ptRefiner, essential_pose
from planegeom.keypoints import FeatureCache
from tests.image_pairs import box_room_pair
from tests.strategies import rng_of, seeds

K = pg.MP3D_K


def _exact_matches(rng, n=80):
    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    t = rng.normal(0, 1.0, 3)
    X1 = np.c_[rng.uniform(-3, 3, (4 * n, 2)), rng.uniform(2, 8, 4 * n)]
    X2 = X1 @ R.T + t
    q1, q2 = X1 @ K.T, X2 @ K.T
    p1, p2 = q1[:, :2] / q1[:, 2:], q2[:, :2] / q2[:, 2:]
    ok = (X2[:, 2] > 0.5) & np.all((p1 >= 0) & (p1 < [640, 480]) & (p2 >= 0) & (p2 < [640, 480]), axis=1)
    return R, t, p1[ok][:n], p2[ok][:n]


@settings(max_examples=20)
@given(seeds)
def test_essential_pose_on_exact_points(seed):
    R, t, p1, p2 = _exact_matches(rng_of(seed))
    if len(p1) < 30 or np.linalg.norm(t) < 0.2:
        return  # too few visible points or almost no baseline: not this test's subject
    est = essential_pose(p1, p2, K)
    assert est is not None
    R_est, t_unit, inliers = est
    assert pg.rotation_error_deg(R_est, R) < 0.05
    assert np.degrees(np.arccos(np.clip(t_unit @ t / np.linalg.norm(t), -1, 1))) < 0.5
    assert inliers.mean() > 0.9


def test_essential_pose_needs_enough_points():
    R, t, p1, p2 = _exact_matches(rng_of(1))
    assert essential_pose(p1[:4], p2[:4], K) is None
    assert essential_pose(p1[:10], p2[:10], K, Sift5ptOptions(min_inliers=15)) is None


@pytest.fixture(scope="module")
def pairs():
    return [box_room_pair(0, init_noise_deg=10.0, init_noise_m=0.5),
            box_room_pair(1, yaw2_deg=-35.0, baseline=(1.0, -0.3, 0.1), init_noise_deg=8.0, init_noise_m=0.4)]


def test_recovers_the_box_room_pose(pairs):
    cache = FeatureCache()
    r = Sift5ptRefiner(cache=cache)
    results = r.refine_batch([p.problem for p in pairs])
    assert cache.misses == 4
    # the second pair's matches lie almost all on one wall, a near-planar scene that the 5-point
    # solver handles poorly (1.8 degrees, direction 6 degrees off here): the reason the paper's planes help
    for pair, res, tol, tol_dir in zip(pairs, results, (0.5, 3.0), (3.0, 10.0)):
        assert res.status == "ok"
        assert pg.rotation_error_deg(res.pose.R, pair.gt.R) < tol
        np.testing.assert_allclose(np.linalg.norm(res.pose.t), np.linalg.norm(pair.problem.initial.t), rtol=1e-12)
        direction = res.pose.t / np.linalg.norm(res.pose.t)
        assert np.degrees(np.arccos(direction @ pair.gt.t / np.linalg.norm(pair.gt.t))) < tol_dir
    again = r.refine(pairs[0].problem)
    assert again.pose.R.tobytes() == results[0].pose.R.tobytes()  # deterministic


def test_featureless_images_fail_to_the_identity():
    p = box_room_pair(0, plain=(0, 1, 2, 3, 4, 5)).problem
    res = Sift5ptRefiner().refine(p)
    assert res.status == "failed"
    np.testing.assert_array_equal(res.pose.R, np.eye(3))
    np.testing.assert_array_equal(res.pose.t, p.initial.t)


def test_does_not_need_planes_or_masks(pairs):
    p = pairs[0].problem
    bare = dataclasses.replace(p, planes1=pg.PlaneSet(np.zeros((0, 3)), np.zeros(0)),
                               planes2=pg.PlaneSet(np.zeros((0, 3)), np.zeros(0)), matches=np.zeros((0, 2), np.int64))
    assert Sift5ptRefiner().refine(bare).status == "ok"


def test_missing_images(pairs):
    p = pairs[0].problem
    with pytest.raises(ValueError, match="image1"):
        Sift5ptRefiner().refine(dataclasses.replace(p, image1=None))
    with pytest.raises(ValueError, match="image2"):
        Sift5ptRefiner().refine(dataclasses.replace(p, image2=None))


@pytest.mark.parametrize("kw", [dict(ratio=0.0), dict(ratio=2.0), dict(ransac_threshold_px=-1.0),
                                dict(ransac_confidence=1.0), dict(ransac_max_iters=0), dict(min_inliers=4),
                                dict(sift="sift")])
def test_bad_options(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        Sift5ptOptions(**kw)


def test_bad_cache_and_points():
    with pytest.raises(ValueError, match="cache"):
        Sift5ptRefiner(cache=object())
    with pytest.raises(ValueError, match="points1, points2"):
        essential_pose(np.zeros((10, 2)), np.zeros((9, 2)), K)
    with pytest.raises(ValueError, match="points1"):
        essential_pose(np.full((10, 2), np.nan), np.zeros((10, 2)), K)
