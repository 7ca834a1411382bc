"""The 1-DOF rotation about a known axis: closed form, prior projection, one-plane hypotheses."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from planegeom import warp_planes
from planegeom.camera import MP3D_UP_AXIS
from planegeom.solvers.upright import (
    nearest_rotation_about_axis,
    relpose_rotation_about_axis,
    rotation_about_axis,
    upright_hypotheses,
)
from tests.strategies import offsets, rng_of, rotations, unit_vectors

AXIS = np.array(MP3D_UP_AXIS)


def _objective(R, n1, n2):
    return np.sum((np.einsum("...ij,...mj->...mi", R, n1) - n2) ** 2, axis=(-1, -2))


def test_rotation_about_axis_is_a_rotation_fixing_the_axis():
    R = rotation_about_axis(AXIS, np.linspace(-3, 3, 7))
    np.testing.assert_allclose(R @ AXIS, np.broadcast_to(AXIS, (7, 3)), atol=1e-15)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)


@given(st.integers(0, 10_000), st.floats(-3.1, 3.1), st.integers(2, 8))
def test_exact_yaw_is_recovered(seed, angle, M):
    rng = rng_of(seed)
    R_gt = rotation_about_axis(AXIS, angle)
    n1 = unit_vectors(rng, (M,))
    n2 = n1 @ R_gt.T
    R, uninformed = relpose_rotation_about_axis(n1, n2, AXIS)
    if not uninformed:
        np.testing.assert_allclose(R, R_gt, atol=1e-9)
        assert _objective(R, n1, n2) < 1e-18


@given(st.integers(0, 10_000))
def test_closed_form_is_the_minimiser(seed):
    rng = rng_of(seed)
    n1, n2 = unit_vectors(rng, (5,)), unit_vectors(rng, (5,))
    R, uninformed = relpose_rotation_about_axis(n1, n2, AXIS)
    grid = rotation_about_axis(AXIS, np.linspace(-np.pi, np.pi, 20001))
    assume(not uninformed)
    assert _objective(R, n1, n2) <= _objective(grid, n1, n2).min() + 1e-9


@given(st.integers(0, 10_000))
def test_nearest_rotation_about_axis_is_the_chordal_projection(seed):
    R0 = rotations(rng_of(seed))
    P = nearest_rotation_about_axis(R0, AXIS)
    grid = rotation_about_axis(AXIS, np.linspace(-np.pi, np.pi, 20001))
    assert np.sum((P - R0) ** 2) <= np.min(np.sum((grid - R0) ** 2, axis=(-1, -2))) + 1e-9
    np.testing.assert_allclose(nearest_rotation_about_axis(P, AXIS), P, atol=1e-12)


def test_planes_parallel_to_the_axis_keep_the_prior_yaw():
    R0 = rotation_about_axis(AXIS, 0.7)
    floor = np.stack([AXIS, -AXIS])
    R, uninformed = relpose_rotation_about_axis(floor, floor, AXIS, R0=R0)
    assert uninformed
    np.testing.assert_allclose(R, R0, atol=1e-12)
    R, uninformed = relpose_rotation_about_axis(np.zeros((0, 3)), np.zeros((0, 3)), AXIS, R0=R0)
    assert uninformed and np.allclose(R, R0)


def test_batched_with_padding_matches_unbatched():
    rng = rng_of(3)
    n1 = unit_vectors(rng, (4, 6))
    n2 = unit_vectors(rng, (4, 6))
    valid = rng.random((4, 6)) < 0.7
    R, _ = relpose_rotation_about_axis(n1, n2, AXIS, valid=valid)
    for b in range(4):
        Rb, _ = relpose_rotation_about_axis(n1[b][valid[b]], n2[b][valid[b]], AXIS)
        np.testing.assert_allclose(R[b], Rb, atol=1e-12)


def test_one_plane_hypotheses_satisfy_their_plane():
    rng = rng_of(4)
    R_gt = rotation_about_axis(AXIS, 0.9)
    t_gt = np.array([0.5, -0.1, 1.2])
    n1 = unit_vectors(rng, (5,))
    d1 = offsets(rng, (5,))
    n2, d2 = warp_planes(n1, d1, R_gt, t_gt)
    keep = d2 > 0
    n1, d1, n2, d2 = n1[keep], d1[keep], n2[keep], d2[keep]
    R0 = rotation_about_axis(AXIS, 0.2)
    t0 = np.zeros(3)
    R, t = upright_hypotheses(AXIS)(R0, t0, n1, d1, n2, d2, np.ones(len(d1), bool))
    for k in range(len(d1)):
        np.testing.assert_allclose(R[k] @ AXIS, AXIS, atol=1e-12)
        assert d1[k] + n2[k] @ t[k] == pytest.approx(d2[k], abs=1e-12)
        if abs(n1[k] @ AXIS) < 0.9:
            np.testing.assert_allclose(R[k], R_gt, atol=1e-9)


@pytest.mark.parametrize("axis, match", [((0.0, 0.0, 0.0), "zero"), ((1.0, 1.0, 0.0), "unit"),
                                          ((1.0, 0.0), "3-vector"), ((np.nan, 0.0, 1.0), "axis")])
def test_bad_axis(axis, match):
    with pytest.raises(ValueError, match=match):
        relpose_rotation_about_axis(np.eye(3), np.eye(3), axis)
