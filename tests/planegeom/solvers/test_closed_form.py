"""Tests of planegeom.solvers.closed_form: relpose_closed_form and the three-plane minimal solver."""

import numpy as np
import pytest
from hypothesis import given

import planegeom as pg
from tests.strategies import rng_of, rotations, seeds, translations, unit_vectors, well_spread_normals


def _exact(rng, n1):
    """Exact correspondences of the view-1 normals n1 (..., M, 3) under a random pose, positive offsets."""
    batch = n1.shape[:-2]
    R, t = rotations(rng, batch), translations(rng, batch)
    n2 = n1 @ np.swapaxes(R, -1, -2)
    s = np.einsum("...mi,...i->...m", n2, t)
    d1 = np.abs(s) + rng.uniform(0.5, 5.0, s.shape)
    return R, t, n1, d1, n2, d1 + s


def _is_rotation(R):
    return np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() <= 1e-9 and np.all(np.linalg.det(R) > 0)


def _coplanar(rng, M):
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    ang = np.array([0.0, np.pi / 2] + list(rng.uniform(0, 2 * np.pi, M - 2)))
    return np.cos(ang)[:, None] * Q[:, 0] + np.sin(ang)[:, None] * Q[:, 1], Q[:, 2]


@given(seed=seeds)
def test_3pl_recovers_pose_from_independent_normals(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 3))
    fit = pg.relpose_3pl(n1, d1, n2, d2, R0=rotations(rng), t0=translations(rng))
    np.testing.assert_allclose(fit.R, R, atol=1e-8)
    np.testing.assert_allclose(fit.t, t, atol=1e-8)
    assert int(fit.rank) == 3 and not fit.degenerate


@given(seed=seeds)
def test_3pl_batched(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = _exact(rng, np.stack([well_spread_normals(rng, 3) for _ in range(6)]).reshape(2, 3, 3, 3))
    fit = pg.relpose_3pl(n1, d1, n2, d2)
    assert fit.R.shape == (2, 3, 3, 3) and fit.t.shape == (2, 3, 3) and fit.degenerate.shape == (2, 3)
    np.testing.assert_allclose(fit.R, R, atol=1e-8)
    np.testing.assert_allclose(fit.t, t, atol=1e-8)


@pytest.mark.parametrize("kind", ["parallel", "antiparallel", "coplanar"])
@given(seed=seeds)
def test_3pl_degenerate_normals(kind, seed):
    rng = rng_of(seed)
    a = unit_vectors(rng)
    if kind == "parallel":
        n1, null = np.stack([a, a, a]), None
    elif kind == "antiparallel":
        n1, null = np.stack([a, -a, a]), None
    else:
        n1, null = _coplanar(rng, 3)
    R, t, n1, d1, n2, d2 = _exact(rng, n1)
    R0, t0 = rotations(rng), translations(rng)
    fit = pg.relpose_3pl(n1, d1, n2, d2, R0=R0, t0=t0)
    assert bool(fit.degenerate)
    assert int(fit.rank) == (2 if kind == "coplanar" else 1)
    assert np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t))
    assert _is_rotation(fit.R)
    # whatever the prior filled in, the given correspondences stay satisfied
    np.testing.assert_allclose(n1 @ fit.R.T, n2, atol=1e-9)
    np.testing.assert_allclose(d1 + n2 @ fit.t, d2, atol=1e-9)
    if null is not None:  # rank 2: R is fixed by the normals and t keeps t0 along the free direction
        np.testing.assert_allclose(fit.R, R, atol=1e-9)
        np.testing.assert_allclose((fit.t - t0) @ (R @ null), 0.0, atol=1e-9)


def test_3pl_never_nan_on_inconsistent_degenerate_input():
    rng = rng_of(3)
    a, b = unit_vectors(rng, (2,))
    fit = pg.relpose_3pl(np.stack([a, -a, a]), np.ones(3), np.stack([b, b, -b]), np.full(3, 2.0))
    assert np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t)) and _is_rotation(fit.R)
    assert bool(fit.degenerate)


@given(seed=seeds)
def test_closed_form_recovers_ground_truth_with_eight_planes(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 8))
    fit = pg.relpose_closed_form(n1, d1, n2, d2, rng.uniform(0.1, 2.0, 8), R0=rotations(rng), t0=translations(rng))
    assert pg.rotation_error_deg(fit.R, R) <= 1e-8
    np.testing.assert_allclose(fit.t, t, atol=1e-9)
    assert int(fit.rank) == 3 and not fit.degenerate


@given(seed=seeds)
def test_costs_vanish_at_closed_form_solution(seed):
    rng = rng_of(seed)
    _, _, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 8))
    fit = pg.relpose_closed_form(n1, d1, n2, d2)
    cost_r, cost_t = pg.plane_costs(fit.R[None], fit.t[None], n1, d1, n2, d2)
    assert cost_r.shape == (1, 8)
    assert cost_r.max() <= 1e-9 and cost_t.max() <= 1e-8


@given(seed=seeds)
def test_closed_form_is_the_two_solvers_combined(seed):
    rng = rng_of(seed)
    n1, n2 = unit_vectors(rng, (5,)), unit_vectors(rng, (5,))
    d1, d2 = rng.uniform(0.5, 4.0, (2, 5))
    w = rng.uniform(0.0, 2.0, 5)
    valid = np.array([True, True, False, True, True])
    R0, t0 = rotations(rng), translations(rng)
    fit = pg.relpose_closed_form(n1, d1, n2, d2, w, valid, R0=R0, t0=t0)
    rot = pg.relpose_rotation_from_normals(n1, n2, w, valid, R0=R0)
    tra = pg.relpose_translation_from_offsets(n2, d1, d2, w, valid, t0=t0)
    np.testing.assert_allclose(fit.R, rot.R, atol=1e-12)
    np.testing.assert_allclose(fit.t, tra.t, atol=1e-12)
    assert fit.rank == rot.rank and fit.degenerate == (rot.rank < 3)


@given(seed=seeds)
def test_padding_equals_dropping(seed):
    rng = rng_of(seed)
    _, _, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 6))
    keep = np.array([True, False, True, True, False, True])
    pad = lambda x: np.where(keep if x.ndim == 1 else keep[:, None], x, 0.0)
    a = pg.relpose_closed_form(pad(n1), pad(d1), pad(n2), pad(d2), valid=keep)
    b = pg.relpose_closed_form(n1[keep], d1[keep], n2[keep], d2[keep])
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t, atol=1e-12)


def test_closed_form_with_no_correspondence_returns_prior():
    R0, t0 = rotations(rng_of(0)), np.array([1.0, 2.0, 3.0])
    fit = pg.relpose_closed_form(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), R0=R0, t0=t0)
    np.testing.assert_array_equal(fit.R, R0)
    np.testing.assert_array_equal(fit.t, t0)
    assert bool(fit.degenerate)


def test_closed_form_with_all_rows_invalid_returns_prior():
    rng = rng_of(0)
    R0, t0 = rotations(rng), np.array([1.0, 2.0, 3.0])
    n = unit_vectors(rng, (3,))
    fit = pg.relpose_closed_form(n, np.ones(3), n, np.ones(3), valid=np.zeros(3, bool), R0=R0, t0=t0)
    np.testing.assert_array_equal(fit.R, R0)
    np.testing.assert_array_equal(fit.t, t0)
    assert int(fit.rank) == 0 and bool(fit.degenerate)


def test_float32_input_is_accepted():
    rng = rng_of(6)
    R, t, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 3))
    f32 = [x.astype(np.float32) for x in (n1, d1, n2, d2)]
    for fit in (pg.relpose_3pl(*f32), pg.relpose_closed_form(*f32, R0=np.eye(3, dtype=np.float32))):
        assert fit.R.dtype == np.float64
        np.testing.assert_allclose(fit.R, R, atol=1e-4)
        np.testing.assert_allclose(fit.t, t, atol=1e-4)


@pytest.mark.parametrize("M", [0, 1, 2, 4, 8])
def test_3pl_needs_exactly_three_correspondences(M):
    rng = rng_of(M)
    n = unit_vectors(rng, (M,))
    d = np.ones(M)
    with pytest.raises(ValueError, match="n1"):
        pg.relpose_3pl(n, d, n, d)


def _three():
    rng = rng_of(1)
    _, _, n1, d1, n2, d2 = _exact(rng, well_spread_normals(rng, 3))
    return dict(n1=n1, d1=d1, n2=n2, d2=d2)


def _bad_common(base):
    n1, d1 = base["n1"], base["d1"]
    nan_n, zero_n, long_n = n1.copy(), n1.copy(), n1.copy()
    nan_n[0, 0] = np.nan
    zero_n[1] = 0.0
    long_n[2] *= 1.001
    neg, zero, inf = d1.copy(), d1.copy(), d1.copy()
    neg[0], zero[1], inf[2] = -0.5, 0.0, np.inf
    return [
        ("n1", dict(base, n1=nan_n)),
        ("n1", dict(base, n1=zero_n)),
        ("n1", dict(base, n1=long_n)),
        ("n2", dict(base, n2=long_n)),
        ("d1", dict(base, d1=neg)),
        ("d1", dict(base, d1=zero)),
        ("d1", dict(base, d1=inf)),
        ("d2", dict(base, d2=neg)),
        ("R0", dict(base, R0=np.diag([1.0, -1.0, 1.0]))),
        ("R0", dict(base, R0=np.eye(3) * 1.01)),
        ("R0", dict(base, R0=np.eye(4))),
        ("t0", dict(base, t0=np.zeros(4))),
        ("t0", dict(base, t0=np.array([np.inf, 0.0, 0.0]))),
        ("rank_tol", dict(base, rank_tol=-1.0)),
        ("rank_tol", dict(base, rank_tol=np.nan)),
    ]


def _bad_3pl():
    base = _three()
    return _bad_common(base) + [
        ("n1", dict(base, n1=base["n1"][:, :2])),
        ("n2", dict(base, n2=base["n2"][:2])),
        ("d1", dict(base, d1=base["d1"][:2])),
        ("d2", dict(base, d2=np.ones((3, 2)))),
    ]


def _bad_closed_form():
    base = _three()
    return _bad_common(base) + [
        ("n1", dict(base, n1=base["n1"][:, :2])),
        ("n1", dict(base, n1=base["n1"][0])),
        ("n2", dict(base, n2=base["n2"][:2])),
        ("d1", dict(base, d1=base["d1"][:2])),
        ("weights", dict(base, weights=np.array([1.0, -1.0, 1.0]))),
        ("weights", dict(base, weights=np.ones(4))),
        ("valid", dict(base, valid=np.array([1, 0, 1]))),
        ("valid", dict(base, valid=np.ones(2, bool))),
    ]


ids = lambda x: x if isinstance(x, str) else ""


@pytest.mark.parametrize("name, kwargs", _bad_3pl(), ids=ids)
def test_3pl_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.relpose_3pl(**kwargs)


@pytest.mark.parametrize("name, kwargs", _bad_closed_form(), ids=ids)
def test_closed_form_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.relpose_closed_form(**kwargs)
