"""The refiner registry: names, construction with options, errors, entry points."""

import dataclasses

import numpy as np
import pytest

import planegeom as pg
import planegeom.synth
from planegeom import refiners
from planegeom.refiners import Refiner, register

CORE = ["closed-form", "closed-form-upright", "initial", "nume-ref-2", "oneplane-avg", "oneplane-avg-upright",
        "oneplane-maxscore", "oneplane-maxscore-upright", "oneplane-mincost", "oneplane-mincost-upright", "oneplane-soft",
        "oneplane-soft-upright", "plane-map", "plane-map-upright", "ransac-2pl", "ransac-3pl"]


def test_core_refiners_are_listed():
    assert set(CORE) <= set(refiners.names())
    assert refiners.names() == sorted(refiners.names())


@pytest.mark.parametrize("name", CORE)
def test_every_refiner_has_both_entry_points(name):
    r = refiners.get(name)
    P = pg.synth.random_pairs(3, pg.synth.RandomPairsConfig(num_planes=5, outlier_ratio=0.2, normal_noise_deg=1), seed=4)
    probs = P.problems()
    batch = r.refine_batch(probs)
    assert len(batch) == 3
    one = r.refine(probs[1])
    np.testing.assert_allclose(one.pose.R, batch[1].pose.R, atol=1e-12)
    np.testing.assert_allclose(one.pose.t, batch[1].pose.t, atol=1e-12)
    assert all(res.wall_time_s >= 0 for res in batch)
    assert refiners.get(name).refine_batch([]) == []


def test_options_are_passed_and_checked():
    r = refiners.get("ransac-3pl", angle_threshold_deg=5.0)
    assert r.options.angle_threshold_deg == 5.0
    with pytest.raises(ValueError, match="options: .*'nonsense'"):
        refiners.get("ransac-3pl", nonsense=1)
    with pytest.raises(ValueError, match="options"):
        refiners.get("initial", rank_tol=0.1)
    with pytest.raises(ValueError, match="angle_threshold_deg"):
        refiners.get("ransac-3pl", angle_threshold_deg=-1.0)
    with pytest.raises(ValueError, match="rot_scale"):
        refiners.get("oneplane-soft", rot_scale=0.0)


def test_ransac_sample_size_is_fixed_by_name():
    assert refiners.get("ransac-2pl").options.sample_size == 2
    assert refiners.get("ransac-3pl").options.sample_size == 3
    with pytest.raises(ValueError, match="sample_size"):
        refiners.get("ransac-2pl", sample_size=3)


def test_unknown_name():
    with pytest.raises(ValueError, match="name: no refiner called 'no-such'"):
        refiners.get("no-such")


def test_refine_batch_rejects_non_problems():
    with pytest.raises(ValueError, match="problems"):
        refiners.get("initial").refine_batch([1, 2])


def test_wrong_options_type():
    with pytest.raises(ValueError, match="options"):
        refiners.get("closed-form").__class__(options=pg.RansacOptions())


def test_register_rejects_duplicates_and_non_refiners():
    class Clash(Refiner):
        name = "initial"

    with pytest.raises(ValueError, match="already registered"):
        register(Clash)
    with pytest.raises(ValueError, match="Refiner subclass"):
        register(int)


def test_entry_point_refiners_are_loaded_by_name(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Opts:
        scale: float = 1.0

    class Plugin(Refiner):
        name = "plugin-test"
        Options = Opts

        def _solve(self, problems):
            return [pg.RefineResult(p.initial) for p in problems]

    class FakeEP:
        name = "plugin-test"
        value = "somewhere:Plugin"

        def load(self):
            return Plugin

    monkeypatch.setattr(refiners, "_entry_points", lambda: {"plugin-test": FakeEP()})
    monkeypatch.setattr(refiners, "_REGISTRY", dict(refiners._REGISTRY))
    assert "plugin-test" in refiners.names()
    r = refiners.get("plugin-test", scale=2.0)
    assert isinstance(r, Plugin) and r.options.scale == 2.0
