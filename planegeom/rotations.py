"""Rotation utilities: quaternion conversions, the smallest aligning rotation, projection and means on SO(3).

Convention: rotation matrices act on column vectors, ``x' = R @ x``; quaternions are ``(w, x, y, z)``
(Hamilton) in every public function. Conversions go through ``scipy.spatial.transform.Rotation``
with ``scalar_first=True``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from . import validate
from . import _kernels as kern

__all__ = [
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "rotation_between",
    "project_to_so3",
    "rotation_mean",
    "rotation_angle_deg",
    "left_jacobian",
]


def quat_wxyz_to_matrix(q, *, normalize: bool = False) -> np.ndarray:
    """Rotation matrices from quaternions.

    q: (..., 4) quaternions (w, x, y, z). Unit norm within 1e-5 is required unless ``normalize``,
    in which case any non-zero quaternion is normalised first.
    Returns (..., 3, 3). q and -q give the same matrix.
    """
    return _quat_wxyz_to_matrix(q, normalize, "q")


def _quat_wxyz_to_matrix(q, normalize: bool, name: str) -> np.ndarray:
    q = validate.as_float(q, name, trailing=(4,))
    norms = np.linalg.norm(q, axis=-1)
    if np.any(norms < 1e-12):
        raise ValueError(f"{name}: zero quaternion")
    if not normalize and np.any(np.abs(norms - 1.0) > validate.QUAT_TOL):
        worst = norms.flat[np.argmax(np.abs(norms - 1.0))]
        raise ValueError(f"{name}: expected unit quaternions (w, x, y, z), got norm {worst:.6g}; pass normalize=True")
    flat = q.reshape(-1, 4)
    if flat.shape[0] == 0:
        return np.zeros(q.shape[:-1] + (3, 3))
    mats = Rotation.from_quat(flat, scalar_first=True).as_matrix()
    return mats.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(R, *, canonical: bool = True) -> np.ndarray:
    """Quaternions (w, x, y, z) of rotation matrices R (..., 3, 3) -> (..., 4).

    canonical: flip the sign so that w >= 0 (the official data's convention for ground truth).
    """
    return _quat_wxyz_of(validate.rotations(R, "R"), canonical)


def _quat_wxyz_of(R: np.ndarray, canonical: bool = True) -> np.ndarray:
    """``matrix_to_quat_wxyz`` of rotations that are already checked."""
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2] + (4,))
    q = Rotation.from_matrix(flat).as_quat(canonical=canonical, scalar_first=True)
    return q.reshape(R.shape[:-2] + (4,))


def rotation_angle_deg(R) -> np.ndarray:
    """Rotation angle (geodesic distance to the identity) of R (..., 3, 3), in degrees, in [0, 180]."""
    R = validate.rotations(R, "R")
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2])
    return np.degrees(Rotation.from_matrix(flat).magnitude()).reshape(R.shape[:-2])


def _align(a: np.ndarray, b: np.ndarray, then: np.ndarray | None = None) -> np.ndarray:
    """Batch-first ``rotation_between`` without checks: a, b (..., 3); then (..., 3, 3) or None."""
    lead = np.broadcast_shapes(a.shape[:-1], b.shape[:-1], () if then is None else then.shape[:-2])
    R = kern.rotation_between(kern.vec_in(kern.flat(a, lead, (3,))), kern.vec_in(kern.flat(b, lead, (3,))),
                              None if then is None else kern.mat_in(kern.flat(then, lead, (3, 3))))
    return np.ascontiguousarray(kern.mat_out(R)).reshape(lead + (3, 3))


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b: ``R @ a = b``.

    a, b: (..., 3) unit vectors (broadcast). Returns (..., 3, 3), a proper rotation to rounding.
    The rotation axis is a x b and the angle is the angle between a and b. Within 1e-6 of exactly
    opposite vectors, where that axis is not determined, a half-turn that maps a onto b is returned
    (it differs from the smallest rotation by at most about 1e-6 rad).
    """
    a = validate.unit_vectors(a, "a")
    b = validate.unit_vectors(b, "b")
    validate.lead_shape(a=(a, 1), b=(b, 1))
    return _align(a, b)


def _project_to_so3(X: np.ndarray) -> np.ndarray:
    lead = X.shape[:-2]
    out = kern.project_to_so3(kern.mat_in(X.reshape((-1, 3, 3))))
    return np.ascontiguousarray(kern.mat_out(out)).reshape(lead + (3, 3))


def project_to_so3(X) -> np.ndarray:
    """The rotation nearest to each 3x3 matrix in Frobenius norm (det +1 enforced).

    X: (..., 3, 3) finite matrices. Returns (..., 3, 3). For a matrix of rank < 2 the answer is not
    unique; one nearest rotation is returned.
    """
    X = validate.as_float(X, "X", trailing=(3, 3))
    return _project_to_so3(X)


def _rotation_mean(R: np.ndarray, w: np.ndarray) -> np.ndarray:
    lead, K = R.shape[:-3], R.shape[-3]
    mean = kern.rotation_mean(kern.mat_in(kern.flat(R, lead, (K, 3, 3))), kern.scal_in(kern.flat(w, lead, (K,))))
    return np.ascontiguousarray(kern.mat_out(mean)).reshape(lead + (3, 3))


def rotation_mean(R, weights=None, valid=None) -> np.ndarray:
    """Weighted chordal L2 mean of rotations: the projection of sum_k w_k R_k onto SO(3).

    R: (..., K, 3, 3) rotations; weights: (..., K) non-negative (default uniform); valid: (..., K)
    bool, rows to include. Returns (..., 3, 3). Being defined on matrices, the mean does not depend on
    the sign of any quaternion. Reference: Hartley, Trumpf, Dai, Li, "Rotation averaging", IJCV 2013.
    Raises ValueError where no valid row has positive weight.
    """
    R = validate.rotations(R, "R")
    if R.ndim < 3:
        raise ValueError(f"R: expected shape (..., K, 3, 3), got {R.shape}")
    shape = R.shape[:-2]
    w = np.ones(shape) if weights is None else validate.weights(weights, "weights", shape)
    if valid is not None:
        w = np.where(validate.mask(valid, "valid", shape), w, 0.0)
    total = kern.ordered_sum(w)
    if np.any(total <= 0):
        raise ValueError("weights: every rotation set needs at least one valid row with positive weight")
    return _rotation_mean(R, w / total[..., None])


def left_jacobian(rotvecs) -> np.ndarray:
    """The left Jacobian J_l (..., 3, 3) of SO(3) at rotation vectors (..., 3), radians:
    Exp(phi + d) = Exp(J_l(phi) d) Exp(phi) to first order (scipy's ``Rotation`` has no Jacobians)."""
    w = validate.as_float(rotvecs, "rotvecs", trailing=(3,))
    return np.moveaxis(kern.left_jacobian(np.moveaxis(w, -1, 0)), (0, 1), (-2, -1))
