"""Tests of planegeom.solvers.one_plane: the analytic one-plane pose hypothesis."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from tests.strategies import rng_of, rotations, seeds, translations, unit_vectors


def _problem(rng, shape=()):
    R0, t0 = rotations(rng, shape), translations(rng, shape)
    n1, n2 = unit_vectors(rng, shape), unit_vectors(rng, shape)
    d1, d2 = rng.uniform(0.5, 5.0, (2,) + tuple(shape))
    return R0, t0, n1, d1, n2, d2


def _angle_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def _is_rotation(R, tol=1e-9):
    return np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() <= tol and np.all(np.linalg.det(R) > 0)


@given(seed=seeds)
def test_satisfies_its_own_correspondence(seed):
    R0, t0, n1, d1, n2, d2 = _problem(rng_of(seed))
    R, t = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d2)
    assert _is_rotation(R)
    np.testing.assert_allclose(R @ n1, n2, atol=1e-12)
    np.testing.assert_allclose(d1 + n2 @ t, d2, atol=1e-12)
    cost_r, cost_t = pg.plane_costs(R[None], t[None], n1[None], d1[None], n2[None], d2[None])
    assert cost_r[0, 0] <= 1e-12 and cost_t[0, 0] <= 1e-11


@given(seed=seeds)
def test_rotation_is_the_smallest_change_of_the_prior(seed):
    rng = rng_of(seed)
    R0, t0, n1, d1, n2, d2 = _problem(rng)
    R, _ = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d2)
    change = pg.rotation_error_deg(R, R0)
    np.testing.assert_allclose(change, _angle_deg(R0 @ n1, n2), atol=1e-9)
    # every other rotation taking R0 n1 onto n2 is a twist about n2 after R; none is closer to R0
    twists = Rotation.from_rotvec(n2[None] * rng.uniform(-np.pi, np.pi, (30, 1))).as_matrix()
    others = twists @ R
    np.testing.assert_allclose(others @ n1, np.broadcast_to(n2, (30, 3)), atol=1e-12)
    assert np.all(pg.rotation_error_deg(others, R0) >= change - 1e-9)


@given(seed=seeds)
def test_translation_moves_only_along_n2(seed):
    R0, t0, n1, d1, n2, d2 = _problem(rng_of(seed))
    _, t = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d2)
    np.testing.assert_allclose(np.cross(t - t0, n2), 0.0, atol=1e-12)
    np.testing.assert_allclose((t - t0) @ n2, d2 - d1 - n2 @ t0, atol=1e-12)


@given(seed=seeds)
def test_returns_prior_when_it_already_satisfies_the_correspondence(seed):
    rng = rng_of(seed)
    R0, t0 = rotations(rng), translations(rng)
    n1 = unit_vectors(rng)
    n2 = R0 @ n1
    d1 = abs(n2 @ t0) + rng.uniform(0.5, 5.0)
    R, t = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d1 + n2 @ t0)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)


@given(seed=seeds)
def test_antipodal_normal_gives_proper_rotation(seed):
    rng = rng_of(seed)
    R0, t0, n1, d1, _, d2 = _problem(rng)
    n2 = -(R0 @ n1)
    R, t = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d2)
    assert np.all(np.isfinite(R)) and _is_rotation(R)
    np.testing.assert_allclose(R @ n1, n2, atol=1e-12)
    np.testing.assert_allclose(d1 + n2 @ t, d2, atol=1e-12)
    np.testing.assert_allclose(pg.rotation_error_deg(R, R0), 180.0, atol=1e-9)


def test_nearly_antipodal_normal_gives_proper_rotation():
    """Just off the antipodal branch (angle between R0 n1 and -n2 of 1e-7 .. 1e-3 rad) the result must
    still be a rotation that maps n1 onto n2; the documented half-turn fallback (1 + a.b < 1e-12,
    i.e. angles below ~1.4e-6 rad) is allowed its own small error."""
    rng = rng_of(0)
    R0, t0 = np.eye(3), np.zeros(3)
    worst_orth, worst_map = 0.0, 0.0
    for eps in np.geomspace(1e-7, 1e-3, 40):
        n1 = unit_vectors(rng)
        p = np.cross(n1, unit_vectors(rng))
        p /= np.linalg.norm(p)
        n2 = -np.cos(eps) * n1 + np.sin(eps) * p
        R, _ = pg.one_plane_hypothesis(R0, t0, n1, 1.0, n2, 1.0)
        worst_orth = max(worst_orth, np.abs(R.T @ R - np.eye(3)).max())
        worst_map = max(worst_map, np.abs(R @ n1 - n2).max())
    assert worst_orth <= 1e-9
    assert worst_map <= 2e-6


@given(seed=seeds)
def test_broadcasts_over_hypotheses(seed):
    rng = rng_of(seed)
    B, M = 2, 5
    R0, t0 = rotations(rng, (B,)), translations(rng, (B,))
    n1, n2 = unit_vectors(rng, (B, M)), unit_vectors(rng, (B, M))
    d1, d2 = rng.uniform(0.5, 5.0, (2, B, M))
    R, t = pg.one_plane_hypothesis(R0[:, None], t0[:, None], n1, d1, n2, d2)
    assert R.shape == (B, M, 3, 3) and t.shape == (B, M, 3)
    for b in range(B):
        for m in range(M):
            Rs, ts = pg.one_plane_hypothesis(R0[b], t0[b], n1[b, m], d1[b, m], n2[b, m], d2[b, m])
            np.testing.assert_allclose(R[b, m], Rs, atol=1e-13)
            np.testing.assert_allclose(t[b, m], ts, atol=1e-13)


def test_float32_input_is_accepted():
    R0, t0, n1, d1, n2, d2 = _problem(rng_of(4))
    ref = pg.one_plane_hypothesis(R0, t0, n1, d1, n2, d2)
    out = pg.one_plane_hypothesis(*(np.asarray(x, np.float32) for x in (R0, t0, n1, d1, n2, d2)))
    for a, b in zip(out, ref):
        assert a.dtype == np.float64
        np.testing.assert_allclose(a, b, atol=1e-4)


def _bad_cases():
    R0, t0, n1, d1, n2, d2 = _problem(rng_of(1))
    base = dict(R0=R0, t0=t0, n1=n1, d1=d1, n2=n2, d2=d2)
    refl = R0.copy()
    refl[2] *= -1
    return [
        ("R0", dict(base, R0=refl)),
        ("R0", dict(base, R0=R0 + 1e-3)),
        ("R0", dict(base, R0=R0[:2])),
        ("R0", dict(base, R0=np.full((3, 3), np.nan))),
        ("t0", dict(base, t0=t0[:2])),
        ("t0", dict(base, t0=np.array([np.nan, 0.0, 0.0]))),
        ("n1", dict(base, n1=np.zeros(3))),
        ("n1", dict(base, n1=2 * n1)),
        ("n1", dict(base, n1=n1[:2])),
        ("n2", dict(base, n2=np.array([np.inf, 0.0, 0.0]))),
        ("n2", dict(base, n2=0.5 * n2)),
        ("d1", dict(base, d1=0.0)),
        ("d1", dict(base, d1=np.nan)),
        ("d2", dict(base, d2=-1.0)),
        ("n2", dict(base, n1=unit_vectors(rng_of(2), (4,)), n2=unit_vectors(rng_of(3), (5,)))),
    ]


@pytest.mark.parametrize("name, kwargs", _bad_cases(), ids=lambda x: x if isinstance(x, str) else "")
def test_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.one_plane_hypothesis(**kwargs)
