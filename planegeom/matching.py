"""Plane matching: the geometric affinity under a pose, log-domain Sinkhorn with a dustbin, mutual matches.

Paper Sec. 3.2: ``S = S_e + S_g`` with the appearance affinity S_e and the geometric affinity
S_g of Eq. (4) ``eq:geo_score``; the Sinkhorn algorithm turns S into a soft assignment, and a pair is
matched when it is the maximum of its row and of its column and above a threshold (0.2).
Behaviour follows the official matching head (research/nopesac_official.md sections 5.3 to 5.5).
"""

from __future__ import annotations

import numpy as np

from . import _checks
from . import _kernels as kern

__all__ = ["geometric_distances", "geometric_affinity", "sinkhorn", "mutual_matches", "assignment_pairs"]


def _check_view(n, d, tag: str):
    n = _checks.unit_vectors(n, f"n{tag}")
    if n.ndim < 2:
        raise ValueError(f"n{tag}: expected shape (..., K{tag}, 3), got {n.shape}")
    d = _checks.positive(d, f"d{tag}")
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
    R = _checks.rotations(R, "R")
    t = _checks.as_float(t, "t", trailing=(3,))
    _checks.lead_shape(n1=(n1, 2), n2=(n2, 2), R=(R, 2), t=(t, 1))
    max_offset = _checks.finite_scalar(max_offset, "max_offset", positive_only=True)
    eps = _checks.finite_scalar(offset_eps, "offset_eps", nonneg=True)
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
    lam_n = _checks.finite_scalar(normal_weight, "normal_weight", nonneg=True)
    lam_d = _checks.finite_scalar(offset_weight, "offset_weight", nonneg=True)
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t, max_offset=max_offset, offset_eps=offset_eps)
    return -lam_n * angle - lam_d * offset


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
    """Log-domain Sinkhorn optimal transport with a dustbin row and column (SuperGlue / NOPE-SAC).

    scores: (..., K1, K2) affinities S; dustbin: scalar or (...) array, the score alpha that fills the
    extra row and column, corner included; row_valid (..., K1) and col_valid (..., K2): optional
    bool masks of real planes (padding is excluded and gets -inf).
    With n1, n2 the valid counts and ``norm = -log(n1 + n2)``, the marginals are
    ``log mu = [norm] * n1 + [log n2 + norm]`` and ``log nu = [norm] * n2 + [log n1 + norm]``;
    ``iters`` alternating updates start from zero potentials.

    Returns log P = Z + u + v - norm, shape (..., K1 + 1, K2 + 1); exp(log P) is approximately a
    soft assignment whose real rows and columns sum to 1. A set with no valid plane on either side
    gives -inf everywhere.
    """
    S = _checks.as_float(scores, "scores", min_ndim=2)
    lead, (K1, K2) = S.shape[:-2], S.shape[-2:]
    alpha = _checks.as_float(dustbin, "dustbin")
    try:
        alpha = np.broadcast_to(alpha, lead)
    except ValueError:
        raise ValueError(f"dustbin: shape {alpha.shape} does not broadcast to the batch shape {lead}") from None
    _checks.integer(iters, "iters", minimum=1)
    rv = np.ones(lead + (K1,), bool) if row_valid is None else _checks.mask(row_valid, "row_valid", lead + (K1,))
    cv = np.ones(lead + (K2,), bool) if col_valid is None else _checks.mask(col_valid, "col_valid", lead + (K2,))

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
    finite_mu, finite_nu = np.isfinite(log_mu), np.isfinite(log_nu)
    dense = bool(finite_mu.all() and finite_nu.all())   # no padding: every row and column takes part
    flat = (() if lead == () else (-1,))   # one problem, or the batch flattened
    u, v = _potentials(*(a.reshape(flat + a.shape[-k:]) for a, k in ((Z, 2), (log_mu, 1), (log_nu, 1),
                                                                     (finite_mu, 1), (finite_nu, 1))), dense, iters)
    u, v = u.reshape(lead + (K1 + 1,)), v.reshape(lead + (K2 + 1,))
    return Z + u[..., :, None] + v[..., None, :] - norm[..., None, None]


def _potentials(Z, log_mu, log_nu, finite_mu, finite_nu, dense: bool, iters: int):
    """Sinkhorn potentials u (..., K1 + 1) and v (..., K2 + 1) of one problem Z (K1 + 1, K2 + 1) or a
    batch (B, K1 + 1, K2 + 1) after ``iters`` alternating updates from v = 0.

    u depends on v alone, so once a problem's v repeats exactly every later iteration repeats too: the
    problem stops there (the same bytes as running all ``iters``); in a batch the others go on, each
    computed as it would be with every problem present.
    """
    batched = Z.ndim == 3
    if batched:
        out_u, out_v, active = np.empty(log_mu.shape), np.empty(log_nu.shape), np.arange(len(Z))
        if not len(Z):
            return out_u, out_v
    v = np.zeros(log_nu.shape)
    rows, cols = np.empty_like(Z), np.empty_like(Z)     # reused log-sum-exp buffers
    # -inf - (-inf) on padding rows and log(0) on empty sets, discarded by np.where
    with np.errstate(invalid="ignore", divide="ignore"):
        for _ in range(iters):
            u = log_mu - _logsumexp_into(np.add(Z, v[..., None, :], out=rows), -1)[..., 0]
            if not dense:
                u = np.where(finite_mu, u, -np.inf)
            v_next = log_nu - _logsumexp_into(np.add(Z, u[..., :, None], out=cols), -2)[..., 0, :]
            if not dense:
                v_next = np.where(finite_nu, v_next, -np.inf)
            if not batched:
                if (v_next == v).all():
                    return u, v
            else:
                done = np.logical_and.reduce(v_next == v, axis=-1)
                if done.any():
                    out_u[active[done]], out_v[active[done]] = u[done], v[done]
                    keep = ~done
                    if not keep.any():
                        return out_u, out_v
                    active, Z, u, v_next = active[keep], Z[keep], u[keep], v_next[keep]
                    log_mu, log_nu, finite_mu, finite_nu = log_mu[keep], log_nu[keep], finite_mu[keep], finite_nu[keep]
                    rows, cols = rows[: len(active)], cols[: len(active)]
            v = v_next
    if not batched:
        return u, v
    out_u[active], out_v[active] = u, v
    return out_u, out_v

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
    thr = _checks.finite_scalar(threshold, "threshold", nonneg=True)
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
