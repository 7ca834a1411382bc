"""Rotation utilities: quaternion conversions, the smallest aligning rotation, projection and means on SO(3).

Convention: rotation matrices act on column vectors, ``x' = R @ x``; quaternions are ``(w, x, y, z)``
(Hamilton) in every public function. Conversions go through ``scipy.spatial.transform.Rotation``
with ``scalar_first=True``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from . import _checks

__all__ = [
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "rotation_between",
    "project_to_so3",
    "rotation_mean",
    "rotation_angle_deg",
]


def quat_wxyz_to_matrix(q, *, normalize: bool = False) -> np.ndarray:
    """Rotation matrices from quaternions.

    q: (..., 4) quaternions (w, x, y, z). Unit norm within 1e-5 is required unless ``normalize``,
    in which case any non-zero quaternion is normalised first.
    Returns (..., 3, 3). q and -q give the same matrix.
    """
    q = _checks.as_float(q, "q", trailing=(4,))
    norms = np.linalg.norm(q, axis=-1)
    if np.any(norms < 1e-12):
        raise ValueError("q: zero quaternion")
    if not normalize and np.any(np.abs(norms - 1.0) > _checks.QUAT_TOL):
        worst = norms.flat[np.argmax(np.abs(norms - 1.0))]
        raise ValueError(f"q: expected unit quaternions (w, x, y, z), got norm {worst:.6g}; pass normalize=True")
    flat = q.reshape(-1, 4)
    if flat.shape[0] == 0:
        return np.zeros(q.shape[:-1] + (3, 3))
    mats = Rotation.from_quat(flat, scalar_first=True).as_matrix()
    return mats.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(R, *, canonical: bool = True) -> np.ndarray:
    """Quaternions (w, x, y, z) of rotation matrices R (..., 3, 3) -> (..., 4).

    canonical: flip the sign so that w >= 0 (the official data's convention for ground truth).
    """
    R = _checks.rotations(R, "R")
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2] + (4,))
    q = Rotation.from_matrix(flat).as_quat(canonical=canonical, scalar_first=True)
    return q.reshape(R.shape[:-2] + (4,))


def rotation_angle_deg(R) -> np.ndarray:
    """Rotation angle (geodesic distance to the identity) of R (..., 3, 3), in degrees, in [0, 180]."""
    R = _checks.rotations(R, "R")
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2])
    return np.degrees(Rotation.from_matrix(flat).magnitude()).reshape(R.shape[:-2])


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Hand-written because scipy's Rotation.align_vectors is not batched over many vector pairs.
    # Rodrigues form R = I + [v]x + [v]x^2 / (1 + c) with v = a x b, c = a . b.
    v = np.cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    antipodal = c < -1.0 + 1e-12
    denom = np.where(antipodal, 1.0, 1.0 + c)
    K = _skew(v)
    R = np.eye(3) + K + (K @ K) / denom[..., None, None]
    if np.any(antipodal):
        # Half-turn about an axis orthogonal to a: the basis vector least aligned with a, made orthogonal.
        aa = a[antipodal]
        e = np.eye(3)[np.argmin(np.abs(aa), axis=-1)]
        u = e - np.einsum("ni,ni->n", e, aa)[:, None] * aa
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        R[antipodal] = 2.0 * u[:, :, None] * u[:, None, :] - np.eye(3)
    return R


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b: ``R @ a = b``.

    a, b: (..., 3) unit vectors (broadcast). Returns (..., 3, 3).
    The rotation axis is a x b and the angle is the angle between a and b. For exactly opposite
    vectors (a . b < -1 + 1e-12) the smallest rotation is not unique; the half-turn about the
    coordinate axis least aligned with a (made orthogonal to a) is returned.
    """
    a = _checks.unit_vectors(a, "a")
    b = _checks.unit_vectors(b, "b")
    shape = _checks.lead_shape(a=(a, 1), b=(b, 1))
    return _rotation_between(np.broadcast_to(a, shape + (3,)), np.broadcast_to(b, shape + (3,)))


def _inverse_transpose_3x3(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Cofactor matrix divided by the determinant equals inv(X)^T; elementwise, so fast for batches.
    c0 = np.cross(X[..., 1, :], X[..., 2, :])
    c1 = np.cross(X[..., 2, :], X[..., 0, :])
    c2 = np.cross(X[..., 0, :], X[..., 1, :])
    det = np.einsum("...i,...i->...", X[..., 0, :], c0)
    cof = np.stack([c0, c1, c2], axis=-2)
    return cof, det


def _project_to_so3(X: np.ndarray, iterations: int = 12) -> np.ndarray:
    # Nearest rotation in Frobenius norm (the orthogonal polar factor with det +1).
    # Batched numpy SVD costs ~3 us per 3x3 matrix, too slow for the core's throughput target, so the
    # well-conditioned rows use the scaled Newton iteration X <- (g X + X^-T / g) / 2 (Higham 1986)
    # and the rest (det <= 0 or nearly singular, or not converged) use the SVD.
    out = np.empty_like(X)
    if X.size == 0:
        return out
    scale = np.sqrt(np.einsum("...ij,...ij->...", X, X) / 3.0)
    Y = X / np.where(scale > 0, scale, 1.0)[..., None, None]
    _, det0 = _inverse_transpose_3x3(Y)
    good = det0 > 1e-3
    Z = Y[good]
    for _ in range(iterations):
        cof, det = _inverse_transpose_3x3(Z)
        inv_t = cof / det[..., None, None]
        g = np.sqrt(np.sqrt(np.einsum("...ij,...ij->...", inv_t, inv_t) / np.einsum("...ij,...ij->...", Z, Z)))
        Z = 0.5 * (g[..., None, None] * Z + inv_t / g[..., None, None])
    err = np.abs(np.swapaxes(Z, -1, -2) @ Z - np.eye(3)).max(axis=(-2, -1)) if Z.size else np.zeros(0)
    converged = err < 1e-13
    idx_good = np.flatnonzero(good.reshape(-1))
    flat_out = out.reshape(-1, 3, 3)
    flat_out[idx_good[converged]] = Z[converged]
    rest = np.setdiff1d(np.arange(flat_out.shape[0]), idx_good[converged])
    if rest.size:
        U, _, Vt = np.linalg.svd(Y.reshape(-1, 3, 3)[rest])
        d = np.sign(np.linalg.det(U @ Vt))
        d = np.where(d == 0, 1.0, d)
        U[..., :, 2] *= d[:, None]
        flat_out[rest] = U @ Vt
    return flat_out.reshape(X.shape)


def project_to_so3(X) -> np.ndarray:
    """The rotation nearest to each 3x3 matrix in Frobenius norm (det +1 enforced).

    X: (..., 3, 3) finite matrices. Returns (..., 3, 3). For a matrix of rank < 2 the answer is not
    unique; one nearest rotation is returned.
    """
    X = _checks.as_float(X, "X", trailing=(3, 3))
    return _project_to_so3(X)


def _rotation_mean(R: np.ndarray, w: np.ndarray) -> np.ndarray:
    return _project_to_so3(np.einsum("...k,...kij->...ij", w, R))


def rotation_mean(R, weights=None, valid=None) -> np.ndarray:
    """Weighted chordal L2 mean of rotations: the projection of sum_k w_k R_k onto SO(3).

    R: (..., K, 3, 3) rotations; weights: (..., K) non-negative (default uniform); valid: (..., K)
    bool, rows to include. Returns (..., 3, 3). Being defined on matrices, the mean does not depend on
    the sign of any quaternion. Reference: Hartley, Trumpf, Dai, Li, "Rotation averaging", IJCV 2013.
    Raises ValueError where no valid row has positive weight.
    """
    R = _checks.rotations(R, "R")
    if R.ndim < 3:
        raise ValueError(f"R: expected shape (..., K, 3, 3), got {R.shape}")
    shape = R.shape[:-2]
    w = np.ones(shape) if weights is None else _checks.weights(weights, "weights", shape)
    if valid is not None:
        w = np.where(_checks.mask(valid, "valid", shape), w, 0.0)
    total = w.sum(axis=-1)
    if np.any(total <= 0):
        raise ValueError("weights: every rotation set needs at least one valid row with positive weight")
    return _rotation_mean(R, w / total[..., None])
