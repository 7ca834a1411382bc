"""Tests of planegeom.synth.observe.initial_pose: regression noise, the simulated template classifier, identity."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import norm

from planegeom import PairProblem, Pose
from planegeom.metrics import rotation_error_deg, translation_error_m
from planegeom.synth.observe import (
    REGRESSION_PRESETS,
    TEMPLATE_PRESETS,
    AppearanceModel,
    CorruptedMatcher,
    DetectionModel,
    IdentityInit,
    PlaneLabels,
    RegressionInit,
    TemplateInit,
)
from planegeom.templates import load_templates
from tests.planegeom.synth.observe._gt import gt_pair, template_gt_poses

# Paper tab:plane_noise_ab, "Initial Pose": (median m, mean m, median deg, mean deg, share <= 0.5 m, share <= 15 deg)
PAPER_INITIAL = {"mp3d": (0.69, 1.08, 11.16, 21.49, 37.0, 60.5), "scannet": (0.48, 0.72, 14.68, 26.75, 51.9, 51.0)}


def random_gt(n, seed=0):
    rng = np.random.default_rng(seed)
    return Pose(Rotation.random(n, random_state=rng).as_matrix(), rng.normal(0.0, 2.0, (n, 3)))


@pytest.mark.parametrize("name", ["mp3d", "scannet"])
def test_regression_presets_meet_the_paper_statistics(name):
    gt = random_gt(20000)
    init = RegressionInit.preset(name).sample(gt, np.random.default_rng(1)).pose
    rot = rotation_error_deg(init.R, gt.R)
    trans = translation_error_m(init.t, gt.t)
    med_t, mean_t, med_r, mean_r, le05, le15 = PAPER_INITIAL[name]
    for got, want in ((np.median(trans), med_t), (trans.mean(), mean_t), (np.median(rot), med_r), (rot.mean(), mean_r)):
        assert abs(got / want - 1.0) < 0.10
    assert abs(100 * np.mean(trans <= 0.5) - le05) < 2.0 and abs(100 * np.mean(rot <= 15.0) - le15) < 2.0
    assert rot.max() <= 180.0 + 1e-9


def test_regression_errors_are_the_drawn_lognormals():
    gt = random_gt(4000, seed=2)
    model = RegressionInit(20.0, 0.5, 1.0, 0.3)
    init = model.sample(gt, np.random.default_rng(3)).pose
    z_rot = np.log(rotation_error_deg(init.R, gt.R) / 20.0) / 0.5
    z_trans = np.log(translation_error_m(init.t, gt.t) / 1.0) / 0.3
    for z in (z_rot, z_trans):
        assert abs(z.mean()) < 0.05 and abs(z.std() - 1.0) < 0.05
        assert abs(np.mean(z < 1.0) - norm.cdf(1.0)) < 0.02
    # The translation error direction is uniform: its mean is near zero.
    d = init.t - gt.t
    assert np.all(np.abs((d / np.linalg.norm(d, axis=1, keepdims=True)).mean(axis=0)) < 0.05)


def test_regression_without_spread_gives_exactly_the_medians():
    gt = random_gt(50, seed=4)
    init = RegressionInit(7.0, 0.0, 0.3, 0.0).sample(gt, np.random.default_rng(0)).pose
    np.testing.assert_allclose(rotation_error_deg(init.R, gt.R), 7.0, atol=1e-9)
    np.testing.assert_allclose(translation_error_m(init.t, gt.t), 0.3, atol=1e-12)


def test_regression_about_an_upright_axis():
    up = np.array([0.0, -np.cos(np.radians(11)), -np.sin(np.radians(11))])
    yaw = Rotation.from_rotvec(up[None] * np.radians(np.random.default_rng(5).uniform(-180, 180, (500, 1)))).as_matrix()
    gt = Pose(yaw, np.zeros((500, 3)))
    init = RegressionInit(upright_axis=tuple(up)).sample(gt, np.random.default_rng(6)).pose
    np.testing.assert_allclose(init.R @ up, np.broadcast_to(up, (500, 3)), atol=1e-12)  # still upright
    rv = Rotation.from_matrix(init.R @ np.swapaxes(gt.R, 1, 2)).as_rotvec()
    np.testing.assert_allclose(np.cross(rv, up), 0.0, atol=1e-9)


def test_determinism_and_batch_shapes():
    gt = Pose(np.broadcast_to(np.eye(3), (2, 3, 3, 3)), np.zeros((2, 3, 3)))
    for model in (RegressionInit(), TemplateInit(), IdentityInit()):
        a = model.sample(gt, np.random.default_rng(7))
        b = model.sample(gt, np.random.default_rng(7))
        assert a.pose.shape == (2, 3)
        assert a.pose.R.tobytes() == b.pose.R.tobytes() and a.pose.t.tobytes() == b.pose.t.tobytes()
        if a.template_probs is not None:
            assert a.template_probs[0].shape == a.template_probs[1].shape == (2, 3, 32)
            assert a.template_probs[0].tobytes() == b.template_probs[0].tobytes()
        single = model.sample(Pose.identity(), np.random.default_rng(7))
        assert single.pose.shape == ()
        empty = model.sample(Pose.identity((0,)), np.random.default_rng(7))
        assert empty.pose.shape == (0,)
    c = RegressionInit().sample(gt, np.random.default_rng(8))
    assert not np.array_equal(c.pose.t, RegressionInit().sample(gt, np.random.default_rng(7)).pose.t)


@pytest.mark.parametrize("name", ["mp3d", "scannet"])
def test_template_classifier_accuracy_and_outputs_on_2000_pairs(name):
    model = TEMPLATE_PRESETS[name]
    templates = load_templates(name)
    gt = template_gt_poses(np.random.default_rng(9), name, 2000)
    out = model.sample(gt, np.random.default_rng(10))
    gt_rot, gt_trans = templates.classify(gt)
    top_rot, top_trans = out.template_indices
    assert abs(np.mean(top_rot == gt_rot) - model.rotation_accuracy) < 0.03
    assert abs(np.mean(top_trans == gt_trans) - model.translation_accuracy) < 0.03
    for probs, top, gt_class in zip(out.template_probs, out.template_indices, (gt_rot, gt_trans)):
        np.testing.assert_allclose(probs.sum(axis=-1), 1.0, atol=1e-12)
        np.testing.assert_array_equal(np.argmax(probs, axis=-1), top)
        wrong = top != gt_class
        rank = np.sum(probs[wrong] > probs[wrong, gt_class[wrong]][:, None], axis=-1)
        assert np.median(rank) <= 2  # the GT's class keeps a high probability when it is not top-1
    expected = templates.pose(top_rot, top_trans)
    np.testing.assert_array_equal(out.pose.R, expected.R)
    np.testing.assert_array_equal(out.pose.t, expected.t)


def test_template_accuracy_extremes_and_confusion_scale():
    gt = template_gt_poses(np.random.default_rng(11), "scannet", 2000)
    T = load_templates("scannet")
    gt_rot, gt_trans = T.classify(gt)
    perfect = TemplateInit("scannet", 1.0, 1.0).sample(gt, np.random.default_rng(0)).template_indices
    np.testing.assert_array_equal(perfect[0], gt_rot)
    np.testing.assert_array_equal(perfect[1], gt_trans)
    dist = np.linalg.norm(T.translations_habitat[:, None] - T.translations_habitat[None], axis=-1)
    mean_dist = {}
    for scale in (0.3, float("inf")):
        top = TemplateInit("scannet", 0.0, 0.0, translation_confusion_m=scale).sample(gt, np.random.default_rng(0)).template_indices
        assert not np.any(top[0] == gt_rot) and not np.any(top[1] == gt_trans)
        mean_dist[scale] = dist[top[1], gt_trans].mean()
    assert mean_dist[0.3] < 0.6 * mean_dist[float("inf")]


def test_outputs_build_a_pair_problem():
    rng = np.random.default_rng(12)
    g = gt_pair(rng)
    det = DetectionModel(miss_rate=0.1, spurious_rate=1.0, offset_noise_m=0.1, normal_noise_deg=5.0)
    d1, d2 = det.detect(g.planes1, rng), det.detect(g.planes2, rng)
    e1, e2 = AppearanceModel().embed(PlaneLabels.from_detections(d1, g.instance1, g.group1),
                                     PlaneLabels.from_detections(d2, g.instance2, g.group2), rng)
    m = CorruptedMatcher().match(d1.source, d2.source, g.correspondences, rng, embeddings1=e1, embeddings2=e2)
    init = TemplateInit("mp3d").sample(g.pose, rng)
    problem = PairProblem(dataclasses.replace(d1.planes, embeddings=e1), dataclasses.replace(d2.planes, embeddings=e2),
                          m.matches, init.pose, match_scores=m.scores, template_probs=init.template_probs,
                          template_set="mp3d")
    assert problem.num_matches == len(m)


def test_identity():
    out = IdentityInit().sample(random_gt(3), np.random.default_rng(0))
    np.testing.assert_array_equal(out.pose.R, np.broadcast_to(np.eye(3), (3, 3, 3)))
    np.testing.assert_array_equal(out.pose.t, 0.0)
    assert out.template_probs is None


def test_presets():
    assert REGRESSION_PRESETS["scannet"] == RegressionInit(14.68, 1.095, 0.48, 0.900)
    assert RegressionInit.preset("mp3d") == RegressionInit()
    assert TemplateInit.preset("scannet").template_set == "scannet"
    for cls in (RegressionInit, TemplateInit):
        with pytest.raises(ValueError, match="name"):
            cls.preset("sun3d")


@pytest.mark.parametrize("cls, kw, word", [
    (RegressionInit, {"rotation_median_deg": 0.0}, "rotation_median_deg"),
    (RegressionInit, {"translation_median_m": -1.0}, "translation_median_m"),
    (RegressionInit, {"rotation_log_sigma": -0.1}, "rotation_log_sigma"),
    (RegressionInit, {"translation_log_sigma": float("nan")}, "translation_log_sigma"),
    (RegressionInit, {"upright_axis": (0.0, 0.0, 0.0)}, "upright_axis"),
    (RegressionInit, {"upright_axis": (0.0, 2.0, 0.0)}, "upright_axis"),
    (RegressionInit, {"upright_axis": ((0.0, 1.0, 0.0),)}, "upright_axis"),
    (TemplateInit, {"template_set": "sun3d"}, "template_set"),
    (TemplateInit, {"rotation_accuracy": 1.1}, "rotation_accuracy"),
    (TemplateInit, {"translation_accuracy": -0.1}, "translation_accuracy"),
    (TemplateInit, {"rotation_confusion_deg": 0.0}, "rotation_confusion_deg"),
    (TemplateInit, {"translation_confusion_m": float("nan")}, "translation_confusion_m"),
    (TemplateInit, {"logit_noise": 0.0}, "logit_noise"),
    (TemplateInit, {"gt_logit_bonus": -1.0}, "gt_logit_bonus"),
])
def test_bad_knobs(cls, kw, word):
    with pytest.raises(ValueError, match=word):
        cls(**kw)


def test_bad_inputs():
    for model in (RegressionInit(), TemplateInit(), IdentityInit()):
        with pytest.raises(ValueError, match="gt"):
            model.sample(np.eye(3), np.random.default_rng(0))
        with pytest.raises(ValueError, match="rng"):
            model.sample(Pose.identity(), 3)
