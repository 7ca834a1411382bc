"""Tests of planegeom.synth.observe.detection: misses, spurious planes, plane noise, masks, presets."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planegeom import PlaneSet
from planegeom.synth.observe import DETECTION_PRESETS, DetectionModel, Detections, perturb_normals, perturb_offsets
from tests.planegeom.synth.observe._gt import gt_pair
from tests.strategies import seeds

NOISY = DetectionModel(miss_rate=0.3, spurious_rate=2.0, offset_noise_m=0.1, normal_noise_deg=5.0)


def _gt_views(n_pairs, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return [gt_pair(rng, **kw).planes1 for _ in range(n_pairs)]


@pytest.fixture(scope="module")
def views2000():
    return _gt_views(2000)


def _angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _assert_same(a: Detections, b: Detections):
    for name in ("normals", "offsets", "masks"):
        x, y = getattr(a.planes, name), getattr(b.planes, name)
        assert (x is None) == (y is None)
        if x is not None:
            assert x.tobytes() == y.tobytes(), name
    assert a.source.tobytes() == b.source.tobytes() and a.parent.tobytes() == b.parent.tobytes()


def test_same_generator_state_gives_same_bytes_and_another_differs():
    planes = _gt_views(1, mask_shape=(24, 32))[0]
    a = NOISY.detect(planes, np.random.default_rng(5))
    b = NOISY.detect(planes, np.random.default_rng(5))
    c = NOISY.detect(planes, np.random.default_rng(6))
    _assert_same(a, b)
    assert a.planes.normals.shape != c.planes.normals.shape or not np.array_equal(a.planes.normals, c.planes.normals)


def test_no_miss_no_spurious_no_noise_is_exact():
    planes = _gt_views(1, mask_shape=(24, 32))[0]
    det = DetectionModel().detect(planes, np.random.default_rng(0))
    assert sorted(det.source.tolist()) == list(range(len(planes)))
    np.testing.assert_array_equal(det.parent, det.source)
    assert det.planes.normals.tobytes() == planes.normals[det.source].tobytes()
    assert det.planes.offsets.tobytes() == planes.offsets[det.source].tobytes()
    assert det.planes.masks.tobytes() == planes.masks[det.source].tobytes()
    ordered = DetectionModel(shuffle=False).detect(planes, np.random.default_rng(0))
    np.testing.assert_array_equal(ordered.source, np.arange(len(planes)))


def test_miss_rate_one_drops_every_plane():
    planes = _gt_views(1)[0]
    det = DetectionModel(miss_rate=1.0, spurious_rate=3.0).detect(planes, np.random.default_rng(1))
    assert np.all(det.source == -1)


def test_miss_and_spurious_rates_on_2000_views(views2000):
    views = views2000
    model = DetectionModel(miss_rate=0.3, spurious_rate=2.0, spurious_random_fraction=0.4)
    rng = np.random.default_rng(2)
    kept = total = spurious = random = 0
    for planes in views:
        det = model.detect(planes, rng)
        kept += int(np.sum(det.source >= 0))
        total += len(planes)
        spurious += int(np.sum(det.spurious))
        random += int(np.sum(det.parent < 0))
    assert abs(kept / total - 0.7) < 0.015
    assert abs(spurious / len(views) - 2.0) < 0.1
    assert abs(random / spurious - 0.4) < 0.03


@pytest.mark.parametrize("convention, mean_factor", [("per-axis", np.sqrt(np.pi / 2)), ("mean-angle", 1.0)])
def test_normal_noise_convention_on_2000_views(views2000, convention, mean_factor):
    views = views2000
    model = DetectionModel(normal_noise_deg=10.0, normal_noise_convention=convention)
    rng = np.random.default_rng(3)
    angles = []
    for planes in views:
        det = model.detect(planes, rng)
        angles.append(_angles_deg(det.planes.normals, planes.normals[det.source]))
    angles = np.concatenate(angles)
    assert abs(angles.mean() / (10.0 * mean_factor) - 1.0) < 0.03
    # Rayleigh: the median is sqrt(2 ln 2) times the per-axis scale.
    scale = 10.0 * mean_factor / np.sqrt(np.pi / 2)
    assert abs(np.median(angles) / (scale * np.sqrt(2 * np.log(2))) - 1.0) < 0.04


def test_perturbed_normal_turns_about_an_axis_orthogonal_to_it():
    rng = np.random.default_rng(4)
    n = rng.standard_normal((2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = perturb_normals(n, 8.0, rng)
    # Per tangent axis the displacement has std sigma: project on a fixed tangent basis of each n.
    e = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(n, e)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    angle = np.arccos(np.clip(np.sum(out * n, axis=1), -1, 1))
    direction = out - np.sum(out * n, axis=1, keepdims=True) * n
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    tangent = angle[:, None] * direction
    for basis in (u, v):
        assert abs(np.degrees(np.std(np.sum(tangent * basis, axis=1))) / 8.0 - 1.0) < 0.05
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)


@given(seed=seeds, sigma=st.floats(0.0, 60.0))
@settings(max_examples=30)
def test_perturbed_normals_stay_unit_and_zero_noise_is_exact(seed, sigma):
    rng = np.random.default_rng(seed)
    n = rng.standard_normal((7, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = perturb_normals(n, sigma, rng)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    assert perturb_normals(n, 0.0, rng).tobytes() == n.tobytes()


def test_offset_noise_std_and_positivity(views2000):
    views = views2000
    rng = np.random.default_rng(5)
    model = DetectionModel(offset_noise_m=0.2)
    diffs = []
    for planes in views:
        det = model.detect(planes, rng)
        diffs.append(det.planes.offsets - planes.offsets[det.source])
    diffs = np.concatenate(diffs)  # GT offsets are >= 1 m, so the 0.05 m floor never binds here
    assert abs(diffs.std() / 0.2 - 1.0) < 0.03 and abs(diffs.mean()) < 0.01
    near = PlaneSet(np.tile([0.0, 0.0, 1.0], (500, 1)), np.full(500, 0.1))
    det = DetectionModel(offset_noise_m=0.3, min_offset_m=0.05).detect(near, rng)
    assert det.planes.offsets.min() == 0.05 and np.all(det.planes.offsets > 0)


def test_masks_of_true_fragment_and_random_detections():
    rng = np.random.default_rng(6)
    model = DetectionModel(miss_rate=0.2, spurious_rate=4.0, spurious_random_fraction=0.5)
    seen_fragment = seen_random = False
    for planes in _gt_views(40, seed=7, mask_shape=(24, 32)):
        det = model.detect(planes, rng)
        masks = det.planes.masks
        assert masks.shape == (len(det), 24, 32) and masks.dtype == np.bool_
        for k in range(len(det)):
            if det.source[k] >= 0:
                np.testing.assert_array_equal(masks[k], planes.masks[det.source[k]])
            elif det.parent[k] >= 0:
                seen_fragment = True
                parent = planes.masks[det.parent[k]]
                assert not np.any(masks[k] & ~parent)
                assert masks[k].any() == parent.any()
            else:
                seen_random = True
                ys, xs = np.nonzero(masks[k])
                assert ys.size == (ys.max() - ys.min() + 1) * (xs.max() - xs.min() + 1)  # a full rectangle
    assert seen_fragment and seen_random


def test_fragment_parameters_follow_the_parent():
    rng = np.random.default_rng(8)
    model = DetectionModel(spurious_rate=3.0, spurious_random_fraction=0.0, fragment_normal_noise_deg=4.0,
                           fragment_offset_noise_m=0.05)
    angles, doff = [], []
    for planes in _gt_views(300, seed=9):
        det = model.detect(planes, rng)
        frag = det.spurious
        angles.append(_angles_deg(det.planes.normals[frag], planes.normals[det.parent[frag]]))
        doff.append(det.planes.offsets[frag] - planes.offsets[det.parent[frag]])
    assert abs(np.concatenate(angles).mean() / (4.0 * np.sqrt(np.pi / 2)) - 1.0) < 0.06
    assert abs(np.concatenate(doff).std() / 0.05 - 1.0) < 0.06


def test_zero_planes():
    empty = PlaneSet(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 8, 10), bool))
    det = NOISY.detect(empty, np.random.default_rng(0))
    assert det.planes.normals.shape[1:] == (3,) and det.planes.masks.shape[1:] == (8, 10)
    assert np.all(det.source == -1) and np.all(det.parent == -1)  # only random planes without GT planes
    none = DetectionModel().detect(PlaneSet(np.zeros((0, 3)), np.zeros(0)), np.random.default_rng(0))
    assert none.planes.normals.shape == (0, 3) and none.source.shape == (0,) and none.planes.masks is None


def test_random_planes_face_the_camera_within_the_offset_range():
    planes = PlaneSet(np.zeros((0, 3)), np.zeros(0))
    det = DetectionModel(spurious_rate=500.0, random_offset_range_m=(1.0, 2.0)).detect(planes, np.random.default_rng(1))
    assert len(det) > 400
    assert np.all(det.planes.normals[:, 2] >= 0)
    assert det.planes.offsets.min() >= 1.0 and det.planes.offsets.max() <= 2.0


def test_presets_are_the_paper_levels():
    levels = {k: (m.offset_noise_m, m.normal_noise_deg, m.miss_rate, m.spurious_rate) for k, m in DETECTION_PRESETS.items()}
    assert levels == {"gt": (0, 0, 0, 0), "0.1m-5deg": (0.1, 5, 0, 0), "0.2m-10deg": (0.2, 10, 0, 0),
                      "0.3m-15deg": (0.3, 15, 0, 0)}
    assert DetectionModel.preset("0.2m-10deg") is DETECTION_PRESETS["0.2m-10deg"]
    with pytest.raises(ValueError, match="name"):
        DetectionModel.preset("0.4m")


@pytest.mark.parametrize("kw, word", [
    ({"miss_rate": 1.5}, "miss_rate"), ({"miss_rate": float("nan")}, "miss_rate"),
    ({"spurious_rate": -1.0}, "spurious_rate"), ({"spurious_random_fraction": 2.0}, "spurious_random_fraction"),
    ({"offset_noise_m": -0.1}, "offset_noise_m"), ({"normal_noise_deg": -1.0}, "normal_noise_deg"),
    ({"normal_noise_convention": "rms"}, "normal_noise_convention"),
    ({"random_offset_range_m": (2.0, 1.0)}, "random_offset_range_m"),
    ({"random_offset_range_m": (0.0, 1.0)}, "random_offset_range_m"),
    ({"min_offset_m": 0.0}, "min_offset_m"), ({"shuffle": 1}, "shuffle"),
])
def test_bad_knobs(kw, word):
    with pytest.raises(ValueError, match=word):
        DetectionModel(**kw)


def test_bad_inputs():
    planes = _gt_views(1)[0]
    with pytest.raises(ValueError, match="rng"):
        NOISY.detect(planes, 0)
    with pytest.raises(ValueError, match="planes"):
        NOISY.detect(planes.normals, np.random.default_rng(0))
    batched = PlaneSet(np.tile([0.0, 0.0, 1.0], (2, 3, 1)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="planes"):
        NOISY.detect(batched, np.random.default_rng(0))
    with pytest.raises(ValueError, match="convention"):
        perturb_normals(planes.normals, 1.0, np.random.default_rng(0), convention="x")
    with pytest.raises(ValueError, match="sigma_m"):
        perturb_offsets(planes.offsets, -1.0, np.random.default_rng(0), min_offset_m=0.05)


def test_detections_validation():
    ps = PlaneSet(np.tile([0.0, 0.0, 1.0], (2, 1)), np.ones(2))
    with pytest.raises(ValueError, match="parent"):
        Detections(ps, np.array([0, 1]), np.array([0, 0]))
    with pytest.raises(ValueError, match="source"):
        Detections(ps, np.array([1, 1]), np.array([1, 1]))
    with pytest.raises(ValueError, match="source"):
        Detections(ps, np.array([0]), np.array([0]))
    with pytest.raises(ValueError, match="source"):
        Detections(ps, np.array([0.0, 1.0]), np.array([0, 1]))


@settings(max_examples=25)
@given(seeds)
def test_detect_outputs_pass_the_checked_constructors(seed):
    # detect builds its outputs without re-checking them; the checked constructors must accept them
    # unchanged, and they must come back read-only.
    rng = np.random.default_rng(seed)
    g = gt_pair(rng)
    model = DetectionModel(miss_rate=0.2, spurious_rate=3.0, offset_noise_m=0.3, normal_noise_deg=15.0)
    det = model.detect(g.planes1, rng)
    checked = Detections(PlaneSet(det.planes.normals, det.planes.offsets, det.planes.masks), det.source, det.parent)
    _assert_same(det, checked)
    assert det.source.dtype == det.parent.dtype == np.int64
    for a in (det.planes.normals, det.planes.offsets, det.source, det.parent):
        assert not a.flags.writeable


# ----------------------------------------------------------------------------- several views at once


def test_detect_many_of_one_view_is_detect_and_views_come_back_in_order():
    views = _gt_views(5, seed=11, mask_shape=(12, 16))
    views.insert(2, PlaneSet(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 12, 16), bool)))
    _assert_same(NOISY.detect_many(views[:1], np.random.default_rng(4))[0], NOISY.detect(views[0], np.random.default_rng(4)))
    dets = NOISY.detect_many(views, np.random.default_rng(4))
    assert len(dets) == len(views) and NOISY.detect_many([], np.random.default_rng(4)) == []
    for planes, det in zip(views, dets):
        true = det.source >= 0
        assert det.source.max(initial=-1) < len(planes) and det.parent.max(initial=-1) < len(planes)
        # each view's detections are of its own GT planes, with its own masks
        assert np.all(_angles_deg(det.planes.normals[true], planes.normals[det.source[true]]) < 40.0)
        np.testing.assert_array_equal(det.planes.masks[true], planes.masks[det.source[true]])
        frag = ~true & (det.parent >= 0)     # a fragment is cut from its own view's parent
        assert not np.any(det.planes.masks[frag] & ~planes.masks[det.parent[frag]])
        assert np.all(_angles_deg(det.planes.normals[frag], planes.normals[det.parent[frag]]) < 60.0)
    assert sum(int(np.count_nonzero((d.source < 0) & (d.parent >= 0))) for d in dets) >= 5
    assert np.all(dets[2].parent == -1)    # the view without GT planes only gets random planes


def test_detect_many_draws_the_masks_last():
    # With or without GT masks, every view gets the same planes, sources and order.
    views = _gt_views(6, seed=12, mask_shape=(12, 16))
    bare = [PlaneSet(p.normals, p.offsets) for p in views]
    model = DetectionModel(miss_rate=0.2, spurious_rate=3.0, spurious_random_fraction=0.5, normal_noise_deg=3.0)
    for a, b in zip(model.detect_many(views, np.random.default_rng(2)), model.detect_many(bare, np.random.default_rng(2))):
        assert b.planes.masks is None and a.planes.masks is not None
        assert a.planes.normals.tobytes() == b.planes.normals.tobytes() and a.source.tobytes() == b.source.tobytes()
        assert a.parent.tobytes() == b.parent.tobytes() and a.planes.offsets.tobytes() == b.planes.offsets.tobytes()


def test_detect_many_rates_match_detect_on_2000_views(views2000):
    # Drawing views together changes which draws go where, not the model: the rates of 20 batches of 100.
    rng = np.random.default_rng(13)
    dets = [d for k in range(0, 2000, 100) for d in NOISY.detect_many(views2000[k:k + 100], rng)]
    n_gt = sum(len(p) for p in views2000)
    kept = sum(int(np.count_nonzero(d.source >= 0)) for d in dets)
    spurious = sum(int(np.count_nonzero(d.spurious)) for d in dets)
    assert abs(1.0 - kept / n_gt - 0.3) < 0.02
    assert abs(spurious / 2000 - 2.0) < 0.1


def test_detect_many_bad_views():
    with pytest.raises(ValueError, match=r"^planes: .*\(view 1\)"):
        NOISY.detect_many([_gt_views(1)[0], "not planes"], np.random.default_rng(0))
    with pytest.raises(ValueError, match="^rng"):
        NOISY.detect_many(_gt_views(2), 3)
