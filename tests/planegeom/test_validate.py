"""planegeom.validate as the public functions see it: None, float16 and bad seeds are ValueErrors naming the argument."""

import numpy as np
import pytest

import planegeom as pg
from planegeom import validate
from planegeom.synth import RandomPairsConfig, random_pairs

P = random_pairs(1, RandomPairsConfig(num_planes=5), seed=0)
PLANES = {"n1": P.n1[0], "d1": P.d1[0], "n2": P.n2[0], "d2": P.d2[0]}
POSE = {"R0": P.R0[0], "t0": P.t0[0]}


def _calls():
    """(function name, callable taking the keyword arguments, the arguments)."""
    hyp = {"R": P.R0[0][None], "t": P.t0[0][None]}
    return [
        ("plane_costs", lambda **k: pg.plane_costs(**k), {**hyp, **PLANES}),
        ("relpose_closed_form", lambda **k: pg.relpose_closed_form(**k), dict(PLANES)),
        ("relpose_rotation_from_normals", lambda **k: pg.relpose_rotation_from_normals(**k), {"n1": P.n1[0], "n2": P.n2[0]}),
        ("relpose_translation_from_offsets", lambda **k: pg.relpose_translation_from_offsets(**k),
         {"n2": P.n2[0], "d1": P.d1[0], "d2": P.d2[0]}),
        ("relpose_3pl", lambda **k: pg.relpose_3pl(**k), {k: v[:3] for k, v in PLANES.items()}),
        ("oneplane_ransac", lambda **k: pg.oneplane_ransac(**k), {**POSE, **PLANES}),
        ("ransac_planes", lambda **k: pg.ransac_planes(**k), {**POSE, **PLANES}),
        ("nume_ref_2", lambda **k: pg.nume_ref_2(**k), {**POSE, **PLANES}),
    ]


CASES = [(fname, call, args, arg) for fname, call, args in _calls() for arg in args]


@pytest.mark.parametrize("fname, call, args, arg", CASES, ids=[f"{c[0]}-{c[3]}" for c in CASES])
def test_none_for_a_required_array_is_a_value_error_naming_it(fname, call, args, arg):
    call(**args)  # the arguments as given are fine
    with pytest.raises(ValueError, match=rf"^{arg}: required, got None"):
        call(**{**args, arg: None})


@pytest.mark.parametrize("fname, call, args, arg", CASES, ids=[f"{c[0]}-{c[3]}" for c in CASES])
def test_float16_is_refused_by_name(fname, call, args, arg):
    call(**{**args, arg: np.asarray(args[arg], np.float32)})  # float32 is accepted
    with pytest.raises(ValueError, match=rf"^{arg}: float16 is not supported"):
        call(**{**args, arg: np.asarray(args[arg], np.float16)})


def test_the_checks_themselves():
    for check in (lambda x: validate.as_float(x, "x"), lambda x: validate.unit_vectors(x, "x"),
                  lambda x: validate.rotations(x, "x"), lambda x: validate.positive(x, "x"),
                  lambda x: validate.mask(x, "x", (3,))):
        with pytest.raises(ValueError, match="^x: required, got None"):
            check(None)
    with pytest.raises(ValueError, match="^x: float16 is not supported"):
        validate.unit_vectors(np.array([[0.0, 0.0, 1.0]], np.float16), "x")


@pytest.mark.parametrize("seed", [-1, 1.5, "0", None, True])
def test_random_pairs_names_a_bad_seed(seed):
    with pytest.raises(ValueError, match="^seed: expected a non-negative integer"):
        random_pairs(2, seed=seed)
