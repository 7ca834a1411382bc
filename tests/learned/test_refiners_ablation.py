"""nopesac-noaim and nopesac-nowarp: the ablated heads of tab:cam_AIM_warpPlane_ab as refiners."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import learned
import learned.refiners as lr
import planegeom as pg
from bench.compare import Case, run_method
from learned.configs import get_config
from planegeom import refiners

from .conftest import randomise
from .test_refiners import expected

ABLATED = {"nopesac-noaim": ("small-noaim", (False, True)), "nopesac-nowarp": ("small-nowarp", (True, False))}


@pytest.fixture(scope="module")
def ablated_files(tmp_path_factory):
    """name -> a weights file of that refiner's config with random weights, and one of the standard head."""
    folder = tmp_path_factory.mktemp("ablated")
    files = {}
    for name, (config_name, _) in ABLATED.items():
        config = get_config(config_name)
        files[name] = folder / f"{config_name}.pt"
        learned.save_weights(randomise(config.build_model(), 9).float(), files[name], config.to_dict())
    files["standard"] = folder / "small.pt"
    learned.save_weights(randomise(get_config("small").build_model(), 9).float(), files["standard"],
                         get_config("small").to_dict())
    return {k: str(v) for k, v in files.items()}


@pytest.fixture(scope="module")
def problems():
    """Six problems with 0, 1, 2, 5, 8 and 3 candidate matches (40 % wrong)."""
    P = pg.synth.random_pairs(6, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=2), seed=4)
    return [dataclasses.replace(p, matches=p.matches[:k]) for p, k in zip(P.problems(), (0, 1, 2, 5, 8, 3))]


@pytest.mark.parametrize("name", ABLATED)
def test_refine_batch_is_refine_and_the_head_by_hand(name, ablated_files, problems):
    assert name in refiners.names() and refiners.refiner_class(name).fusion == "soft"
    refiner = refiners.get(name, weights=ablated_files[name], dtype="float64")
    batch = refiner.refine_batch(problems)
    head = learned.load_weights(ablated_files[name]).pose_head.double().eval()
    assert (head.uses_aim, head.warp_planes) == ABLATED[name][1]
    R, t, _, keep = expected(head, problems, "soft")
    for b, p in enumerate(problems):
        one = refiner.refine(p)
        np.testing.assert_allclose(one.pose.R, batch[b].pose.R, atol=1e-12)
        np.testing.assert_allclose(one.pose.t, batch[b].pose.t, atol=1e-12)
        np.testing.assert_array_equal(one.inliers, batch[b].inliers)
        np.testing.assert_allclose(batch[b].pose.R, R[b], atol=1e-9)
        np.testing.assert_allclose(batch[b].pose.t, t[b], atol=1e-9)
        np.testing.assert_array_equal(batch[b].inliers, keep[b, :p.num_matches])
    # no correspondence: the start pose, which without the AIM is the initial pose itself
    if not head.uses_aim:
        np.testing.assert_allclose(batch[0].pose.R, problems[0].initial.R, atol=1e-12)
        np.testing.assert_allclose(batch[0].pose.t, problems[0].initial.t, atol=1e-12)


@pytest.mark.parametrize("name", ABLATED)
def test_a_head_without_the_switch_is_refused(name, ablated_files):
    other = "nopesac-nowarp" if name == "nopesac-noaim" else "nopesac-noaim"
    for wrong in (ablated_files["standard"], ablated_files[other]):
        with pytest.raises(ValueError, match=f"{name} needs aim="):
            refiners.get(name, weights=wrong)


def test_a_family_without_ablated_weights_is_reported(monkeypatch, tmp_path, ablated_files, problems):
    cls = refiners.refiner_class("nopesac-noaim")
    assert cls.shipped_weights() is lr.NOAIM_WEIGHTS and refiners.refiner_class("nopesac-nowarp").shipped_weights() is lr.NOWARP_WEIGHTS
    monkeypatch.setattr(cls, "shipped_weights", classmethod(lambda c: {"mp3d": tmp_path / "a.pt", "scannet": tmp_path / "b.pt"}))
    assert "no trained weights shipped yet" in refiners.refiner_class("nopesac-noaim").unavailable()
    with pytest.raises(ValueError, match="weights: no trained weights shipped yet"):
        refiners.get("nopesac-noaim")
    shipped = {"mp3d": Path(ablated_files["nopesac-noaim"]), "scannet": tmp_path / "b.pt"}
    monkeypatch.setattr(cls, "shipped_weights", classmethod(lambda c: shipped))
    refiner = refiners.get("nopesac-noaim")
    assert refiner.unavailable_for("mp3d") is None
    assert "no trained nopesac-noaim weights for 'scannet' problems" in refiner.unavailable_for("scannet")
    assert refiners.get("nopesac-noaim", weights=ablated_files["nopesac-noaim"]).unavailable_for("scannet") is None
    cases = [Case(dataclasses.replace(p, template_set="scannet"), p.initial) for p in problems[:2]]
    run = run_method("nopesac-noaim", cases)
    assert run.summary is None and run.note.startswith("unavailable: no trained nopesac-noaim weights for 'scannet'")
    result = refiner.refine(cases[0].problem)  # a problem of a family without weights keeps its initial pose
    assert result.status == "no-weights" and result.pose == cases[0].problem.initial


@pytest.mark.parametrize("name", ABLATED)
def test_shipped_mp3d_ablated_weights_load_and_improve_the_initial_rotation(name):
    from planegeom.synth import generate

    cls = refiners.refiner_class(name)
    path = cls.shipped_weights()["mp3d"]
    model = learned.load_weights(path)
    assert (model.pose_head.uses_aim, model.pose_head.warp_planes) == ABLATED[name][1]
    assert all(p.dtype.is_floating_point and p.dtype.itemsize == 4 for p in model.parameters())
    items = generate("mp3d-realistic-train", 60, seed=7)
    R_gt = np.stack([it.gt.pose.R for it in items])
    R0 = np.stack([it.problem.initial.R for it in items])
    R = np.stack([r.pose.R for r in refiners.get(name).refine_batch([it.problem for it in items])])
    assert np.median(pg.rotation_error_deg(R, R_gt)) < 0.8 * np.median(pg.rotation_error_deg(R0, R_gt))
