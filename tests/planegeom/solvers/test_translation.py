"""Tests of planegeom.solvers.translation: least squares on the plane offset equations n2 . t = d2 - d1."""

import numpy as np
import pytest
from hypothesis import given

import planegeom as pg
from tests.strategies import rng_of, seeds, translations, unit_vectors, well_spread_normals


def _offsets_for(rng, n2, t):
    """Positive (d1, d2) with d2 = d1 + n2 . t exactly."""
    s = n2 @ t
    d1 = np.abs(s) + rng.uniform(0.5, 5.0, s.shape)
    return d1, d1 + s


def _normals_of_rank(rng, rank, M=6):
    """(normals (M, 3), orthonormal basis (3, 3-rank) of the unobservable directions)."""
    if rank == 3:
        return well_spread_normals(rng, M), np.zeros((3, 0))
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if rank == 2:
        ang = rng.uniform(0, 2 * np.pi, M)
        ang[1] = ang[0] + np.pi / 2  # keep the set well spread in its plane
        n = np.cos(ang)[:, None] * Q[:, 0] + np.sin(ang)[:, None] * Q[:, 1]
        return n, Q[:, 2:]
    signs = np.where(rng.random(M) < 0.5, -1.0, 1.0)
    return signs[:, None] * Q[:, 0], Q[:, 1:]


def _objective(t, n2, d1, d2, w):
    return float(np.sum(w * (n2 @ t - (d2 - d1)) ** 2))


@given(seed=seeds)
def test_exact_recovery_with_rank_three_normals(seed):
    rng = rng_of(seed)
    t = translations(rng)
    n2 = well_spread_normals(rng, 5)
    d1, d2 = _offsets_for(rng, n2, t)
    fit = pg.relpose_translation_from_offsets(n2, d1, d2, t0=translations(rng))
    np.testing.assert_allclose(fit.t, t, atol=1e-9)
    assert int(fit.rank) == 3


@pytest.mark.parametrize("rank", [2, 1])
@given(seed=seeds)
def test_low_rank_keeps_prior_along_unobservable_directions(rank, seed):
    rng = rng_of(seed)
    t, t0 = translations(rng), translations(rng)
    n2, null = _normals_of_rank(rng, rank)
    d1, d2 = _offsets_for(rng, n2, t)
    w = rng.uniform(0.5, 2.0, len(d1))
    fit = pg.relpose_translation_from_offsets(n2, d1, d2, w, t0=t0)
    assert int(fit.rank) == rank
    np.testing.assert_allclose((fit.t - t0) @ null, 0.0, atol=1e-12)
    np.testing.assert_allclose(n2 @ fit.t, d2 - d1, atol=1e-9)


def test_reported_rank_and_singular_values():
    rng = rng_of(4)
    for rank in (3, 2, 1):
        n2, _ = _normals_of_rank(rng, rank)
        w = rng.uniform(0.5, 2.0, len(n2))
        d1, d2 = _offsets_for(rng, n2, translations(rng))
        fit = pg.relpose_translation_from_offsets(n2, d1, d2, w)
        assert int(fit.rank) == rank
        sv = np.linalg.svd(np.sqrt(w)[:, None] * n2, compute_uv=False)
        np.testing.assert_allclose(fit.singular_values[:rank], sv[:rank], rtol=1e-10)
        # the values come from the eigenvalues of sum w n n^T, so a zero singular value is only
        # resolved to about sqrt(machine eps) * sigma_max
        assert np.all(fit.singular_values[rank:] <= 1e-7 * sv[0])
        assert np.all(np.diff(fit.singular_values) <= 0)
    n2 = unit_vectors(rng, (3,))
    fit = pg.relpose_translation_from_offsets(n2, np.ones(3), np.ones(3), valid=np.zeros(3, bool), t0=[1.0, 2.0, 3.0])
    assert int(fit.rank) == 0
    np.testing.assert_array_equal(fit.t, [1.0, 2.0, 3.0])


@pytest.mark.parametrize("rank", [3, 2, 1])
@given(seed=seeds)
def test_zero_residual_at_ground_truth(rank, seed):
    """On exact data the residuals vanish at the solution, and a prior at the ground truth is kept."""
    rng = rng_of(seed)
    t = translations(rng)
    n2, _ = _normals_of_rank(rng, rank)
    d1, d2 = _offsets_for(rng, n2, t)
    np.testing.assert_allclose(n2 @ t - (d2 - d1), 0.0, atol=1e-12)
    fit = pg.relpose_translation_from_offsets(n2, d1, d2, t0=t)
    np.testing.assert_allclose(fit.t, t, atol=1e-12)
    np.testing.assert_allclose(n2 @ fit.t - (d2 - d1), 0.0, atol=1e-12)


@given(seed=seeds)
def test_matches_lstsq_on_weighted_rank_three_data(seed):
    rng = rng_of(seed)
    t = translations(rng)
    n2 = well_spread_normals(rng, 7)
    d1, d2 = _offsets_for(rng, n2, t)
    d2 = d2 + rng.normal(0.0, 0.1, d2.shape)
    d2 = np.maximum(d2, 0.05)
    w = rng.uniform(0.1, 3.0, 7)
    sw = np.sqrt(w)
    ref, *_ = np.linalg.lstsq(sw[:, None] * n2, sw * (d2 - d1), rcond=None)
    fit = pg.relpose_translation_from_offsets(n2, d1, d2, w, t0=translations(rng))
    np.testing.assert_allclose(fit.t, ref, atol=1e-10)


@pytest.mark.parametrize("rank", [3, 2])
@given(seed=seeds)
def test_gradient_of_objective_vanishes_at_solution(rank, seed):
    rng = rng_of(seed)
    n2, _ = _normals_of_rank(rng, rank, M=7)
    d1, d2 = _offsets_for(rng, n2, translations(rng))
    d2 = np.maximum(d2 + rng.normal(0.0, 0.1, d2.shape), 0.05)
    w = rng.uniform(0.1, 3.0, 7)
    t_hat = pg.relpose_translation_from_offsets(n2, d1, d2, w, t0=translations(rng)).t
    h = 1e-4
    grad = np.array([(_objective(t_hat + h * e, n2, d1, d2, w) - _objective(t_hat - h * e, n2, d1, d2, w)) / (2 * h)
                     for e in np.eye(3)])
    # the gradient of a quadratic has entries of order sum(w); 1e-7 of it is far below any real error
    assert np.abs(grad).max() <= 1e-7 * w.sum()
    assert _objective(t_hat, n2, d1, d2, w) <= min(
        _objective(t_hat + 1e-3 * u, n2, d1, d2, w) for u in unit_vectors(rng, (20,))) + 1e-12


@given(seed=seeds)
def test_valid_mask_and_zero_weights_equal_dropping_rows(seed):
    rng = rng_of(seed)
    n2 = well_spread_normals(rng, 6)
    d1, d2 = _offsets_for(rng, n2, translations(rng))
    d2 = np.maximum(d2 + rng.normal(0.0, 0.1, 6), 0.05)
    w = rng.uniform(0.1, 3.0, 6)
    keep = np.array([True, True, False, True, False, True])
    t0 = translations(rng)
    ref = pg.relpose_translation_from_offsets(n2[keep], d1[keep], d2[keep], w[keep], t0=t0)
    padded = pg.relpose_translation_from_offsets(np.where(keep[:, None], n2, 0.0), np.where(keep, d1, 0.0),
                                                 np.where(keep, d2, 0.0), w, keep, t0=t0)
    zero_w = pg.relpose_translation_from_offsets(n2, d1, d2, np.where(keep, w, 0.0), t0=t0)
    for fit in (padded, zero_w):
        np.testing.assert_allclose(fit.t, ref.t, atol=1e-12)
        assert fit.rank == ref.rank


@given(seed=seeds)
def test_batching_equals_loop(seed):
    rng = rng_of(seed)
    n2 = unit_vectors(rng, (3, 2, 4))
    n2[1, 0] = n2[1, 0, :1]  # a rank-1 item
    d1 = rng.uniform(0.5, 3.0, (3, 2, 4))
    d2 = rng.uniform(0.5, 3.0, (3, 2, 4))
    w = rng.uniform(0.0, 1.0, (3, 2, 4))
    t0 = translations(rng, (3, 2))
    fit = pg.relpose_translation_from_offsets(n2, d1, d2, w, t0=t0)
    assert fit.t.shape == (3, 2, 3) and fit.rank.shape == (3, 2) and fit.singular_values.shape == (3, 2, 3)
    for i in range(3):
        for j in range(2):
            one = pg.relpose_translation_from_offsets(n2[i, j], d1[i, j], d2[i, j], w[i, j], t0=t0[i, j])
            np.testing.assert_allclose(fit.t[i, j], one.t, atol=1e-12)
            assert fit.rank[i, j] == one.rank


def test_float32_input_is_accepted():
    rng = rng_of(8)
    t = translations(rng)
    n2 = well_spread_normals(rng, 5)
    d1, d2 = _offsets_for(rng, n2, t)
    fit = pg.relpose_translation_from_offsets(*(x.astype(np.float32) for x in (n2, d1, d2)),
                                              np.ones(5, np.float32), t0=np.zeros(3, np.float32))
    assert fit.t.dtype == np.float64
    np.testing.assert_allclose(fit.t, t, atol=1e-4)


def _bad_cases():
    rng = rng_of(2)
    n2 = well_spread_normals(rng, 4)
    d1, d2 = _offsets_for(rng, n2, translations(rng))
    nan_n, zero_n, long_n = n2.copy(), n2.copy(), n2.copy()
    nan_n[0, 1] = np.nan
    zero_n[1] = 0.0
    long_n[3] *= 0.98
    neg, zero, inf = d1.copy(), d2.copy(), d1.copy()
    neg[0] = -1.0
    zero[2] = 0.0
    inf[1] = np.inf
    base = dict(n2=n2, d1=d1, d2=d2)
    return [
        ("n2", dict(base, n2=n2[:, :2])),
        ("n2", dict(base, n2=n2[0])),
        ("n2", dict(base, n2=nan_n)),
        ("n2", dict(base, n2=zero_n)),
        ("n2", dict(base, n2=long_n)),
        ("d1", dict(base, d1=d1[:3])),
        ("d2", dict(base, d2=d2[:3])),
        ("d1", dict(base, d1=neg)),
        ("d2", dict(base, d2=zero)),
        ("d1", dict(base, d1=inf)),
        ("d2", dict(base, d2=np.full(4, np.nan))),
        ("weights", dict(base, weights=-np.ones(4))),
        ("weights", dict(base, weights=np.ones(3))),
        ("weights", dict(base, weights=np.full(4, np.inf))),
        ("valid", dict(base, valid=np.ones(4))),
        ("valid", dict(base, valid=np.ones(2, bool))),
        ("t0", dict(base, t0=np.zeros(2))),
        ("t0", dict(base, t0=np.array([0.0, np.nan, 0.0]))),
        ("rank_tol", dict(base, rank_tol=0.0)),
        ("rank_tol", dict(base, rank_tol="x")),
    ]


@pytest.mark.parametrize("name, kwargs", _bad_cases(), ids=lambda x: x if isinstance(x, str) else "")
def test_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.relpose_translation_from_offsets(**kwargs)
