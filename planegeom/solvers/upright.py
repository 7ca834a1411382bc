"""Rotation restricted to a known axis (upright pairs): the 1-DOF closed form and one-plane hypotheses.

MP3D-like pairs share pitch and have no roll, so ``cam2_from_cam1`` rotates about the gravity axis
seen by the camera (``MP3D_UP_AXIS``; the axis a is the same in both camera frames since R a = a).
With Rodrigues, R(θ) x = cos θ (x - (a·x) a) + sin θ (a × x) + (a·x) a, so the weighted alignment
objective ``sum_j w_j y_j · R(θ) x_j`` equals A cos θ + B sin θ + const with
A = sum w (x·y - (a·x)(a·y)) and B = sum w y·(a × x), maximised by θ = atan2(B, A) (closed form,
no SVD). Normals parallel to the axis (floor, ceiling) carry no yaw information; where the data's
|(A, B)| is below ``rank_tol`` · sum w (one plane within about 13° of the axis at the default) the
rotation is the prior's projection onto the axis rotations.
"""

from __future__ import annotations

import numpy as np

from .. import _kernels as kern
from .. import validate
from ..planes import DEFAULT_RANK_TOL
from ._inputs import solver_inputs

__all__ = ["rotation_about_axis", "nearest_rotation_about_axis", "relpose_rotation_about_axis", "upright_hypotheses",
           "upright_axis"]


def upright_axis(axis, name: str = "upright_axis") -> np.ndarray:
    """A validated unit (3,) axis."""
    a = validate.as_float(axis, name)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected a 3-vector, got shape {a.shape}")
    norm = np.linalg.norm(a)
    if norm < 1e-12:
        raise ValueError(f"{name}: zero vector")
    if abs(norm - 1.0) > 1e-6:
        raise ValueError(f"{name}: expected a unit vector, got norm {norm:.6g}")
    return a / norm


def rotation_about_axis(axis: np.ndarray, angle) -> np.ndarray:
    """R(θ) = cos θ (I - a aᵀ) + sin θ [a]x + a aᵀ for a unit axis (3,) and angles (...,) radians."""
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    aa = np.outer(axis, axis)
    ax = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return c * (np.eye(3) - aa) + s * ax + aa


def _yaw_terms(axis, x, y, w):
    # A, B of the objective A cos θ + B sin θ for pairs x -> y (..., M, 3) weighted by w (..., M).
    # Component-wise products and ordered sums: a problem's terms do not depend on its batch or padding.
    ax_ = kern.rowdot(x, axis)
    ay = kern.rowdot(y, axis)
    A = kern.ordered_sum(w * (kern.rowdot(x, y) - ax_ * ay))
    B = kern.ordered_sum(w * kern.rowdot(y, np.cross(axis, x)))
    return A, B


def nearest_rotation_about_axis(R, axis) -> np.ndarray:
    """The rotation about ``axis`` (3,) closest to R (..., 3, 3) in the chordal (Frobenius) sense."""
    R = validate.rotations(R, "R")
    a = upright_axis(axis, "axis")
    # tr(R(θ)ᵀ R) = sum_k (R(θ) e_k) · (R e_k): the alignment objective of the pairs e_k -> R e_k.
    A, B = _yaw_terms(a, np.broadcast_to(np.eye(3), R.shape), np.swapaxes(R, -1, -2), np.ones(R.shape[:-1]))
    return rotation_about_axis(a, np.arctan2(B, A))


def _rotation_about_axis(n1, n2, w, R0, axis, rank_tol):
    A, B = _yaw_terms(axis, n1, n2, w)
    informed = np.hypot(A, B) > rank_tol * np.maximum(kern.ordered_sum(w), 1e-300)
    R_data = rotation_about_axis(axis, np.arctan2(B, A))
    R_prior = nearest_rotation_about_axis(R0, axis)
    return np.where(informed[..., None, None], R_data, R_prior), ~informed


def relpose_rotation_about_axis(n1, n2, axis, weights=None, valid=None, *, R0=None, rank_tol: float = DEFAULT_RANK_TOL):
    """Rotation about ``axis`` minimising ``sum_j w_j || R n1_j - n2_j ||^2`` (1-DOF closed form).

    n1, n2: (..., M, 3) unit normals; axis: unit (3,) in camera coordinates (the same in both views);
    weights, valid: (..., M); R0: optional (..., 3, 3) prior (default identity), used, projected onto
    the axis rotations, where the normals carry no yaw information. Returns (R (..., 3, 3),
    uninformed (...) bool). Never NaN.
    """
    a = upright_axis(axis, "axis")
    planes, w, R0, _, tol = solver_inputs(valid, weights, rank_tol, R0=R0, n1=n1, n2=n2)
    return _rotation_about_axis(planes["n1"], planes["n2"], w, R0, a, tol)


class upright_hypotheses:  # noqa: N801 - used like the function-style generator ``analytic_hypotheses``
    """One-plane hypotheses about a known axis: each correspondence fixes the yaw (when its normal is
    not parallel to the axis; otherwise the prior's projected yaw is kept) and moves t0 along n2 so the
    warped offset matches, ``d1 + n2 · t = d2``, the translation rule of ``one_plane_hypothesis``.
    Pass ``R0`` already projected onto the axis rotations to keep every hypothesis upright."""

    trusted_output = True

    def __init__(self, axis, rank_tol: float = DEFAULT_RANK_TOL):
        self.axis = upright_axis(axis)
        self.rank_tol = validate.finite_scalar(rank_tol, "rank_tol", positive_only=True)

    def __call__(self, R0, t0, n1, d1, n2, d2, valid):
        w = valid.astype(np.float64)[..., None]
        R, _ = _rotation_about_axis(n1[..., None, :], n2[..., None, :], w, R0[..., None, :, :], self.axis, self.rank_tol)
        r = d2 - d1 - kern.rowdot(n2, t0[..., None, :])
        t = t0[..., None, :] + r[..., None] * n2
        return R, t
