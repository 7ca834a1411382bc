"""Nume-Ref-II: analytic Jacobian, zero residual at ground truth, recovery, degenerate sets, bad input."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
import planegeom.synth
from planegeom.nume_ref_2 import NumeRef2Options, grouped_huber, nume_ref_2, residuals_and_jacobian
from tests.strategies import exact_correspondences, rng_of, rotations, seeds


def _perturb(rng, R, t, deg=6.0, metres=0.3):
    axis = rng.standard_normal(3)
    return Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix() @ R, t + rng.normal(0, metres, 3)


@given(seeds)
def test_jacobian_matches_central_differences(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, int(rng.integers(1, 7)))
    R0, t0 = _perturb(rng, R, t)
    x = np.concatenate([rng.normal(0, 0.3, 3), t + rng.normal(0, 0.5, 3)])
    for w in (0.0, 0.8):
        _, J = residuals_and_jacobian(x, R0, t0, n1, d1, n2, d2, w)
        h = 1e-6
        Jn = np.stack([(residuals_and_jacobian(x + h * e, R0, t0, n1, d1, n2, d2, w)[0]
                        - residuals_and_jacobian(x - h * e, R0, t0, n1, d1, n2, d2, w)[0]) / (2 * h) for e in np.eye(6)], axis=1)
        np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_jacobian_near_zero_rotation_uses_the_series():
    rng = rng_of(1)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 4)
    x = np.concatenate([np.full(3, 1e-6), t])
    _, J = residuals_and_jacobian(x, R, t, n1, d1, n2, d2, 1.0)
    h = 1e-7
    Jn = np.stack([(residuals_and_jacobian(x + h * e, R, t, n1, d1, n2, d2, 1.0)[0]
                    - residuals_and_jacobian(x - h * e, R, t, n1, d1, n2, d2, 1.0)[0]) / (2 * h) for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, Jn, atol=1e-6)


@given(seeds)
def test_zero_residual_and_gradient_at_ground_truth(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 5)
    r, J = residuals_and_jacobian(np.concatenate([np.zeros(3), t]), R, t, n1, d1, n2, d2, 1.0)
    np.testing.assert_allclose(r, 0.0, atol=1e-12)
    np.testing.assert_allclose(J.T @ r, 0.0, atol=1e-12)
    res = nume_ref_2(R, t, n1, d1, n2, d2)
    assert pg.rotation_error_deg(res.R, R) < 1e-9 and pg.translation_error_m(res.t, t) < 1e-9


@given(seeds)
def test_recovers_ground_truth_without_prior(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 6)
    if np.linalg.svd(n2, compute_uv=False)[-1] < 0.2:
        return  # poorly conditioned normals: covered by the degenerate tests
    R0, t0 = _perturb(rng, R, t)
    res = nume_ref_2(R0, t0, n1, d1, n2, d2, NumeRef2Options(rot_prior_weight=0.0))
    assert res.status >= 1
    assert pg.rotation_error_deg(res.R, R) < 1e-6 and pg.translation_error_m(res.t, t) < 1e-6


def test_prior_pulls_towards_the_initial_rotation():
    rng = rng_of(2)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 6)
    R0, t0 = _perturb(rng, R, t, deg=10.0)
    free = nume_ref_2(R0, t0, n1, d1, n2, d2, NumeRef2Options(rot_prior_weight=0.0))
    strong = nume_ref_2(R0, t0, n1, d1, n2, d2, NumeRef2Options(rot_prior_weight=100.0))
    assert pg.rotation_error_deg(strong.R, R0) < pg.rotation_error_deg(free.R, R0)


def test_no_correspondence_returns_the_initial_pose():
    R0, t0 = rotations(rng_of(3)), np.array([0.1, 0.2, 0.3])
    res = nume_ref_2(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert res.status == -1 and res.nfev == 0


@pytest.mark.parametrize("M", [1, 2])
def test_unobservable_translation_keeps_the_initial_value(M):
    rng = rng_of(4 + M)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
    R0, t0 = _perturb(rng, R, t)
    res = nume_ref_2(R0, t0, n1, d1, n2, d2)
    np.testing.assert_allclose(res.R.T @ res.R, np.eye(3), atol=1e-12)
    # with M normals, the translation may move only within the span of the warped normals
    null = np.linalg.svd(n1 @ res.R.T)[2][M:]
    np.testing.assert_allclose(null @ (res.t - t0), 0.0, atol=1e-9)


def test_parallel_normals_stay_proper():
    n = np.tile([0.0, 0.0, 1.0], (3, 1))
    res = nume_ref_2(np.eye(3), np.zeros(3), n, np.array([1.0, 2.0, 3.0]), n, np.array([1.5, 2.5, 3.5]))
    np.testing.assert_allclose(res.R, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(res.t, [0.0, 0.0, 0.5], atol=1e-9)


@given(seeds)
def test_invariant_to_rotating_view_two(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 5)
    n2 = n2 + rng.normal(0, 0.02, n2.shape)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    R0, t0 = _perturb(rng, R, t)
    G = rotations(rng)
    tight = NumeRef2Options(ftol=1e-14, xtol=1e-14, gtol=1e-14, max_nfev=500)  # compare optima, not stopping points
    a = nume_ref_2(R0, t0, n1, d1, n2, d2, tight)
    b = nume_ref_2(G @ R0, G @ t0, n1, d1, n2 @ G.T, d2, tight)
    # Near a minimum the cost is flat to second order, so the optimum is located only to about
    # sqrt(machine epsilon) of the cost's scale: 1e-6 bounds that, far below any real frame dependence
    # (the per-component Huber loss this replaced differed by 1e-2 here).
    np.testing.assert_allclose(b.R, G @ a.R, atol=1e-6)
    np.testing.assert_allclose(b.t, G @ a.t, atol=1e-6)


def test_float32_input_is_accepted():
    rng = rng_of(6)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 4)
    res = nume_ref_2(*(np.asarray(x, np.float32) for x in (R, t, n1, d1, n2, d2)))
    assert res.R.dtype == np.float64 and pg.rotation_error_deg(res.R, R) < 1e-3


@pytest.mark.parametrize("kw, match", [
    (dict(R0=np.diag([1.0, 1.0, -1.0])), "R0"),
    (dict(R0=np.eye(3) * 1.1), "R0"),
    (dict(t0=np.array([0.0, np.nan, 0.0])), "t0"),
    (dict(t0=np.zeros(2)), "t0"),
    (dict(n1=np.zeros((2, 3))), "n1"),
    (dict(d2=np.array([1.0, -1.0])), "d2"),
    (dict(d1=np.array([1.0])), "d1"),
    (dict(R0=np.broadcast_to(np.eye(3), (2, 3, 3))), "R0"),
])
def test_bad_input(kw, match):
    args = dict(R0=np.eye(3), t0=np.zeros(3), n1=np.tile([0.0, 0.0, 1.0], (2, 1)), d1=np.ones(2),
                n2=np.tile([0.0, 0.0, 1.0], (2, 1)), d2=np.ones(2))
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        nume_ref_2(**args)


@pytest.mark.parametrize("kw", [dict(huber_delta_m=0.0), dict(rot_prior_weight=-1.0), dict(max_nfev=0),
                                dict(max_nfev=2.5), dict(ftol=np.nan)])
def test_bad_options(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        NumeRef2Options(**kw)


def test_options_type_is_checked():
    with pytest.raises(ValueError, match="options"):
        nume_ref_2(np.eye(3), np.zeros(3), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), options={})


@given(seeds)
def test_grouped_huber_is_the_huber_of_group_norms_with_exact_derivative(seed):

    rng = rng_of(seed)
    z = rng.uniform(0, 3, 12) ** 2 * (rng.random(12) < 0.8)
    out = grouped_huber(z)
    zg = z.reshape(-1, 3).sum(axis=1)
    huber = np.where(zg <= 1, zg, 2 * np.sqrt(zg) - 1)
    np.testing.assert_allclose(out[0].sum(), huber.sum(), rtol=1e-12)
    total = lambda zz: grouped_huber(zz)[0].sum()
    h = 1e-7
    for i in range(12):
        e = np.zeros(12)
        e[i] = h
        if abs(zg[i // 3] - 1) > 1e-3:  # away from the kink
            np.testing.assert_allclose(out[1, i], (total(z + e) - total(np.maximum(z - e, 0))) / (z[i] + h - max(z[i] - h, 0)), rtol=1e-5)


def test_memory_is_linear_in_the_number_of_matches():
    # A full SVD of the (M, 3) warped normals built an M x M matrix (200 MB at M = 5000).
    import tracemalloc

    P = pg.synth.random_pairs(1, pg.synth.RandomPairsConfig(num_planes=5000, normal_noise_deg=1.0), seed=0)
    tracemalloc.start()
    try:
        pg.nume_ref_2(P.R0[0], P.t0[0], P.n1[0], P.d1[0], P.n2[0], P.d2[0])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40e6, f"{peak / 1e6:.0f} MB for 5000 matches"
