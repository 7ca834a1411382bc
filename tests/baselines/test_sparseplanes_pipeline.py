"""The full SparsePlanes pipeline: template and assignment from the discrete stage, refined by the continuous
replica on the box room images; empty assignments, problems without images, options and bad input."""

from importlib.metadata import EntryPoint

import numpy as np
import pytest

import planegeom as pg
from baselines.plane_sift import PlaneSiftOptions
from baselines.sparseplanes import SparsePlanesOptions, SparsePlanesRefiner
from baselines.sparseplanes_continuous import ContinuousOptions, SparsePlanesExactRefiner
from baselines.sparseplanes_discrete import DiscreteOptions, SparsePlanesDiscreteRefiner, sparseplanes_discrete
from planegeom import refiners
from planegeom.templates import load_templates
from tests.image_pairs import box_room_pair
from tests.strategies import rng_of

TEMPLATES = load_templates("mp3d")
FAST = SparsePlanesOptions(continuous=ContinuousOptions(sift=PlaneSiftOptions(pixels_per_metre=100.0)))


def _peaked(index, rng, height=4.0):
    logits = rng.normal(size=32)
    logits[index] += height
    e = np.exp(logits - logits.max())
    return e / e.sum()


def _with_embeddings(problem, ids1, ids2, rng, noise=0.2, probs=None):
    """The problem with embeddings from per-physical-plane codes plus view noise, and template probabilities."""
    code = rng.normal(size=(int(max(ids1.max(), ids2.max())) + 1, 32))
    e1 = code[ids1] + noise * rng.normal(size=(len(ids1), 32))
    e2 = code[ids2] + noise * rng.normal(size=(len(ids2), 32))
    p1, p2 = problem.planes1, problem.planes2
    return pg.PairProblem(pg.PlaneSet(p1.normals, p1.offsets, p1.masks, e1), pg.PlaneSet(p2.normals, p2.offsets, p2.masks, e2),
                          problem.matches, problem.initial, problem.K, problem.image1, problem.image2,
                          template_probs=probs)


@pytest.fixture(scope="module")
def room():
    pair = box_room_pair(0)
    p = pair.problem
    ids1 = np.array([pair.plane_id1[m][0] for m in p.planes1.masks])
    ids2 = np.array([pair.plane_id2[m][0] for m in p.planes2.masks])
    ri, ti = TEMPLATES.classify(pair.gt)
    rng = rng_of(0)
    return pair, _with_embeddings(p, ids1, ids2, rng, probs=(_peaked(int(ri), rng), _peaked(int(ti), rng))), (int(ri), int(ti))


def test_box_room_template_is_refined_towards_the_ground_truth(room):
    pair, problem, (ri, ti) = room
    template = TEMPLATES.pose(ri, ti)
    res = SparsePlanesRefiner(FAST).refine(problem)
    np.testing.assert_array_equal(res.matches, pair.problem.matches)  # the discrete stage's own assignment
    t_template = pg.translation_error_m(template.t, pair.gt.t)
    t_final = pg.translation_error_m(res.pose.t, pair.gt.t)
    assert t_template > 0.5 and t_final < 0.6 * t_template
    # The rotation prior (1 per radian, at its kink at the template) keeps the template's rotation here.
    assert pg.rotation_error_deg(res.pose.R, pair.gt.R) < pg.rotation_error_deg(template.R, pair.gt.R) + 0.1
    assert res.iterations > 0 and res.status in ("ok", "max-evaluations")
    np.testing.assert_allclose(res.pose.R.T @ res.pose.R, np.eye(3), atol=1e-12)


def test_without_images_the_pipeline_stays_near_its_template(room):
    _, problem, (ri, ti) = room
    bare = pg.PairProblem(problem.planes1, problem.planes2, problem.matches, problem.initial, problem.K,
                          template_probs=problem.template_probs)
    res = SparsePlanesRefiner(FAST).refine(bare)
    disc = sparseplanes_discrete(bare)
    assert (disc.rotation_index, disc.translation_index) == (ri, ti)
    np.testing.assert_array_equal(res.matches, disc.assignment)
    # Only the plane term is left and the free offsets absorb any translation: the template barely moves.
    assert pg.translation_error_m(res.pose.t, disc.pose.t) < 0.05
    assert np.all(np.isfinite(res.pose.R)) and res.iterations > 0


def test_an_empty_assignment_returns_the_template(room):
    _, problem, (ri, ti) = room
    p1, p2 = problem.planes1, problem.planes2
    k = len(p1)
    far = pg.PairProblem(pg.PlaneSet(p1.normals, p1.offsets, p1.masks, np.eye(k)),
                         pg.PlaneSet(p2.normals, p2.offsets, p2.masks, -np.eye(len(p2), k)),  # E >= 0.7 everywhere
                         problem.matches, problem.initial, problem.K, problem.image1, problem.image2,
                         template_probs=problem.template_probs)
    res = SparsePlanesRefiner(FAST).refine(far)
    template = TEMPLATES.pose(ri, ti)
    np.testing.assert_array_equal(res.pose.R, template.R)
    np.testing.assert_array_equal(res.pose.t, template.t)
    assert res.matches.shape == (0, 2) and res.status == "no-matches" and res.iterations == 0


def test_options_and_bad_input(room):
    _, problem, _ = room
    with pytest.raises(ValueError, match="discrete"):
        SparsePlanesOptions(discrete=ContinuousOptions())
    with pytest.raises(ValueError, match="continuous"):
        SparsePlanesOptions(continuous=DiscreteOptions())
    with pytest.raises(ValueError, match="options: expected SparsePlanesOptions"):
        SparsePlanesRefiner(DiscreteOptions())
    no_probs = pg.PairProblem(problem.planes1, problem.planes2, problem.matches, problem.initial)
    with pytest.raises(ValueError, match="template_probs"):
        SparsePlanesRefiner().refine(no_probs)


#: The entry points the baselines need in setup.cfg ([options.entry_points] planegeom.refiners).
ENTRY_POINTS = {
    "sparseplanes-discrete": "baselines.sparseplanes_discrete:SparsePlanesDiscreteRefiner",
    "sparseplanes-exact": "baselines.sparseplanes_continuous:SparsePlanesExactRefiner",
    "sparseplanes": "baselines.sparseplanes:SparsePlanesRefiner",
}


def test_the_entry_point_lines_load_the_refiners_by_name(monkeypatch):
    eps = {name: EntryPoint(name, value, refiners.ENTRY_POINT_GROUP) for name, value in ENTRY_POINTS.items()}
    monkeypatch.setattr(refiners, "_entry_points", lambda: eps)
    monkeypatch.setattr(refiners, "_REGISTRY", dict(refiners._REGISTRY))
    assert set(ENTRY_POINTS) <= set(refiners.names())
    assert isinstance(refiners.get("sparseplanes-discrete", prune=False), SparsePlanesDiscreteRefiner)
    assert isinstance(refiners.get("sparseplanes-exact", max_nfev=5), SparsePlanesExactRefiner)
    r = refiners.get("sparseplanes", discrete=DiscreteOptions(prune=False))
    assert isinstance(r, SparsePlanesRefiner) and r.options.discrete.prune is False
    with pytest.raises(ValueError, match="options: refiner 'sparseplanes-exact' has no option 'prune'"):
        refiners.get("sparseplanes-exact", prune=False)
