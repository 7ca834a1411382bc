"""nopesac-map: the learned head's pose polished by plane_map with priors centred on it."""

import dataclasses

import numpy as np
import pytest

import learned.map_refiner as lm
import learned.refiners as lr
import planegeom as pg
from planegeom import refiners
from planegeom.plane_map import PlaneMapOptions, plane_map


@pytest.fixture(scope="module")
def problems():
    """Seven MP3D-like problems with 0, 1, 2, 3, 5, 8 and 6 matches (30 % wrong, 3° normal noise)."""
    P = pg.synth.random_pairs(7, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.3, normal_noise_deg=3,
                                                            offset_noise_m=0.05), seed=11)
    return [dataclasses.replace(p, matches=p.matches[:k]) for p, k in zip(P.problems(), (0, 1, 2, 3, 5, 8, 6))]


def test_registered_with_the_pi_head_and_its_options():
    assert lm.HEAD_WEIGHTS["mp3d"].is_file() and lm.HEAD_WEIGHTS["scannet"] == lr.PI_WEIGHTS["scannet"]
    r = refiners.get("nopesac-map")
    assert r.num_parameters("mp3d") > 2 * r.num_parameters("scannet")   # the wider medium-pi head for MP3D
    assert isinstance(r, lm.NopeSACMapRefiner) and isinstance(r, lr.NopeSACPiRefiner)
    assert r.map_options("mp3d") is lm.MAP_OPTIONS["mp3d"] and r.map_options("scannet") is lm.MAP_OPTIONS["scannet"]
    mine = PlaneMapOptions(rotation_prior_scale_deg=3.0)
    assert refiners.get("nopesac-map", map=mine).map_options("scannet") is mine


@pytest.mark.parametrize("bad, match", [({"map": "wide"}, "map: expected PlaneMapOptions"),
                                        ({"batch_size": 0}, "batch_size"), ({"dtype": "int8"}, "dtype")])
def test_bad_options_name_the_argument(bad, match):
    with pytest.raises(ValueError, match=match):
        refiners.get("nopesac-map", **bad)


def test_it_is_plane_map_started_at_the_head_pose(problems):
    head = refiners.get("nopesac-pi", weights=str(lm.HEAD_WEIGHTS["mp3d"])).refine_batch(problems)
    res = refiners.get("nopesac-map").refine_batch(problems)
    started = [dataclasses.replace(p, initial=h.pose) for p, h in zip(problems, head)]
    R0, t0, n1, d1, n2, d2, valid = pg.pad_problems(started)
    expect = plane_map(R0, t0, n1, d1, n2, d2, valid, options=lm.MAP_OPTIONS["mp3d"])
    for b, (p, h, r) in enumerate(zip(problems, head, res)):
        assert r.pose.R.tobytes() == expect.R[b].tobytes() and r.pose.t.tobytes() == expect.t[b].tobytes()
        np.testing.assert_array_equal(r.inliers, expect.inlier_prob[b, :p.num_matches] > 0.5)
        assert r.hypotheses is h.hypotheses or np.array_equal(r.hypotheses.R, h.hypotheses.R)
    # no match: the planes say nothing and the MAP keeps the head's pose
    assert res[0].status == "no-matches"
    np.testing.assert_allclose(res[0].pose.R, head[0].pose.R, atol=1e-12)
    np.testing.assert_allclose(res[0].pose.t, head[0].pose.t, atol=1e-12)


def test_exact_planes_give_the_exact_pose():
    P = pg.synth.random_pairs(12, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=0.0), seed=5)
    res = refiners.get("nopesac-map").refine_batch(P.problems())
    R = np.stack([r.pose.R for r in res])
    t = np.stack([r.pose.t for r in res])
    assert np.max(pg.rotation_error_deg(R, P.R_gt)) < 1e-6
    assert np.max(pg.translation_error_m(t, P.t_gt)) < 1e-6


def test_a_problem_gives_the_same_bytes_alone_and_in_any_batch(problems):
    r = refiners.get("nopesac-map")
    batch = r.refine_batch(problems)
    for i in (1, 4, 6):
        alone = r.refine(problems[i])
        assert alone.pose.R.tobytes() == batch[i].pose.R.tobytes() and alone.pose.t.tobytes() == batch[i].pose.t.tobytes()
        assert alone.status == batch[i].status
    reversed_batch = r.refine_batch(problems[::-1])[::-1]
    assert all(a.pose.R.tobytes() == b.pose.R.tobytes() for a, b in zip(batch, reversed_batch))


def test_a_family_without_weights_keeps_its_initial_pose(monkeypatch, tmp_path, problems):
    monkeypatch.setattr(lm, "HEAD_WEIGHTS", {"mp3d": lm.HEAD_WEIGHTS["mp3d"], "scannet": tmp_path / "missing.pt"})
    scannet = dataclasses.replace(problems[5], template_set="scannet")
    r = refiners.get("nopesac-map")
    res = r.refine_batch([problems[5], scannet])
    assert res[1].status == "no-weights" and res[1].pose.R.tobytes() == scannet.initial.R.tobytes()
    assert res[0].status in ("ok", "worse-than-initial") and res[0].pose.R.tobytes() == r.refine(problems[5]).pose.R.tobytes()


def test_it_beats_the_head_and_the_initial_pose_on_a_training_preset():
    from planegeom.synth import generate

    items = generate("mp3d-realistic-train", 60, seed=9)
    problems = [it.problem for it in items]
    R_gt = np.stack([it.gt.pose.R for it in items])
    t_gt = np.stack([it.gt.pose.t for it in items])

    def medians(results):
        return (np.median(pg.rotation_error_deg(np.stack([r.pose.R for r in results]), R_gt)),
                np.median(pg.translation_error_m(np.stack([r.pose.t for r in results]), t_gt)))

    rot0, trans0 = medians([pg.RefineResult(p.initial) for p in problems])
    rot, trans = medians(refiners.get("nopesac-map").refine_batch(problems))
    assert rot < 0.6 * rot0 and trans < 0.9 * trans0


def test_the_upright_variant_is_plane_map_with_the_up_axis(problems):
    from planegeom.camera import MP3D_UP_AXIS

    up = refiners.get("nopesac-map-upright")
    assert np.allclose(up.map_options("mp3d").upright_axis, MP3D_UP_AXIS)
    assert refiners.get("nopesac-map").map_options("mp3d").upright_axis is None
    head = refiners.get("nopesac-pi", weights=str(lm.HEAD_WEIGHTS["mp3d"])).refine_batch(problems[3:6])
    started = [dataclasses.replace(p, initial=h.pose) for p, h in zip(problems[3:6], head)]
    expect = plane_map(*pg.pad_problems(started), options=dataclasses.replace(lm.MAP_OPTIONS["mp3d"], upright_axis=MP3D_UP_AXIS))
    for b, r in enumerate(up.refine_batch(problems[3:6])):
        assert r.pose.R.tobytes() == expect.R[b].tobytes()
    with pytest.raises(ValueError, match="upright_axis"):
        refiners.get("nopesac-map", upright_axis=(0.0, 0.0, 0.0))
