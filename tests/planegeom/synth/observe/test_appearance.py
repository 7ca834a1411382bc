"""Tests of planegeom.synth.observe.appearance: group / instance / view codes, keyed determinism, labels."""

import numpy as np
import pytest

from planegeom import PlaneSet
from planegeom.synth.observe import AppearanceModel, DetectionModel, Detections, PlaneLabels
from tests.planegeom.synth.observe._gt import gt_pair


def labels(instance, group, spurious=None):
    instance = np.asarray(instance, dtype=np.int64)
    sp = np.zeros(instance.shape, bool) if spurious is None else np.asarray(spurious, bool)
    return PlaneLabels(instance, np.asarray(group, dtype=np.int64), sp)


def test_shapes_unit_norm_and_empty_views():
    e1, e2 = AppearanceModel().embed(labels([3, 4, 5], [0, 0, 1]), labels([], []), np.random.default_rng(0))
    assert e1.shape == (3, 256) and e2.shape == (0, 256)
    np.testing.assert_allclose(np.linalg.norm(e1, axis=1), 1.0, atol=1e-12)
    e1, e2 = AppearanceModel(dim=16).embed(labels([], []), labels([], []), np.random.default_rng(0))
    assert e1.shape == e2.shape == (0, 16)


def test_same_generator_state_gives_same_bytes():
    a, b = labels([1, 2, -1], [0, 1, -1], [False, False, True]), labels([2, 1, 7], [1, 0, 0])
    x = AppearanceModel().embed(a, b, np.random.default_rng(3))
    y = AppearanceModel().embed(a, b, np.random.default_rng(3))
    z = AppearanceModel().embed(a, b, np.random.default_rng(4))
    assert x[0].tobytes() == y[0].tobytes() and x[1].tobytes() == y[1].tobytes()
    assert not np.array_equal(x[0], z[0])


def test_instance_codes_are_keyed_by_id_not_by_view_or_by_what_else_was_detected():
    model = AppearanceModel(view_noise=0.0)
    e1, e2 = model.embed(labels([10, 11, 12], [0, 0, 1]), labels([12, 10], [1, 0]), np.random.default_rng(9))
    assert e1[0].tobytes() == e2[1].tobytes() and e1[2].tobytes() == e2[0].tobytes()
    f1, _ = model.embed(labels([12], [1]), labels([], []), np.random.default_rng(9))
    assert f1[0].tobytes() == e1[2].tobytes()
    _, g2 = model.embed(labels([12, 10], [1, 0]), labels([10, 11, 12], [0, 0, 1]), np.random.default_rng(9))
    assert g2.tobytes() == e1.tobytes()


def test_fragment_without_noise_shows_its_parent_code():
    model = AppearanceModel(view_noise=0.0, fragment_noise=0.0)
    e1, e2 = model.embed(labels([5, 5], [2, 2], [False, True]), labels([5], [2]), np.random.default_rng(1))
    assert e1[0].tobytes() == e1[1].tobytes() == e2[0].tobytes()
    noisy = AppearanceModel(view_noise=0.0, fragment_noise=0.5)
    n1, _ = noisy.embed(labels([5, 5], [2, 2], [False, True]), labels([], []), np.random.default_rng(1))
    assert abs(n1[0] @ n1[1] - 1 / (1 + 0.25)) < 0.15


def test_expected_similarities_on_2000_pairs():
    s, sigma = 0.6, 0.7
    model = AppearanceModel(group_share=s, view_noise=sigma)
    rng = np.random.default_rng(2)
    same, group, other = [], [], []
    for _ in range(2000):
        # instances 0, 1 share group 0; instance 2 is alone in group 1
        e1, e2 = model.embed(labels([0, 1, 2], [0, 0, 1]), labels([0, 1, 2], [0, 0, 1]), rng)
        C = e1 @ e2.T
        same += [C[0, 0], C[1, 1], C[2, 2]]
        group += [C[0, 1], C[1, 0]]
        other += [C[0, 2], C[2, 1]]
    assert abs(np.mean(same) - 1 / (1 + sigma**2)) < 0.01
    assert abs(np.mean(group) - s / (1 + sigma**2)) < 0.01
    assert abs(np.mean(other)) < 0.005


def test_random_spurious_planes_look_like_a_group_of_the_pair():
    s = 0.8
    model = AppearanceModel(group_share=s, view_noise=0.0)
    rng = np.random.default_rng(5)
    cos = []
    for _ in range(300):
        e1, _ = model.embed(labels([4, -1], [3, -1], [False, True]), labels([], []), rng)
        cos.append(e1[0] @ e1[1])
    assert abs(np.mean(cos) - s) < 0.02  # the pair's only group is 3
    e1, _ = model.embed(labels([-1, -1], [-1, -1], [True, True]), labels([], []), np.random.default_rng(0))
    assert abs(e1[0] @ e1[1]) < 0.3  # no labelled plane: fresh codes


def test_labels_from_detections():
    rng = np.random.default_rng(4)
    g = gt_pair(rng)
    det = DetectionModel(miss_rate=0.3, spurious_rate=3.0, spurious_random_fraction=0.5).detect(g.planes1, rng)
    lab = PlaneLabels.from_detections(det, g.instance1, g.group1)
    shown = det.parent >= 0
    np.testing.assert_array_equal(lab.instance[shown], g.instance1[det.parent[shown]])
    np.testing.assert_array_equal(lab.group[shown], g.group1[det.parent[shown]])
    assert np.all(lab.instance[~shown] == -1) and np.all(lab.group[~shown] == -1)
    np.testing.assert_array_equal(lab.spurious, det.spurious)
    # Built without re-checking: the checked constructor accepts the same arrays, and they are read-only.
    checked = PlaneLabels(lab.instance, lab.group, lab.spurious)
    for name in ("instance", "group", "spurious"):
        a = getattr(lab, name)
        assert a.tobytes() == getattr(checked, name).tobytes() and a.dtype == getattr(checked, name).dtype
        assert not a.flags.writeable
    with pytest.raises(ValueError, match="instance_ids"):
        PlaneLabels.from_detections(det, g.instance1[:1], g.group1[:1])
    with pytest.raises(ValueError, match="group_ids"):
        PlaneLabels.from_detections(det, g.instance1, g.group1[:-1])
    with pytest.raises(ValueError, match="detections"):
        PlaneLabels.from_detections(g.planes1, g.instance1, g.group1)
    empty = Detections(PlaneSet(np.zeros((0, 3)), np.zeros(0)), np.zeros(0, int), np.zeros(0, int))
    assert len(PlaneLabels.from_detections(empty, [], [])) == 0


@pytest.mark.parametrize("kw, word", [({"dim": 0}, "dim"), ({"dim": 2.5}, "dim"), ({"group_share": 1.2}, "group_share"),
                                      ({"view_noise": -0.1}, "view_noise"), ({"fragment_noise": float("inf")}, "fragment_noise")])
def test_bad_knobs(kw, word):
    with pytest.raises(ValueError, match=word):
        AppearanceModel(**kw)


def test_bad_labels_and_inputs():
    with pytest.raises(ValueError, match="group"):
        labels([1, 2], [0, -1])
    with pytest.raises(ValueError, match="instance"):
        labels([-1], [-1], [False])
    with pytest.raises(ValueError, match="spurious"):
        PlaneLabels(np.array([1]), np.array([0]), np.array([0]))
    with pytest.raises(ValueError, match="instance"):
        labels([[1]], [[0]])
    with pytest.raises(ValueError, match="two groups"):
        AppearanceModel().embed(labels([1], [0]), labels([1], [2]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="labels2"):
        AppearanceModel().embed(labels([1], [0]), [1], np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        AppearanceModel().embed(labels([1], [0]), labels([1], [0]), np.random.RandomState(0))
    with pytest.raises(ValueError, match="^codes"):
        other = AppearanceModel(view_noise=0.1).scene_codes(np.random.default_rng(0))
        AppearanceModel().embed(labels([1], [0]), labels([1], [0]), np.random.default_rng(0), codes=other)
    with pytest.raises(ValueError, match="^codes"):
        AppearanceModel().embed(labels([1], [0]), labels([1], [0]), np.random.default_rng(0), codes="codes")
    with pytest.raises(ValueError, match="^rng"):
        AppearanceModel().scene_codes(7)


# ----------------------------------------------------------------------------- codes shared by a scene


def test_embed_without_codes_keys_them_by_the_first_draw():
    a, b = labels([1, 2, -1], [0, 1, -1], [False, False, True]), labels([2, 1, 7], [1, 0, 0])
    model = AppearanceModel()
    alone = model.embed(a, b, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    shared = model.embed(a, b, rng, codes=model.scene_codes(rng))
    assert alone[0].tobytes() == shared[0].tobytes() and alone[1].tobytes() == shared[1].tobytes()


def test_pairs_sharing_scene_codes_see_an_instance_alike_and_others_apart():
    model = AppearanceModel(view_noise=0.0)
    codes = model.scene_codes(np.random.default_rng(5))
    e1, _ = model.embed(labels([4, 9], [0, 1]), labels([], []), np.random.default_rng(1), codes=codes)
    f1, f2 = model.embed(labels([9, 3], [1, 0]), labels([4], [0]), np.random.default_rng(2), codes=codes)
    assert e1[1].tobytes() == f1[0].tobytes() and e1[0].tobytes() == f2[0].tobytes()
    g1, _ = model.embed(labels([4, 9], [0, 1]), labels([], []), np.random.default_rng(1),
                        codes=model.scene_codes(np.random.default_rng(6)))
    assert abs(g1[0] @ e1[0]) < 0.9     # another scene's key: other codes (cosine ~ s = 0.5 within a group)


def test_scene_codes_do_not_depend_on_what_was_asked_before():
    model = AppearanceModel()
    first, later = model.scene_codes(np.random.default_rng(8)), model.scene_codes(np.random.default_rng(8))
    ids, groups = np.array([2, 5, 11]), np.array([0, 3, 0])
    a = first.instance_codes(ids, groups)
    later.instance_codes(np.array([7, 5]), np.array([1, 3]))
    later.group_codes(np.array([9, 0]))
    b = later.instance_codes(ids, groups)
    assert a.tobytes() == b.tobytes() and a.shape == (3, 256)
    assert first.group_codes(np.array([3, 0, 3])).tobytes() == later.group_codes(np.array([3, 0, 3])).tobytes()
