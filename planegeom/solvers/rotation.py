"""Rotation from matched plane normals: weighted Kabsch / SVD, with a prior for degenerate sets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._inputs import solver_inputs
from .. import _kernels as kern
from ..planes import DEFAULT_RANK_TOL, _normal_rank
from ..rotations import _align

__all__ = ["RotationFit", "relpose_rotation_from_normals"]


@dataclass(frozen=True, eq=False)
class RotationFit:
    """Result of ``relpose_rotation_from_normals``.

    R: (..., 3, 3) rotations; rank: (...) numerical rank of the weighted view-2 normals;
    degenerate: (...) bool, True where rank < 2 (the rotation about the common normal is not
    observable and was taken from the prior).
    """

    R: np.ndarray
    rank: np.ndarray
    degenerate: np.ndarray


def _kabsch(n1: np.ndarray, n2: np.ndarray, w: np.ndarray) -> np.ndarray:
    # argmax_R sum_j w_j n2_j . (R n1_j): with H = sum_j w_j n2_j n1_j^T = U S V^T, R = U diag(1, 1, det(U V^T)) V^T.
    H = kern.ordered_matsum(w, n2, n1)  # in index order: independent of the batch and its padding
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    return U @ Vt


def _common_directions(n1: np.ndarray, n2: np.ndarray, w: np.ndarray):
    # Weighted mean directions of a (nearly) parallel normal set; normals pointing the opposite way of
    # the heaviest one are flipped first (in both views alike), so antiparallel planes do not cancel.
    if n1.shape[-2] == 0:
        return [np.zeros(n1.shape[:-2] + (3,))] * 2
    ref = np.take_along_axis(n1, np.argmax(w, axis=-1)[..., None, None], axis=-2)
    s = np.where(kern.rowdot(n1, ref) < 0, -w, w)
    out = []
    for n in (n1, n2):
        m = kern.ordered_vecsum(s, n)
        norm = np.linalg.norm(m, axis=-1, keepdims=True)
        out.append(m / np.where(norm > 0, norm, 1.0))
    return out


def _rotation_from_normals(n1, n2, w, R0, rank_tol, rank=None):
    if rank is None:
        rank, _ = _normal_rank(n2, w, rank_tol)
    R = _kabsch(n1, n2, w)
    degenerate = rank < 2
    if np.any(degenerate):
        # Smallest change of the prior that aligns the common normal direction; the prior itself at rank 0.
        m1, m2 = _common_directions(n1, n2, w)
        a = np.einsum("...ij,...j->...i", R0, m1)
        ok = (rank == 1) & (np.linalg.norm(m2, axis=-1) > 0.5)
        a = np.where(ok[..., None], a, np.array([0.0, 0.0, 1.0]))
        b = np.where(ok[..., None], m2, np.array([0.0, 0.0, 1.0]))
        aligned = _align(a, b, then=R0)
        R = np.where(degenerate[..., None, None], aligned, R)
    return R, rank, degenerate


def relpose_rotation_from_normals(n1, n2, weights=None, valid=None, *, R0=None,
                                  rank_tol: float = DEFAULT_RANK_TOL) -> RotationFit:
    """Rotation R minimising ``sum_j w_j || R n1_j - n2_j ||^2`` (weighted Kabsch, SVD).

    n1, n2: (..., M, 3) unit normals of matched planes in views 1 and 2; weights: (..., M)
    non-negative (default 1); valid: (..., M) bool (False rows are ignored); R0: optional
    (..., 3, 3) prior rotation (default identity) used where the normals do not determine R.
    rank_tol: relative singular-value threshold of the normal rank (``planegeom.normal_rank``).

    Needs two non-parallel normals (rank >= 2). Where the rank is 1 the result is the smallest
    rotation change of R0 that takes R0 n1 onto n2 (mean directions), where it is 0 (no valid
    correspondence) R0 itself; both are flagged ``degenerate``. Never NaN.
    Reference: Kabsch, Acta Cryst. A 1976; Umeyama, PAMI 1991.
    """
    planes, w, R0, _, tol = solver_inputs(valid, weights, rank_tol, R0=R0, n1=n1, n2=n2)
    R, rank, degenerate = _rotation_from_normals(planes["n1"], planes["n2"], w, R0, tol)
    return RotationFit(R, rank, degenerate)
