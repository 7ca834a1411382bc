"""The pixel-based refiners homo-ref and nume-ref-1 on exact box-room image pairs."""

import dataclasses

import numpy as np
import pytest

import planegeom as pg
from planegeom import refiners
from planegeom.keypoints import FeatureCache, PlaneMatchOptions
from planegeom.nume_ref_1 import NumeRef1Options
from planegeom.nume_ref_2 import NumeRef2Options
from planegeom.refiners.image import HomoRefOptions, HomoRefRefiner, NumeRef1Refiner, NumeRef1RefinerOptions
from tests.image_pairs import box_room_pair

CACHE = FeatureCache()  # shared by the tests of this module: each image is detected once


@pytest.fixture(scope="module")
def rooms():
    return [box_room_pair(0, init_noise_deg=10.0, init_noise_m=0.5),
            box_room_pair(1, yaw2_deg=-35.0, baseline=(1.0, -0.3, 0.1), init_noise_deg=8.0, init_noise_m=0.4)]


def _get(name, **options):
    r = refiners.get(name, **options)
    r.cache = CACHE
    return r


def _errors(result, pair):
    return float(pg.rotation_error_deg(result.pose.R, pair.gt.R)), float(pg.translation_error_m(result.pose.t, pair.gt.t))


def _proper(result):
    R, t = result.pose.R, result.pose.t
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) > 0


def test_registered():
    assert {"homo-ref", "nume-ref-1"} <= set(refiners.names())
    assert isinstance(refiners.get("homo-ref"), HomoRefRefiner)
    assert isinstance(refiners.get("nume-ref-1"), NumeRef1Refiner)
    assert {"images", "masks"} <= refiners.get("homo-ref").requires and {"images", "masks"} <= refiners.get("nume-ref-1").requires


@pytest.mark.parametrize("index", [0, 1])
def test_homo_ref_recovers_ground_truth(rooms, index):
    pair = rooms[index]
    res = _get("homo-ref", scale="offset").refine(pair.problem)
    rot, trans = _errors(res, pair)
    assert res.status == "ok" and rot < 0.5 and trans < 0.02
    assert len(res.hypotheses) == pair.problem.num_matches
    # the paper's protocol: the direction from the homography, the length of the initial translation
    paper = _get("homo-ref").refine(pair.problem)
    assert _errors(paper, pair)[0] < 0.5
    np.testing.assert_allclose(np.linalg.norm(paper.pose.t), np.linalg.norm(pair.problem.initial.t), rtol=1e-12)
    direction = paper.pose.t / np.linalg.norm(paper.pose.t)
    assert np.degrees(np.arccos(direction @ pair.gt.t / np.linalg.norm(pair.gt.t))) < 2.0


@pytest.mark.parametrize("index", [0, 1])
def test_nume_ref_1_recovers_ground_truth(rooms, index):
    pair = rooms[index]
    res = _get("nume-ref-1").refine(pair.problem)
    rot, trans = _errors(res, pair)
    assert res.status == "ok" and res.iterations > 0
    assert rot < 0.5 and trans < 0.05
    free = _get("nume-ref-1", solver=NumeRef1Options(rot_prior_weight=0.0)).refine(pair.problem)
    rot_free, trans_free = _errors(free, pair)
    assert rot_free < 0.1 and trans_free < 0.01


def test_nume_ref_1_improves_on_nume_ref_2(rooms):
    # exact planes, so both recover the pose; the keypoints shrink the rotation prior's pull
    for pair in rooms:
        one = _errors(_get("nume-ref-1").refine(pair.problem), pair)[0]
        two = _errors(refiners.get("nume-ref-2").refine(pair.problem), pair)[0]
        assert one < two


def test_featureless_walls_fall_back(rooms):
    pair = box_room_pair(0, plain=(0, 1, 2, 3, 4, 5), init_noise_deg=10.0, init_noise_m=0.5)
    p = pair.problem
    homo = _get("homo-ref").refine(p)
    assert homo.status == "no-homography" and homo.hypotheses is None
    np.testing.assert_array_equal(homo.pose.R, p.initial.R)
    np.testing.assert_array_equal(homo.pose.t, p.initial.t)
    one = _get("nume-ref-1").refine(p)
    # without keypoints, Nume-Ref-I is Nume-Ref-II with the same plane and prior settings
    plain = NumeRef2Options()
    two = refiners.get("nume-ref-2", huber_delta_m=plain.huber_delta_m, rot_prior_weight=plain.rot_prior_weight).refine(p)
    assert one.status == "no-keypoints"
    np.testing.assert_allclose(one.pose.R, two.pose.R, atol=1e-9)
    np.testing.assert_allclose(one.pose.t, two.pose.t, atol=1e-9)


def test_some_featureless_walls_use_the_rest():
    pair = box_room_pair(0, plain=(1,), init_noise_deg=10.0, init_noise_m=0.5)  # the wall x = 2.5, seen by both
    p = pair.problem
    homo = _get("homo-ref", scale="offset").refine(p)
    assert homo.status == "ok" and len(homo.hypotheses) < p.num_matches
    assert _errors(homo, pair)[0] < 0.5
    one = _get("nume-ref-1").refine(p)
    assert one.status == "ok" and _errors(one, pair)[0] < 0.5


@pytest.mark.parametrize("name", ["homo-ref", "nume-ref-1"])
@pytest.mark.parametrize("M", [0, 1, 2])
def test_few_correspondences(rooms, name, M):
    pair = rooms[0]
    p = dataclasses.replace(pair.problem, matches=pair.problem.matches[:M])
    res = _get(name).refine(p)
    _proper(res)
    if M == 0:
        assert res.status == "no-matches"
        np.testing.assert_array_equal(res.pose.R, p.initial.R)
        np.testing.assert_array_equal(res.pose.t, p.initial.t)
    else:
        assert res.status == "ok"
        assert _errors(res, pair)[0] < 1.0


@pytest.mark.parametrize("name", ["homo-ref", "nume-ref-1"])
def test_parallel_normals(rooms, name):
    # the same plane pair twice: every normal is parallel
    pair = rooms[0]
    p = dataclasses.replace(pair.problem, matches=np.repeat(pair.problem.matches[:1], 2, axis=0))
    res = _get(name).refine(p)
    _proper(res)
    assert res.status == "ok" and _errors(res, pair)[0] < 1.0


def test_wrong_correspondences_are_survived(rooms):
    pair = rooms[0]
    m = pair.problem.matches
    wrong = np.vstack([m, [[m[0, 0], m[1, 1]], [m[1, 0], m[2, 1]]]])  # two wrong pairs added
    p = dataclasses.replace(pair.problem, matches=wrong)
    homo = _get("homo-ref", scale="offset").refine(p)
    assert len(homo.hypotheses) == len(m)  # the wrong pairs' keypoints do not support a homography
    assert _errors(homo, pair)[0] < 0.5
    assert _errors(_get("nume-ref-1").refine(p), pair)[0] < 1.0


@pytest.mark.parametrize("name", ["homo-ref", "nume-ref-1"])
def test_missing_pixels_are_errors(rooms, name):
    p = rooms[0].problem
    r = _get(name)
    with pytest.raises(ValueError, match="image1"):
        r.refine(dataclasses.replace(p, image1=None))
    with pytest.raises(ValueError, match="image2"):
        r.refine(dataclasses.replace(p, image2=None))
    with pytest.raises(ValueError, match="planes1.masks"):
        r.refine(dataclasses.replace(p, planes1=pg.PlaneSet(p.planes1.normals, p.planes1.offsets)))
    with pytest.raises(ValueError, match="image1"):  # even without correspondences
        r.refine(dataclasses.replace(p, image1=None, matches=np.zeros((0, 2), np.int64)))


@pytest.mark.parametrize("name", ["homo-ref", "nume-ref-1"])
def test_batch_equals_single_and_reuses_features(rooms, name):
    cache = FeatureCache()
    r = refiners.get(name)
    r.cache = cache
    problems = [pair.problem for pair in rooms]
    batch = r.refine_batch(problems)
    assert cache.misses == 4
    for p, b in zip(problems, batch):
        one = r.refine(p)
        assert one.pose.R.tobytes() == b.pose.R.tobytes() and one.pose.t.tobytes() == b.pose.t.tobytes()
    assert cache.misses == 4 and cache.hits >= 4
    fresh = type(r)(r.options).refine(problems[0])  # without a cache: its own per batch, same answer
    assert fresh.pose.R.tobytes() == batch[0].pose.R.tobytes()


def test_options_are_checked():
    with pytest.raises(ValueError, match="scale"):
        refiners.get("homo-ref", scale="metric")
    with pytest.raises(ValueError, match="keypoints"):
        HomoRefOptions(keypoints=NumeRef1Options())
    with pytest.raises(ValueError, match="solver"):
        NumeRef1RefinerOptions(solver=PlaneMatchOptions())
    with pytest.raises(ValueError, match="max_keypoints_per_plane"):
        NumeRef1RefinerOptions(max_keypoints_per_plane=-1)
    with pytest.raises(ValueError, match="options"):
        refiners.get("nume-ref-1", pixel_weight=1.0)  # a solver option, passed through solver=
    with pytest.raises(ValueError, match="cache"):
        HomoRefRefiner(cache={})


def test_keypoint_cap_bounds_the_pixel_term(rooms):
    p = rooms[0].problem
    capped = _get("nume-ref-1", max_keypoints_per_plane=20).refine(p)
    assert capped.status == "ok" and _errors(capped, rooms[0])[0] < 0.5
