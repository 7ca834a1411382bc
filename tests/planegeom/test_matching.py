"""Tests of planegeom.matching: geometric distances and affinity, Sinkhorn with a dustbin, mutual matches."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp

from planegeom.matching import EXP_DOMAIN_SPAN, assignment_pairs, geometric_affinity, geometric_distances, mutual_matches, sinkhorn
from tests.strategies import exact_correspondences, offsets, rng_of, rotations, seeds, translations, unit_vectors

I3 = np.eye(3)


def random_views(rng, K1, K2, batch=()):
    n1, d1 = unit_vectors(rng, tuple(batch) + (K1,)), offsets(rng, tuple(batch) + (K1,))
    n2, d2 = unit_vectors(rng, tuple(batch) + (K2,)), offsets(rng, tuple(batch) + (K2,))
    return n1, d1, n2, d2


def naive_distances(n1, d1, n2, d2, R, t, max_offset=5.0, eps=0.0):
    """The official definition pair by pair: warp the foot point, d1w = |P1w|, n1w = P1w / |P1w|."""
    K1, K2 = len(d1), len(d2)
    angle, offset = np.zeros((K1, K2)), np.zeros((K1, K2))
    for i in range(K1):
        nw = R @ n1[i]
        s = (d1[i] + nw @ t) * (d1[i] / (d1[i] + eps)) ** 2
        foot = s * nw
        d1w = np.linalg.norm(foot)
        n1w = foot / d1w
        for j in range(K2):
            angle[i, j] = np.degrees(np.arccos(np.clip(nw @ n2[j], -1.0, 1.0)))
            diff = abs(d1w - d2[j]) if n1w @ n2[j] >= 0 else d1w + d2[j]
            offset[i, j] = min(max(diff, 1e-10), max_offset)
    return angle, offset


def reference_sinkhorn(S, alpha, iters, lse=logsumexp):
    """The official log_optimal_transport (no masks), written with scipy's logsumexp (or ``lse``), for
    exactly ``iters`` iterations."""
    K1, K2 = S.shape
    Z = np.full((K1 + 1, K2 + 1), float(alpha))
    Z[:K1, :K2] = S
    norm = -np.log(K1 + K2)
    log_mu = np.append(np.full(K1, norm), np.log(K2) + norm)
    log_nu = np.append(np.full(K2, norm), np.log(K1) + norm)
    u, v = np.zeros(K1 + 1), np.zeros(K2 + 1)
    for _ in range(iters):
        u = log_mu - lse(Z + v[None, :], axis=1)
        v = log_nu - lse(Z + u[:, None], axis=0)
    return Z + u[:, None] + v[None, :] - norm


def assert_marginals(logP, K1, K2, atol):
    P = np.exp(logP)
    np.testing.assert_allclose(P[:K1].sum(axis=-1), 1.0, atol=atol)
    np.testing.assert_allclose(P[:, :K2].sum(axis=-2), 1.0, atol=atol)
    np.testing.assert_allclose(P[K1].sum(), K2, atol=atol * max(K2, 1))
    np.testing.assert_allclose(P[:, K2].sum(), K1, atol=atol * max(K1, 1))


# ----------------------------------------------------------------------------- geometric distances


@given(seeds)
def test_distances_match_naive_definition(seed):
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(1, 6)), int(rng.integers(1, 6))
    n1, d1, n2, d2 = random_views(rng, K1, K2)
    R, t = rotations(rng), translations(rng)
    for eps, max_offset in ((0.0, 5.0), (1e-5, 2.0)):
        angle, offset = geometric_distances(n1, d1, n2, d2, R, t, max_offset=max_offset, offset_eps=eps)
        assert angle.shape == offset.shape == (K1, K2)
        ref_angle, ref_offset = naive_distances(n1, d1, n2, d2, R, t, max_offset, eps)
        np.testing.assert_allclose(angle, ref_angle, atol=1e-7)
        np.testing.assert_allclose(offset, ref_offset, rtol=1e-12, atol=1e-12)
        assert np.all((angle >= 0) & (angle <= 180))
        assert np.all((offset >= 1e-10) & (offset <= max_offset))


@given(seeds)
def test_offset_rule_by_case(seed):
    """With s the signed warped offset and c = cos(angle): |s - d2| when c >= 0, |s + d2| when c < 0."""
    rng = rng_of(seed)
    n1, d1, n2, d2 = random_views(rng, 6, 6)
    R, t = rotations(rng), translations(rng)
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t, max_offset=1e9)
    nw = n1 @ R.T
    s = (d1 + nw @ t)[:, None]
    cos = nw @ n2.T
    expected = np.where(cos >= 0, np.abs(s - d2[None]), np.abs(s + d2[None]))
    np.testing.assert_allclose(offset, np.maximum(expected, 1e-10), rtol=1e-12, atol=1e-12)


@given(seeds)
def test_distances_vanish_for_exact_matches(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 5)
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t)
    np.testing.assert_allclose(np.diag(angle), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.diag(offset), 1e-10, atol=1e-9)


def test_distances_known_values_and_clamp():
    n = np.array([[0.0, 0.0, 1.0]])
    angle, offset = geometric_distances(n, [1.0], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]],
                                        [2.0, 1.0, 9.0], I3, [0.0, 0.0, 0.5])
    np.testing.assert_allclose(angle, [[0.0, 90.0, 180.0]], atol=1e-12)
    np.testing.assert_allclose(offset, [[0.5, 0.5, 5.0]], atol=1e-12)  # 1.5 + 9 is clamped to 5
    _, offset = geometric_distances(n, [2.0], n, [2.0], I3, np.zeros(3))
    np.testing.assert_array_equal(offset, [[1e-10]])


@given(seeds)
def test_distances_batched_equals_loop(seed):
    rng = rng_of(seed)
    n1, d1, n2, d2 = random_views(rng, 3, 4, batch=(2,))
    R, t = rotations(rng, (2,)), translations(rng, (2,))
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t, offset_eps=1e-5)
    assert angle.shape == (2, 3, 4)
    for b in range(2):
        a, o = geometric_distances(n1[b], d1[b], n2[b], d2[b], R[b], t[b], offset_eps=1e-5)
        np.testing.assert_allclose(angle[b], a, atol=1e-12)
        np.testing.assert_allclose(offset[b], o, atol=1e-12)
    # One set of planes under several poses.
    angle, _ = geometric_distances(n1[0], d1[0], n2[0], d2[0], R, t)
    assert angle.shape == (2, 3, 4)


@given(seeds)
def test_affinity_default_and_custom_weights(seed):
    rng = rng_of(seed)
    n1, d1, n2, d2 = random_views(rng, 4, 3)
    R, t = rotations(rng), translations(rng)
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t)
    np.testing.assert_allclose(geometric_affinity(n1, d1, n2, d2, R, t), -angle / 8.0 - offset / 4.0, atol=1e-12)
    S = geometric_affinity(n1, d1, n2, d2, R, t, normal_weight=0.5, offset_weight=0.0, max_offset=1.0,
                           offset_eps=1e-5)
    angle, _ = geometric_distances(n1, d1, n2, d2, R, t, max_offset=1.0, offset_eps=1e-5)
    np.testing.assert_allclose(S, -0.5 * angle, atol=1e-12)


def test_distances_float32_accepted():
    rng = rng_of(0)
    n1, d1, n2, d2 = (x.astype(np.float32) for x in random_views(rng, 2, 3))
    angle, offset = geometric_distances(n1, d1, n2, d2, rotations(rng).astype(np.float32), np.zeros(3, np.float32))
    assert angle.dtype == np.float64 and offset.dtype == np.float64
    assert geometric_affinity(n1, d1, n2, d2, I3.astype(np.float32), np.zeros(3, np.float32)).shape == (2, 3)


# ----------------------------------------------------------------------------- sinkhorn


@settings(max_examples=20)  # Sinkhorn iterations dominate the run time
@given(seeds)
def test_sinkhorn_matches_reference(seed):
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(1, 7)), int(rng.integers(1, 7))
    S, alpha = 2.0 * rng.standard_normal((K1, K2)), rng.standard_normal()
    logP = sinkhorn(S, alpha)
    assert logP.shape == (K1 + 1, K2 + 1)
    np.testing.assert_allclose(logP, reference_sinkhorn(S, alpha, 200), atol=1e-11)  # the default is 200
    np.testing.assert_allclose(sinkhorn(S, alpha, 7), reference_sinkhorn(S, alpha, 7), atol=1e-11)


def _lse_like_sinkhorn(x, axis):
    """The log-sum-exp steps of ``sinkhorn`` on inputs without padding (to compare bytes)."""
    m = np.max(x, axis=axis, keepdims=True)
    return np.squeeze(np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True)) + m, axis=axis)


def _reference_fixed_count(S, alpha, iters, domain):
    """``sinkhorn``'s own arithmetic on a dense batch (B, K1, K2), in the "exp" or the "log" domain, for
    exactly ``iters`` iterations (to compare bytes)."""
    B, K1, K2 = S.shape
    Z = np.full((B, K1 + 1, K2 + 1), float(alpha))
    Z[:, :K1, :K2] = S
    norm = -np.log(K1 + K2)
    log_mu = np.append(np.full(K1, norm), np.log(K2) + norm)
    log_nu = np.append(np.full(K2, norm), np.log(K1) + norm)
    if domain == "log":
        v = np.zeros((B, K2 + 1))
        for _ in range(iters):
            u = log_mu - _lse_like_sinkhorn(Z + v[:, None, :], -1)
            v = log_nu - _lse_like_sinkhorn(Z + u[:, :, None], -2)
    else:
        top = Z.max(axis=(1, 2))
        E = np.exp(Z - top[:, None, None])
        ET = np.ascontiguousarray(np.swapaxes(E, 1, 2))
        mu, nu, b = np.exp(log_mu), np.exp(log_nu), np.ones((B, K2 + 1))
        for _ in range(iters):
            a = mu / np.einsum("bij,bj->bi", E, b)
            b = nu / np.einsum("bij,bj->bi", ET, a)
        u, v = np.log(a) - top[:, None], np.log(b)
    return Z + u[:, :, None] + v[:, None, :] - norm


def _assert_bytes_of_every_iteration(S, alpha, domain, *, single=False):
    """sinkhorn of the dense batch S (B, K1, K2) (of S[0] alone when ``single``), which must run in
    ``domain`` (the log domain as soon as one problem's scores span more than EXP_DOMAIN_SPAN), gives
    the bytes of ``_reference_fixed_count`` for 3 and for 200 iterations."""
    widest = max(np.ptp(np.append(x, alpha)) for x in S)
    assert (widest > EXP_DOMAIN_SPAN) == (domain == "log")
    for iters in (3, 200):
        fixed_count = _reference_fixed_count(S, alpha, iters, domain)
        got = sinkhorn(S[0], alpha, iters)[None] if single else sinkhorn(S, alpha, iters)
        assert got.tobytes() == fixed_count.tobytes()


@settings(max_examples=20)
@given(seeds, st.sampled_from([("exp", 4.0), ("log", 60.0)]))
def test_sinkhorn_early_stop_gives_the_same_bytes(seed, domain_scale):
    # sinkhorn stops once the potentials repeat exactly; the result must equal all iterations' bytes.
    # Scores 4 N(0, 1) span less than EXP_DOMAIN_SPAN (the exp domain), 60 N(0, 1) with two at +-150 more
    # (the log domain).
    domain, scale = domain_scale
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(2, 16)), int(rng.integers(2, 16))
    S, alpha = scale * rng.standard_normal((K1, K2)) - 3.0, rng.uniform(-3.0, 1.0)
    if domain == "log":   # a few wide scores can still span less than EXP_DOMAIN_SPAN: widen two of them
        S.flat[0], S.flat[-1] = 150.0, -150.0
    _assert_bytes_of_every_iteration(S[None], alpha, domain, single=True)


@settings(max_examples=20)
@given(seeds, st.sampled_from([60.0, 99.0]))
def test_sinkhorn_wide_score_spans_match_reference(seed, half_span):
    # Spans up to EXP_DOMAIN_SPAN run in the exp domain without losing entries to underflow; wider ones
    # run in the log domain: both agree with the log-domain reference.
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(1, 7)), int(rng.integers(1, 7))
    for scale in (half_span, 5.0 * half_span):
        S = rng.uniform(-scale, scale, (K1, K2))
        S.flat[0], alpha = scale, -scale
        np.testing.assert_allclose(sinkhorn(S, alpha), reference_sinkhorn(S, alpha, 200), rtol=1e-12, atol=1e-10)


@settings(max_examples=20)
@given(seeds)
def test_sinkhorn_marginals(seed):
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(1, 8)), int(rng.integers(1, 8))
    S, alpha = 2.0 * rng.standard_normal((K1, K2)), rng.standard_normal()
    assert_marginals(sinkhorn(S, alpha, iters=1000), K1, K2, atol=1e-6)


@settings(max_examples=20)
@given(seeds)
def test_sinkhorn_permutation_equivariance(seed):
    rng = rng_of(seed)
    S, alpha = 2.0 * rng.standard_normal((5, 4)), rng.standard_normal()
    p, q = rng.permutation(5), rng.permutation(4)
    logP = sinkhorn(S, alpha)
    logPp = sinkhorn(S[p][:, q], alpha)
    rows, cols = np.append(p, 5), np.append(q, 4)  # dustbins stay last
    np.testing.assert_allclose(logPp, logP[rows][:, cols], atol=1e-12)


@settings(max_examples=20)
@given(seeds)
def test_sinkhorn_masks_equal_unpadded_problem(seed):
    rng = rng_of(seed)
    K1, K2 = 4, 5
    S, alpha = 2.0 * rng.standard_normal((K1 + 2, K2 + 3)), rng.standard_normal()
    rv = np.zeros(K1 + 2, bool)
    cv = np.zeros(K2 + 3, bool)
    rv[rng.choice(K1 + 2, K1, replace=False)] = True
    cv[rng.choice(K2 + 3, K2, replace=False)] = True
    S[~rv] = 1e3  # garbage in the padding must not matter
    S[:, ~cv] = -7.0
    logP = sinkhorn(S, alpha, row_valid=rv, col_valid=cv)
    ref = sinkhorn(S[rv][:, cv], alpha)
    rows, cols = np.append(np.flatnonzero(rv), K1 + 2), np.append(np.flatnonzero(cv), K2 + 3)
    np.testing.assert_allclose(logP[np.ix_(rows, cols)], ref, atol=1e-12)
    assert np.all(logP[np.flatnonzero(~rv)] == -np.inf)
    assert np.all(logP[:, np.flatnonzero(~cv)] == -np.inf)


@settings(max_examples=15)
@given(seeds)
def test_sinkhorn_batched_equals_loop(seed):
    rng = rng_of(seed)
    S, alpha = 2.0 * rng.standard_normal((2, 3, 4, 5)), rng.standard_normal((2, 3))
    rv = rng.random((2, 3, 4)) > 0.3
    cv = rng.random((2, 3, 5)) > 0.3
    logP = sinkhorn(S, alpha, 50, row_valid=rv, col_valid=cv)
    assert logP.shape == (2, 3, 5, 6)
    for a in range(2):
        for b in range(3):
            ref = sinkhorn(S[a, b], alpha[a, b], 50, row_valid=rv[a, b], col_valid=cv[a, b])
            np.testing.assert_allclose(logP[a, b], ref, atol=1e-12)
    # A scalar dustbin broadcasts over the batch.
    logP = sinkhorn(S, 0.5, 50)
    np.testing.assert_allclose(logP[1, 2], sinkhorn(S[1, 2], 0.5, 50), atol=1e-12)


@settings(max_examples=10)
@given(seeds, st.sampled_from([("exp", 1.0), ("log", 30.0)]))
def test_sinkhorn_batch_problems_stop_apart_with_the_bytes_of_every_iteration(seed, domain_scale):
    # Problems of a batch converge after different numbers of iterations (scores of different scales);
    # each stops on its own, which must give the bytes of running all ``iters`` on the whole batch. One
    # problem wider than EXP_DOMAIN_SPAN puts the whole batch in the log domain.
    domain, scale = domain_scale
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(2, 12)), int(rng.integers(2, 12))
    S = rng.standard_normal((6, K1, K2)) * np.array([0.1, 0.5, 1.0, 3.0, 6.0, 10.0 * scale])[:, None, None]
    if domain == "log":   # the widest problem surely spans more than EXP_DOMAIN_SPAN
        S[5].flat[0], S[5].flat[-1] = 150.0, -150.0
    _assert_bytes_of_every_iteration(S, -1.0, domain)
    # With padding: a problem's bytes do not depend on when the others of its batch stop.
    rv, cv = rng.random((6, K1)) > 0.3, rng.random((6, K2)) > 0.3
    logP = sinkhorn(S, -1.0, row_valid=rv, col_valid=cv)
    for b in range(6 if domain == "exp" else 0):
        alone = sinkhorn(S[b:b + 1], -1.0, row_valid=rv[b:b + 1], col_valid=cv[b:b + 1])
        assert alone.tobytes() == logP[b:b + 1].tobytes()


def test_sinkhorn_without_valid_planes_is_minus_inf():
    logP = sinkhorn(np.zeros((3, 2)), 1.0, row_valid=np.zeros(3, bool), col_valid=np.zeros(2, bool))
    assert logP.shape == (4, 3)
    assert np.all(logP == -np.inf)


def test_sinkhorn_one_empty_side_sends_everything_to_the_dustbin():
    logP = sinkhorn(np.zeros((3, 2)), 1.0, row_valid=np.zeros(3, bool))
    P = np.exp(logP)
    np.testing.assert_allclose(P[3, :2], 1.0, atol=1e-12)
    np.testing.assert_array_equal(P[:3], 0.0)


def test_sinkhorn_masks_emit_no_warning():
    """Padding must not produce -inf - (-inf) warnings (the suite turns RuntimeWarning into errors anyway)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sinkhorn(np.zeros((3, 2)), 1.0, row_valid=np.array([True, True, False]))
        sinkhorn(np.zeros((3, 2)), 1.0, row_valid=np.zeros(3, bool), col_valid=np.zeros(2, bool))


def test_sinkhorn_float32_accepted():
    S = np.random.default_rng(0).standard_normal((3, 3)).astype(np.float32)
    logP = sinkhorn(S, np.float32(0.5))
    assert logP.dtype == np.float64
    np.testing.assert_allclose(logP, sinkhorn(S.astype(np.float64), 0.5), atol=0)


# ----------------------------------------------------------------------------- mutual matches


def naive_mutual(L, threshold):
    P = L[:-1, :-1]
    K1, K2 = P.shape
    out = np.zeros((K1, K2), bool)
    for i in range(K1):
        for j in range(K2):
            row_max = np.argmax(P[i]) == j
            col_max = np.argmax(P[:, j]) == i
            out[i, j] = row_max and col_max and np.exp(P[i, j]) > threshold
    return out


def test_mutual_matches_known_case():
    P = np.array([[0.7, 0.1, 0.1, 0.1],
                  [0.6, 0.3, 0.0, 0.1],   # row max at column 0, but column 0 belongs to row 0
                  [0.0, 0.1, 0.15, 0.75],  # its max is below the threshold
                  [0.1, 0.2, 0.3, 0.4]])
    with np.errstate(divide="ignore"):
        A = mutual_matches(np.log(P), 0.2)
    np.testing.assert_array_equal(A, [[True, False, False], [False, False, False], [False, False, False]])


def test_mutual_matches_threshold_is_strict():
    L = np.log(np.array([[0.5, 0.1], [0.1, 0.1]]))
    value = float(np.exp(L[0, 0]))
    assert not mutual_matches(L, value)[0, 0]
    assert mutual_matches(L, np.nextafter(value, 0.0))[0, 0]
    assert not mutual_matches(np.full((3, 3), -np.inf), 0.0).any()


@settings(max_examples=30)
@given(seeds)
def test_mutual_matches_equals_naive_and_is_one_to_one(seed):
    rng = rng_of(seed)
    K1, K2 = int(rng.integers(1, 8)), int(rng.integers(1, 8))
    L = sinkhorn(3.0 * rng.standard_normal((K1, K2)), rng.standard_normal())
    for thr in (0.0, 0.2, 0.5):
        A = mutual_matches(L, thr)
        assert A.shape == (K1, K2) and A.dtype == np.bool_
        np.testing.assert_array_equal(A, naive_mutual(L, thr))
        assert np.all(A.sum(axis=0) <= 1) and np.all(A.sum(axis=1) <= 1)


@settings(max_examples=20)
@given(seeds)
def test_mutual_matches_batched(seed):
    rng = rng_of(seed)
    L = sinkhorn(3.0 * rng.standard_normal((3, 4, 5)), 0.0)
    A = mutual_matches(L)
    for b in range(3):
        np.testing.assert_array_equal(A[b], naive_mutual(L[b], 0.2))


def test_mutual_matches_empty_and_float32():
    assert mutual_matches(np.zeros((1, 4))).shape == (0, 3)
    assert mutual_matches(np.zeros((3, 1))).shape == (2, 0)
    L = np.log(np.array([[0.9, 0.05], [0.05, 0.9]], np.float32))
    np.testing.assert_array_equal(mutual_matches(L), [[True]])


# ----------------------------------------------------------------------------- assignment pairs


@given(seeds)
def test_assignment_pairs_row_major(seed):
    rng = rng_of(seed)
    A = rng.random((int(rng.integers(0, 6)), int(rng.integers(0, 6)))) > 0.6
    pairs = assignment_pairs(A)
    expected = [(i, j) for i in range(A.shape[0]) for j in range(A.shape[1]) if A[i, j]]
    assert pairs.shape == (len(expected), 2)
    assert [tuple(p) for p in pairs.tolist()] == expected


def test_assignment_pairs_known():
    A = np.array([[False, True, False], [True, False, False], [False, False, True]])
    np.testing.assert_array_equal(assignment_pairs(A), [[0, 1], [1, 0], [2, 2]])
    assert assignment_pairs(np.zeros((2, 3), bool)).shape == (0, 2)


# ----------------------------------------------------------------------------- bad input


def _good_views():
    rng = rng_of(0)
    n1, d1, n2, d2 = random_views(rng, 3, 2)
    return dict(n1=n1, d1=d1, n2=n2, d2=d2, R=rotations(rng), t=translations(rng))


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
@pytest.mark.parametrize("name", ["n1", "n2"])
@pytest.mark.parametrize("bad", ["zero", "non-unit", "nan", "inf", "shape", "unbatched"])
def test_distances_bad_normals(fn, name, bad):
    args = _good_views()
    n = args[name].copy()
    if bad == "zero":
        n[0] = 0.0
    elif bad == "non-unit":
        n[0] *= 0.99
    elif bad == "nan":
        n[0, 1] = np.nan
    elif bad == "inf":
        n[0, 1] = -np.inf
    elif bad == "shape":
        n = n[:, :2]
    else:
        n = n[0]
    args[name] = n
    with pytest.raises(ValueError, match=f"^{name}"):
        fn(**args)


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
@pytest.mark.parametrize("name", ["d1", "d2"])
@pytest.mark.parametrize("value", [0.0, -2.0, np.nan, np.inf, "count"])
def test_distances_bad_offsets(fn, name, value):
    args = _good_views()
    d = args[name].copy()
    if value == "count":
        d = np.append(d, 1.0)
    else:
        d[0] = value
    args[name] = d
    with pytest.raises(ValueError, match=f"^{name}"):
        fn(**args)


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
@pytest.mark.parametrize("R", [np.diag([1.0, 1.0, 1.1]), np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(2)])
def test_distances_bad_rotation(fn, R):
    with pytest.raises(ValueError, match="^R"):
        fn(**{**_good_views(), "R": R})


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
@pytest.mark.parametrize("t", [np.zeros(2), [np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0]])
def test_distances_bad_translation(fn, t):
    with pytest.raises(ValueError, match="^t"):
        fn(**{**_good_views(), "t": t})


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
def test_distances_batch_mismatch(fn):
    rng = rng_of(1)
    with pytest.raises(ValueError, match="do not broadcast"):
        fn(**{**_good_views(), "R": rotations(rng, (2,)), "t": translations(rng, (3,))})


@pytest.mark.parametrize("fn", [geometric_distances, geometric_affinity])
@pytest.mark.parametrize("kw, value", [("max_offset", 0.0), ("max_offset", -1.0), ("max_offset", np.nan),
                                       ("offset_eps", -1e-5), ("offset_eps", np.inf)])
def test_distances_bad_options(fn, kw, value):
    with pytest.raises(ValueError, match=f"^{kw}"):
        fn(**_good_views(), **{kw: value})


@pytest.mark.parametrize("kw", ["normal_weight", "offset_weight"])
@pytest.mark.parametrize("value", [-0.1, np.nan, np.inf, "x"])
def test_affinity_bad_weights(kw, value):
    with pytest.raises(ValueError, match=f"^{kw}"):
        geometric_affinity(**_good_views(), **{kw: value})


@pytest.mark.parametrize("scores", [np.zeros(3), np.full((2, 2), np.nan), np.full((2, 2), -np.inf),
                                    np.array([["a", "b"]])])
def test_sinkhorn_bad_scores(scores):
    with pytest.raises(ValueError, match="^scores"):
        sinkhorn(scores, 1.0)


@pytest.mark.parametrize("dustbin", [np.nan, np.inf, np.zeros(3), "x"])
def test_sinkhorn_bad_dustbin(dustbin):
    with pytest.raises(ValueError, match="^dustbin"):
        sinkhorn(np.zeros((2, 2, 2)), dustbin)


@pytest.mark.parametrize("iters", [0, -1, 2.5, True, "10"])
def test_sinkhorn_bad_iters(iters):
    with pytest.raises(ValueError, match="^iters"):
        sinkhorn(np.zeros((2, 2)), 1.0, iters=iters)


@pytest.mark.parametrize("kw, size", [("row_valid", 2), ("col_valid", 3)])
@pytest.mark.parametrize("bad", ["float", "int", "shape"])
def test_sinkhorn_bad_masks(kw, size, bad):
    mask = {"float": np.ones(size), "int": np.ones(size, int), "shape": np.ones(size + 1, bool)}[bad]
    with pytest.raises(ValueError, match=f"^{kw}"):
        sinkhorn(np.zeros((2, 3)), 1.0, **{kw: mask})


@pytest.mark.parametrize("L", [np.zeros((3, 3), int), np.zeros(3), np.zeros((0, 3)), np.full((2, 2), np.nan),
                               np.array([[0.0, np.inf], [0.0, 0.0]]), np.array([[True, False]])])
def test_mutual_matches_bad_log_assignment(L):
    with pytest.raises(ValueError, match="^log_assignment"):
        mutual_matches(L)


@pytest.mark.parametrize("threshold", [-0.1, np.nan, np.inf, "x"])
def test_mutual_matches_bad_threshold(threshold):
    with pytest.raises(ValueError, match="^threshold"):
        mutual_matches(np.zeros((2, 2)), threshold)


@pytest.mark.parametrize("A", [np.zeros((2, 2)), np.zeros((2, 2), int), np.zeros(3, bool), np.zeros((1, 2, 2), bool)])
def test_assignment_pairs_bad_input(A):
    with pytest.raises(ValueError, match="^assignment"):
        assignment_pairs(A)
