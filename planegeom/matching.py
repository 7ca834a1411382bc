"""Plane matching: the geometric affinity under a pose, Sinkhorn with a dustbin, mutual matches.

Paper Sec. 3.2: ``S = S_e + S_g`` with the appearance affinity S_e and the geometric affinity
S_g of Eq. (4) ``eq:geo_score``; the Sinkhorn algorithm turns S into a soft assignment, and a pair is
matched when it is the maximum of its row and of its column and above a threshold (0.2).
Behaviour follows the official matching head (research/nopesac_official.md sections 5.3 to 5.5).
"""

from __future__ import annotations

import numpy as np

from . import validate
from . import _kernels as kern

__all__ = ["geometric_distances", "geometric_affinity", "sinkhorn", "mutual_matches", "assignment_pairs"]


def _check_view(n, d, tag: str):
    n = validate.unit_vectors(n, f"n{tag}")
    if n.ndim < 2:
        raise ValueError(f"n{tag}: expected shape (..., K{tag}, 3), got {n.shape}")
    d = validate.positive(d, f"d{tag}")
    if d.shape[-1:] != n.shape[-2:-1] or d.ndim != n.ndim - 1:
        raise ValueError(f"d{tag}: expected shape (..., {n.shape[-2]}) to match n{tag} {n.shape}, got {d.shape}")
    return n, d


def geometric_distances(n1, d1, n2, d2, R, t, *, max_offset: float = 5.0, offset_eps: float = 0.0):
    """Normal angle and offset difference between every view-1 plane warped by (R, t) and every view-2 plane.

    n1: (..., K1, 3), d1: (..., K1); n2: (..., K2, 3), d2: (..., K2) (unit normals, positive offsets,
    metres); R: (..., 3, 3), t: (..., 3), the pose ``cam2_from_cam1``.

    Returns (angle_deg, offset_diff), each (..., K1, K2):

    * angle_deg: angle between ``R n1_i`` and ``n2_j`` in degrees, 0..180 (signed normals);
    * offset_diff: with the warped signed offset ``s = d1 + (R n1) . t``, ``|s - d2|`` when the normals
      agree in orientation and ``|s + d2|`` otherwise (the official test on the warped foot point's
      direction), clamped to [1e-10, max_offset] metres as the official code does.

    offset_eps: 1e-5 reproduces the official warp's ``(|p| + 1e-5)^2`` denominator (see ``plane_costs``).
    """
    n1, d1 = _check_view(n1, d1, "1")
    n2, d2 = _check_view(n2, d2, "2")
    R = validate.rotations(R, "R")
    t = validate.as_float(t, "t", trailing=(3,))
    validate.lead_shape(n1=(n1, 2), n2=(n2, 2), R=(R, 2), t=(t, 1))
    max_offset = validate.finite_scalar(max_offset, "max_offset", positive_only=True)
    eps = validate.finite_scalar(offset_eps, "offset_eps", nonneg=True)
    n1w = n1 @ np.swapaxes(R, -1, -2)
    s = kern.official_warp_scale(d1 + np.einsum("...ki,...i->...k", n1w, t), d1, eps)
    cos = n1w @ np.swapaxes(n2, -1, -2)
    sin = np.linalg.norm(np.cross(n1w[..., :, None, :], n2[..., None, :, :]), axis=-1)
    angle = np.degrees(np.arctan2(sin, cos))
    agree = np.sign(s)[..., :, None] * cos >= 0
    s_abs = np.abs(s)[..., :, None]
    d2b = d2[..., None, :]
    offset = np.where(agree, np.abs(s_abs - d2b), s_abs + d2b)
    return angle, np.clip(offset, 1e-10, max_offset)


def geometric_affinity(n1, d1, n2, d2, R, t, *, normal_weight: float = 1.0 / 8.0,
                       offset_weight: float = 1.0 / 4.0, max_offset: float = 5.0,
                       offset_eps: float = 0.0) -> np.ndarray:
    """S_g of paper Eq. (4): ``-normal_weight * angle_deg - offset_weight * offset_diff`` (..., K1, K2).

    Arguments as in ``geometric_distances``. The defaults are the official ones: the angle in degrees
    divided by 8 (lambda_1 = 0.125) and the offset in metres divided by 4 (lambda_2 = 0.25).
    """
    lam_n = validate.finite_scalar(normal_weight, "normal_weight", nonneg=True)
    lam_d = validate.finite_scalar(offset_weight, "offset_weight", nonneg=True)
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t, max_offset=max_offset, offset_eps=offset_eps)
    return -lam_n * angle - lam_d * offset


#: The widest span of one problem's finite scores (max - min) that Sinkhorn iterates in the exp
#: domain: exp(Z - max Z) then stays above e^-200, far from underflow, and the scalings within
#: e^(+-400) of 1, far from overflow. A batch with a wider problem iterates in the log domain.
EXP_DOMAIN_SPAN = 200.0


def _logsumexp_into(x: np.ndarray, axis: int) -> np.ndarray:
    """log(sum(exp(x))) along ``axis`` (kept as a length-1 axis), overwriting ``x`` (a temporary).

    A row whose maximum is -inf gives NaN: only ``sinkhorn``'s padding rows can, and it masks them
    right after (call it under ``np.errstate(invalid="ignore")``). Every other row has a finite entry
    (its dustbin), so no guard on the maximum is needed.
    """
    m = np.maximum.reduce(x, axis=axis, keepdims=True)
    np.subtract(x, m, out=x)
    np.exp(x, out=x)
    s = np.add.reduce(x, axis=axis, keepdims=True)
    np.log(s, out=s)
    s += m
    return s


def sinkhorn(scores, dustbin, iters: int = 200, *, row_valid=None, col_valid=None) -> np.ndarray:
    """Sinkhorn optimal transport with a dustbin row and column (SuperGlue / NOPE-SAC), in log form.

    scores: (..., K1, K2) affinities S; dustbin: scalar or (...) array, the score alpha that fills the
    extra row and column, corner included; row_valid (..., K1) and col_valid (..., K2): optional
    bool masks of real planes (padding is excluded and gets -inf).
    With n1, n2 the valid counts and ``norm = -log(n1 + n2)``, the marginals are
    ``log mu = [norm] * n1 + [log n2 + norm]`` and ``log nu = [norm] * n2 + [log n1 + norm]``;
    ``iters`` alternating updates of the log potentials, ``u = log mu - logsumexp_j(Z + v)`` then
    ``v = log nu - logsumexp_i(Z + u)``, start from v = 0 (the official log-domain iteration).

    The same iterates are computed as scalings ``a = mu / (E b)``, ``b = nu / (E^T a)`` of the kernel
    ``E = exp(Z - max Z)`` (u = log a - max Z, v = log b; about 1e-14 from the log-domain arithmetic),
    which needs no exp per iteration, whenever every problem's scores span at most
    ``EXP_DOMAIN_SPAN``; otherwise in the log domain. A problem stops once its v repeats exactly (every
    later iteration would repeat it).

    Returns log P = Z + u + v - norm, shape (..., K1 + 1, K2 + 1); exp(log P) is approximately a
    soft assignment whose real rows and columns sum to 1. A set with no valid plane on either side
    gives -inf everywhere.
    """
    S = validate.as_float(scores, "scores", min_ndim=2)
    lead, (K1, K2) = S.shape[:-2], S.shape[-2:]
    alpha = validate.as_float(dustbin, "dustbin")
    try:
        alpha = np.broadcast_to(alpha, lead)
    except ValueError:
        raise ValueError(f"dustbin: shape {alpha.shape} does not broadcast to the batch shape {lead}") from None
    validate.integer(iters, "iters", minimum=1)
    rv = np.ones(lead + (K1,), bool) if row_valid is None else validate.mask(row_valid, "row_valid", lead + (K1,))
    cv = np.ones(lead + (K2,), bool) if col_valid is None else validate.mask(col_valid, "col_valid", lead + (K2,))

    Z = np.empty(lead + (K1 + 1, K2 + 1))
    Z[..., :K1, :K2] = S
    Z[..., K1, :] = alpha[..., None]
    Z[..., :, K2] = alpha[..., None]
    rv_ext = np.concatenate([rv, np.ones(lead + (1,), bool)], axis=-1)
    cv_ext = np.concatenate([cv, np.ones(lead + (1,), bool)], axis=-1)
    inside = rv_ext[..., :, None] & cv_ext[..., None, :]
    Z = np.where(inside, Z, -np.inf)

    n1 = rv.sum(axis=-1).astype(np.float64)
    n2 = cv.sum(axis=-1).astype(np.float64)
    empty = (n1 + n2) == 0
    with np.errstate(divide="ignore"):
        norm = np.where(empty, 0.0, -np.log(np.where(empty, 1.0, n1 + n2)))
        log_mu = np.where(rv_ext, norm[..., None], -np.inf)
        log_mu[..., K1] = np.log(n2) + norm
        log_nu = np.where(cv_ext, norm[..., None], -np.inf)
        log_nu[..., K2] = np.log(n1) + norm
    B = int(np.prod(lead))
    Zb, log_mu_b, log_nu_b = Z.reshape(B, K1 + 1, K2 + 1), log_mu.reshape(B, K1 + 1), log_nu.reshape(B, K2 + 1)
    top = Zb.max(axis=(-2, -1))            # finite: the dustbin corner is always inside
    span = top - np.where(inside.reshape(Zb.shape), Zb, np.inf).min(axis=(-2, -1))
    if B and span.max() <= EXP_DOMAIN_SPAN:
        u, v = _exp_domain_potentials(Zb, top, log_mu_b, log_nu_b, iters)
    else:
        u, v = _log_domain_potentials(Zb, log_mu_b, log_nu_b, iters)
    u, v = u.reshape(lead + (K1 + 1,)), v.reshape(lead + (K2 + 1,))
    return Z + u[..., :, None] + v[..., None, :] - norm[..., None, None]


def _until_repeat(step, v: np.ndarray, state: tuple, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """Iterate ``u, v_next = step(v, *state)`` on a batch (B, ...) for ``iters`` iterations; returns the
    last (u, v) of each problem.

    u depends on v alone, so once a problem's v repeats exactly every later iteration repeats too: the
    problem stops there (the same bytes as running all ``iters``) and leaves the batch; ``state`` holds
    the per-problem arrays (B, ...) of ``step``, compacted with it. Every operation of ``step`` must act
    on each problem alone, so a problem's iterates do not depend on the others.
    """
    active = np.arange(len(v))
    out_u = out_v = None
    for _ in range(iters):
        u, v_next = step(v, *state)
        if out_u is None:
            out_u, out_v = np.empty_like(u), np.empty_like(v)
        done = np.logical_and.reduce(v_next == v, axis=-1)
        if done.any():
            out_u[active[done]], out_v[active[done]] = u[done], v[done]
            keep = ~done
            if not keep.any():
                return out_u, out_v
            active, u, v_next, state = active[keep], u[keep], v_next[keep], tuple(a[keep] for a in state)
        v = v_next
    out_u[active], out_v[active] = u, v
    return out_u, out_v


def _log_domain_potentials(Z, log_mu, log_nu, iters):
    """Log potentials u (B, K1 + 1) and v (B, K2 + 1) of the batch Z (B, K1 + 1, K2 + 1) by the
    log-domain updates; padding (log mu or log nu = -inf) gets -inf."""
    if not len(Z):
        return np.empty(log_mu.shape), np.empty(log_nu.shape)

    def step(v, Z, log_mu, log_nu):
        # -inf - (-inf) on padding rows and log(0) on empty sets, discarded by np.where
        u = np.where(log_mu > -np.inf, log_mu - _logsumexp_into(Z + v[:, None, :], -1)[..., 0], -np.inf)
        v_next = log_nu - _logsumexp_into(Z + u[:, :, None], -2)[:, 0, :]
        return u, np.where(log_nu > -np.inf, v_next, -np.inf)

    with np.errstate(invalid="ignore", divide="ignore"):
        return _until_repeat(step, np.zeros(log_nu.shape), (Z, log_mu, log_nu), iters)


def _exp_domain_potentials(Z, top, log_mu, log_nu, iters):
    """Log potentials as ``_log_domain_potentials``, iterated as scalings of E = exp(Z - top) (top
    (B,) the largest score of each problem; padding has E = 0 and mu or nu = 0, hence a or b = 0)."""
    E = np.exp(Z - top[:, None, None])
    ET = np.ascontiguousarray(np.swapaxes(E, -1, -2))
    mu, nu = np.exp(log_mu), np.exp(log_nu)
    # 1 where a marginal is 0 (padding, an empty side's dustbin): there the sum is 0 or the scaling is
    # forced to 0, and adding 1 gives 0 / 1 = 0; elsewhere the sum is > 0 and adding 0 leaves it exact.
    mu_off, nu_off = (mu == 0).astype(float), (nu == 0).astype(float)

    def step(b, E, ET, mu, nu, mu_off, nu_off):
        # einsum's own loops, not BLAS: the sums, hence the bytes, do not depend on the BLAS build
        a = mu / (np.einsum("bij,bj->bi", E, b) + mu_off)
        return a, nu / (np.einsum("bij,bj->bi", ET, a) + nu_off)

    a, b = _until_repeat(step, np.ones(nu.shape), (E, ET, mu, nu, mu_off, nu_off), iters)
    with np.errstate(divide="ignore"):
        return np.log(a) - top[:, None], np.log(b)


def mutual_matches(log_assignment, threshold: float = 0.2) -> np.ndarray:
    """Matches from a Sinkhorn output: mutual maxima of the inner block above a threshold.

    log_assignment: (..., K1 + 1, K2 + 1) log P with the dustbin last. Pair (i, j) is matched when
    P[i, j] is the maximum of row i and of column j of the inner K1 x K2 block (dustbin excluded)
    and ``exp(log P[i, j]) > threshold`` (paper Sec. 3.2; 0.2 in the paper).
    Returns a bool assignment (..., K1, K2) with at most one match per row and column.
    """
    L = np.asarray(log_assignment)
    if L.dtype.kind != "f" or L.ndim < 2 or L.shape[-1] < 1 or L.shape[-2] < 1:
        raise ValueError(f"log_assignment: expected a float array (..., K1 + 1, K2 + 1), got {L.dtype} {L.shape}")
    L = L.astype(np.float64, copy=False)
    if np.any(np.isnan(L)) or np.any(L == np.inf):
        raise ValueError("log_assignment: contains NaN or +inf")
    thr = validate.finite_scalar(threshold, "threshold", nonneg=True)
    P = L[..., :-1, :-1]
    K1, K2 = P.shape[-2:]
    if K1 == 0 or K2 == 0:
        return np.zeros(P.shape, dtype=bool)
    row_best = np.argmax(P, axis=-1)
    col_best = np.argmax(P, axis=-2)
    is_row_max = np.arange(K2) == row_best[..., :, None]
    is_col_max = np.arange(K1)[:, None] == col_best[..., None, :]
    with np.errstate(under="ignore"):
        above = np.exp(P) > thr
    return is_row_max & is_col_max & above


def assignment_pairs(assignment) -> np.ndarray:
    """Index pairs (n, 2) of a bool assignment (K1, K2), sorted by view-1 index (``torch.nonzero`` order)."""
    A = np.asarray(assignment)
    if A.dtype != np.bool_ or A.ndim != 2:
        raise ValueError(f"assignment: expected a 2-D bool array, got {A.dtype} {A.shape}")
    return np.argwhere(A)
