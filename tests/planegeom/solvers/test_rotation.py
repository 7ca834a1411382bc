"""Tests of planegeom.solvers.rotation: weighted Kabsch rotation from matched plane normals."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from tests.strategies import rng_of, rotations, seeds, unit_vectors, well_spread_normals


def _independent_normals(rng, M):
    """M unit normals of rank >= 2 (for M = 2: two normals at least ~25 degrees from (anti)parallel)."""
    if M >= 3:
        return well_spread_normals(rng, M)
    while True:
        n = unit_vectors(rng, (M,))
        if abs(n[0] @ n[1]) < 0.9:
            return n


def _small_rotation(rng, max_deg):
    angle = np.radians(rng.uniform(0.0, max_deg))
    return Rotation.from_rotvec(unit_vectors(rng) * angle).as_matrix()


def _noisy_problem(rng, M=6, noise_deg=3.0):
    R = rotations(rng)
    n1 = well_spread_normals(rng, M)
    n2 = n1 @ R.T
    n2 = np.stack([_small_rotation(rng, noise_deg) @ v for v in n2])
    w = rng.uniform(0.2, 2.0, M)
    return R, n1, n2, w


def _cost(R, n1, n2, w):
    return float(np.sum(w * np.sum((n1 @ R.T - n2) ** 2, axis=-1)))


def _is_rotation(R, tol=1e-9):
    eye = np.eye(3)
    return (np.abs(np.swapaxes(R, -1, -2) @ R - eye).max() <= tol) and np.all(np.linalg.det(R) > 0)


# --- recovery and optimality --------------------------------------------------------------------

@pytest.mark.parametrize("M", [2, 3, 8])
@given(seed=seeds)
def test_recovers_ground_truth_on_exact_data(M, seed):
    rng = rng_of(seed)
    R = rotations(rng)
    n1 = _independent_normals(rng, M)
    fit = pg.relpose_rotation_from_normals(n1, n1 @ R.T)
    assert pg.rotation_error_deg(fit.R, R) <= 1e-9
    assert fit.rank >= 2
    assert not fit.degenerate


@given(seed=seeds)
def test_prior_does_not_matter_when_rank_at_least_two(seed):
    rng = rng_of(seed)
    R, n1, n2, w = _noisy_problem(rng)
    a = pg.relpose_rotation_from_normals(n1, n2, w)
    b = pg.relpose_rotation_from_normals(n1, n2, w, R0=rotations(rng))
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)


@given(seed=seeds)
def test_is_weighted_least_squares_optimum(seed):
    """No rotation near the solution has a lower weighted cost sum_j w_j ||R n1_j - n2_j||^2."""
    rng = rng_of(seed)
    _, n1, n2, w = _noisy_problem(rng)
    R_hat = pg.relpose_rotation_from_normals(n1, n2, w).R
    best = _cost(R_hat, n1, n2, w)
    angles = np.geomspace(1e-4, np.radians(5.0), 50)
    perturb = Rotation.from_rotvec(unit_vectors(rng, (50,)) * angles[:, None]).as_matrix()
    for P in perturb:
        assert best <= _cost(P @ R_hat, n1, n2, w) + 1e-12


def test_is_a_proper_rotation_when_a_reflection_fits_better():
    """Mirrored normals are fitted best by a reflection; Kabsch must still return det +1."""
    rng = rng_of(5)
    n1 = well_spread_normals(rng, 5)
    n2 = n1 * np.array([1.0, 1.0, -1.0])
    fit = pg.relpose_rotation_from_normals(n1, n2)
    assert _is_rotation(fit.R)


# --- rank and degenerate sets ---------------------------------------------------------------------

def test_reports_rank():
    rng = rng_of(0)
    R = rotations(rng)
    a, b = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    cases = {
        3: well_spread_normals(rng, 4),
        2: np.stack([a, b, (a + b) / np.sqrt(2.0), -a]),
        1: np.stack([a, a, -a]),
    }
    for rank, n1 in cases.items():
        fit = pg.relpose_rotation_from_normals(n1, n1 @ R.T)
        assert int(fit.rank) == rank
        assert bool(fit.degenerate) == (rank < 2)


@pytest.mark.parametrize("signs", [(1, 1, 1), (1, -1, 1), (-1, 1, 1)], ids=["parallel", "antiparallel", "antiparallel-first"])
@given(seed=seeds)
def test_parallel_normals_give_smallest_change_of_prior(signs, seed):
    """Rank 1: R n1 = n2, and the rotation about the normal is the prior's (= one_plane_hypothesis)."""
    rng = rng_of(seed)
    R_true, R0 = rotations(rng, (2,))
    a = unit_vectors(rng)
    n1 = np.array(signs, float)[:, None] * a
    n2 = n1 @ R_true.T
    fit = pg.relpose_rotation_from_normals(n1, n2, R0=R0)
    assert int(fit.rank) == 1 and bool(fit.degenerate)
    np.testing.assert_allclose(fit.R @ a, R_true @ a, atol=1e-12)
    R_ref, _ = pg.one_plane_hypothesis(R0, np.zeros(3), a, 1.0, R_true @ a, 1.0)
    np.testing.assert_allclose(fit.R, R_ref, atol=1e-12)
    assert _is_rotation(fit.R)


@given(seed=seeds)
def test_no_valid_correspondence_returns_prior(seed):
    rng = rng_of(seed)
    R0 = rotations(rng)
    n1, n2 = unit_vectors(rng, (4,)), unit_vectors(rng, (4,))
    for kwargs in ({"valid": np.zeros(4, bool)}, {"weights": np.zeros(4)}):
        fit = pg.relpose_rotation_from_normals(n1, n2, R0=R0, **kwargs)
        np.testing.assert_array_equal(fit.R, R0)
        assert int(fit.rank) == 0 and bool(fit.degenerate)


def test_empty_set_returns_prior():
    R0 = rotations(rng_of(1))
    fit = pg.relpose_rotation_from_normals(np.zeros((0, 3)), np.zeros((0, 3)), R0=R0)
    np.testing.assert_array_equal(fit.R, R0)
    assert int(fit.rank) == 0 and bool(fit.degenerate)


@given(seed=seeds)
def test_never_nan_on_degenerate_inputs(seed):
    rng = rng_of(seed)
    a = unit_vectors(rng)
    b = unit_vectors(rng)
    R0 = rotations(rng)
    cases = [
        (np.stack([a, a]), np.stack([b, b]), None),            # parallel, arbitrary target
        (np.stack([a, -a]), np.stack([b, -b]), None),          # antiparallel
        (np.stack([a, -a]), np.stack([b, b]), None),           # inconsistent antiparallel
        (np.stack([a]), np.stack([-(R0 @ a)]), None),          # target opposite to R0 n1
        (unit_vectors(rng, (3,)), unit_vectors(rng, (3,)), np.zeros(3)),
        (unit_vectors(rng, (3,)), unit_vectors(rng, (3,)), np.array([1.0, 0.0, 0.0])),
    ]
    for n1, n2, w in cases:
        fit = pg.relpose_rotation_from_normals(n1, n2, w, R0=R0)
        assert np.all(np.isfinite(fit.R))
        assert _is_rotation(fit.R)


# --- masks, weights, batching, invariance -----------------------------------------------------------

@given(seed=seeds)
def test_valid_mask_equals_dropping_rows(seed):
    rng = rng_of(seed)
    _, n1, n2, w = _noisy_problem(rng, M=7)
    keep = np.array([True, False, True, True, False, True, True])
    R0 = rotations(rng)
    # padding rows are zeros, as in the official zero-padded sequences
    n1p, n2p = np.where(keep[:, None], n1, 0.0), np.where(keep[:, None], n2, 0.0)
    a = pg.relpose_rotation_from_normals(n1p, n2p, w, valid=keep, R0=R0)
    b = pg.relpose_rotation_from_normals(n1[keep], n2[keep], w[keep], R0=R0)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    assert a.rank == b.rank


@given(seed=seeds)
def test_zero_weights_equal_dropping_rows(seed):
    rng = rng_of(seed)
    _, n1, n2, w = _noisy_problem(rng, M=6)
    w[[1, 4]] = 0.0
    keep = w > 0
    a = pg.relpose_rotation_from_normals(n1, n2, w)
    b = pg.relpose_rotation_from_normals(n1[keep], n2[keep], w[keep])
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    assert a.rank == b.rank


@given(seed=seeds)
def test_batching_equals_loop(seed):
    rng = rng_of(seed)
    M = 4
    n1 = unit_vectors(rng, (2, 3, M))
    n2 = unit_vectors(rng, (2, 3, M))
    n1[0, 1] = n1[0, 1, :1]          # a rank-1 item inside the batch
    n2[0, 1] = n2[0, 1, :1]
    w = rng.uniform(0.0, 1.0, (2, 3, M))
    valid = rng.random((2, 3, M)) < 0.8
    R0 = rotations(rng, (2, 3))
    fit = pg.relpose_rotation_from_normals(n1, n2, w, valid, R0=R0)
    assert fit.R.shape == (2, 3, 3, 3) and fit.rank.shape == (2, 3) and fit.degenerate.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            one = pg.relpose_rotation_from_normals(n1[i, j], n2[i, j], w[i, j], valid[i, j], R0=R0[i, j])
            np.testing.assert_allclose(fit.R[i, j], one.R, atol=1e-12)
            assert fit.rank[i, j] == one.rank and fit.degenerate[i, j] == one.degenerate


def test_prior_broadcasts_over_batch():
    rng = rng_of(3)
    n1 = unit_vectors(rng, (4, 1))
    n2 = unit_vectors(rng, (4, 1))
    R0 = rotations(rng)
    fit = pg.relpose_rotation_from_normals(n1, n2, R0=R0)
    assert fit.R.shape == (4, 3, 3)
    for k in range(4):
        np.testing.assert_allclose(fit.R[k], pg.relpose_rotation_from_normals(n1[k], n2[k], R0=R0).R, atol=1e-12)


@given(seed=seeds)
def test_rotating_view_two_left_multiplies_the_result(seed):
    rng = rng_of(seed)
    _, n1, n2, w = _noisy_problem(rng)
    G = rotations(rng)
    R = pg.relpose_rotation_from_normals(n1, n2, w).R
    R_g = pg.relpose_rotation_from_normals(n1, n2 @ G.T, w).R
    np.testing.assert_allclose(R_g, G @ R, atol=1e-10)


@given(seed=seeds)
def test_rank_one_result_is_equivariant_with_the_prior(seed):
    rng = rng_of(seed)
    G, R0 = rotations(rng, (2,))
    a, b = unit_vectors(rng, (2,))
    n1, n2 = np.stack([a, -a]), np.stack([b, -b])
    R = pg.relpose_rotation_from_normals(n1, n2, R0=R0).R
    R_g = pg.relpose_rotation_from_normals(n1, n2 @ G.T, R0=G @ R0).R
    np.testing.assert_allclose(R_g, G @ R, atol=1e-10)


def test_float32_input_is_accepted():
    rng = rng_of(11)
    R, n1, n2, w = _noisy_problem(rng)
    ref = pg.relpose_rotation_from_normals(n1, n2, w, R0=R)
    fit = pg.relpose_rotation_from_normals(n1.astype(np.float32), n2.astype(np.float32), w.astype(np.float32),
                                           R0=R.astype(np.float32))
    assert fit.R.dtype == np.float64
    np.testing.assert_allclose(fit.R, ref.R, atol=1e-5)


# --- bad input --------------------------------------------------------------------------------------

def _good():
    rng = rng_of(2)
    n1 = well_spread_normals(rng, 4)
    return n1, n1 @ rotations(rng).T


def _bad_cases():
    n1, n2 = _good()
    nan, zero, long = n1.copy(), n1.copy(), n1.copy()
    nan[1, 0] = np.nan
    zero[2] = 0.0
    long[0] *= 1.01
    inf2 = n2.copy()
    inf2[0, 2] = np.inf
    notortho = np.eye(3) + 0.01
    reflection = np.diag([1.0, 1.0, -1.0])
    return [
        ("n1", dict(n1=n1[:, :2], n2=n2)),
        ("n1", dict(n1=n1[0], n2=n2[0])),
        ("n2", dict(n1=n1, n2=n2[:3])),
        ("n1", dict(n1=nan, n2=n2)),
        ("n2", dict(n1=n1, n2=inf2)),
        ("n1", dict(n1=zero, n2=n2)),
        ("n1", dict(n1=long, n2=n2)),
        ("n2", dict(n1=n1, n2=long @ np.eye(3))),
        ("n1", dict(n1=np.array([["a", "b", "c"]] * 4), n2=n2)),
        ("weights", dict(n1=n1, n2=n2, weights=np.array([1.0, -1.0, 1.0, 1.0]))),
        ("weights", dict(n1=n1, n2=n2, weights=np.array([1.0, np.nan, 1.0, 1.0]))),
        ("weights", dict(n1=n1, n2=n2, weights=np.ones(5))),
        ("valid", dict(n1=n1, n2=n2, valid=np.ones(4, int))),
        ("valid", dict(n1=n1, n2=n2, valid=np.ones(5, bool))),
        ("R0", dict(n1=n1, n2=n2, R0=notortho)),
        ("R0", dict(n1=n1, n2=n2, R0=reflection)),
        ("R0", dict(n1=n1, n2=n2, R0=np.eye(3)[:, :2])),
        ("R0", dict(n1=n1, n2=n2, R0=np.full((3, 3), np.nan))),
        ("rank_tol", dict(n1=n1, n2=n2, rank_tol=0.0)),
        ("rank_tol", dict(n1=n1, n2=n2, rank_tol=-0.1)),
        ("rank_tol", dict(n1=n1, n2=n2, rank_tol=np.nan)),
    ]


@pytest.mark.parametrize("name, kwargs", _bad_cases(), ids=lambda x: x if isinstance(x, str) else "")
def test_bad_input_raises_value_error_naming_argument(name, kwargs):
    with pytest.raises(ValueError, match=name):
        pg.relpose_rotation_from_normals(**kwargs)
