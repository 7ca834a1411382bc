"""Closed-form relative pose from plane correspondences: Kabsch on the normals, least squares on the offsets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._inputs import solver_inputs
from ..planes import DEFAULT_RANK_TOL
from .rotation import _rotation_from_normals
from .translation import _translation_from_offsets

__all__ = ["PlanePoseFit", "relpose_closed_form", "relpose_3pl"]


@dataclass(frozen=True, eq=False)
class PlanePoseFit:
    """A pose fitted to plane correspondences.

    R: (..., 3, 3), t: (..., 3) the pose ``cam2_from_cam1``; rank: (...) numerical rank of the
    matched view-2 normals; degenerate: (...) bool, True where the correspondences do not fix the
    whole pose (rank < 3 for a full fit) and the prior filled the free directions.
    """

    R: np.ndarray
    t: np.ndarray
    rank: np.ndarray
    degenerate: np.ndarray


def _closed_form(n1, d1, n2, d2, w, R0, t0, rank_tol):
    # Both solvers need the rank of the weighted view-2 normals; the translation's eigen-decomposition gives it.
    t, rank, _ = _translation_from_offsets(n2, d1, d2, w, t0, rank_tol)
    R, _, _ = _rotation_from_normals(n1, n2, w, R0, rank_tol, rank)
    return R, t, rank


def relpose_closed_form(n1, d1, n2, d2, weights=None, valid=None, *, R0=None, t0=None,
                        rank_tol: float = DEFAULT_RANK_TOL) -> PlanePoseFit:
    """Relative pose from M plane correspondences in closed form.

    n1, n2: (..., M, 3) unit normals; d1, d2: (..., M) positive offsets (metres); weights: (..., M)
    non-negative; valid: (..., M) bool; R0 (..., 3, 3), t0 (..., 3): optional prior pose
    (default identity) that fixes what the planes leave free.

    R is the weighted Kabsch rotation of the normals (``relpose_rotation_from_normals``), t the
    least-squares solution of ``n2 . t = d2 - d1`` anchored at t0 (``relpose_translation_from_offsets``).
    With rank 3 the prior does not matter; with rank 2 the translation along the free direction is
    t0's; with rank 1 also the rotation about the normal is R0's. Never NaN.
    """
    planes, w, R0, t0, tol = solver_inputs(valid, weights, rank_tol, R0=R0, t0=t0, n1=n1, d1=d1, n2=n2, d2=d2)
    R, t, rank = _closed_form(planes["n1"], planes["d1"], planes["n2"], planes["d2"], w, R0, t0, tol)
    return PlanePoseFit(R, t, rank, rank < 3)


def relpose_3pl(n1, d1, n2, d2, *, R0=None, t0=None, rank_tol: float = DEFAULT_RANK_TOL) -> PlanePoseFit:
    """Minimal solver: the relative pose from exactly three plane correspondences.

    n1, n2: (..., 3, 3) three unit normals per view (rows); d1, d2: (..., 3) positive offsets.
    With three independent normals the pose is unique: R aligns the normals (Kabsch, exact on
    consistent data) and t solves the 3x3 system ``n2_j . t = d2_j - d1_j``.
    ``degenerate`` is True where the normals have rank < 3 (parallel or coplanar normals); the pose is
    then completed from the prior (R0, t0; default identity) along the free directions.
    """
    for name, x, want in (("n1", n1, (3, 3)), ("n2", n2, (3, 3)), ("d1", d1, (3,)), ("d2", d2, (3,))):
        if x is None:
            raise ValueError(f"{name}: required, got None")
        shape = np.shape(x)
        if len(shape) < len(want) or tuple(shape[len(shape) - len(want):]) != want:
            raise ValueError(f"{name}: relpose_3pl takes exactly three correspondences, expected (..., "
                             f"{', '.join(map(str, want))}), got {shape}")
    return relpose_closed_form(n1, d1, n2, d2, R0=R0, t0=t0, rank_tol=rank_tol)
