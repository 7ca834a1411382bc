"""Translation from plane offsets: weighted least squares on ``n2 . t = d2 - d1`` with a prior."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._inputs import solver_inputs
from .. import _kernels as kern
from ..planes import DEFAULT_RANK_TOL, _observed

__all__ = ["TranslationFit", "relpose_translation_from_offsets"]


@dataclass(frozen=True, eq=False)
class TranslationFit:
    """Result of ``relpose_translation_from_offsets``.

    t: (..., 3) translations in metres; rank: (...) number of observable directions (0..3);
    singular_values: (..., 3) of the sqrt(weight)-scaled normal stack, descending.
    """

    t: np.ndarray
    rank: np.ndarray
    singular_values: np.ndarray


def _translation_from_offsets(n, d1, d2, w, t0, rank_tol):
    # The plane offset equation of a warped view-1 plane, d1 + n . t = d2 (n = R n1 ~ n2), is linear in t.
    # Directions with singular value <= rank_tol * sigma_max are not observable; t keeps t0 there.
    # Ordered sums over the correspondences: a problem's result does not depend on its batch or padding.
    G = kern.ordered_matsum(w, n, n)
    r = d2 - d1 - kern.rowdot(n, t0[..., None, :])
    g = kern.ordered_vecsum(w * r, n)
    lam, V = np.linalg.eigh(G)
    lam, V = lam[..., ::-1], V[..., :, ::-1]
    sv = np.sqrt(np.clip(lam, 0.0, None))
    keep = _observed(sv, rank_tol)
    inv = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)
    coef = inv * kern.rowdot(np.swapaxes(V, -1, -2), g[..., None, :])  # (V^T g)_k / lambda_k
    dt = kern.rowdot(V, coef[..., None, :])
    return t0 + dt, keep.sum(axis=-1), sv


def relpose_translation_from_offsets(n2, d1, d2, weights=None, valid=None, *, t0=None,
                                     rank_tol: float = DEFAULT_RANK_TOL) -> TranslationFit:
    """Translation t minimising ``sum_j w_j (n2_j . t - (d2_j - d1_j))^2``, anchored at a prior t0.

    n2: (..., M, 3) unit normals in view 2 (the view-1 normals rotated into view 2, ``R n1``,
    work equally); d1, d2: (..., M) positive offsets (metres) of the matched planes in views 1 and 2;
    weights: (..., M) non-negative; valid: (..., M) bool; t0: optional (..., 3) prior translation
    (default 0). Convention: ``cam2_from_cam1``, so a view-1 plane has offset ``d1 + n2 . t`` in view 2.

    The solution is t0 plus the least-squares correction restricted to the observable directions
    (the eigen-directions of ``sum w n2 n2^T`` with singular value above ``rank_tol * sigma_max``);
    along the other directions t equals t0. ``rank`` reports how many directions were observable.
    """
    planes, w, _, t0, tol = solver_inputs(valid, weights, rank_tol, t0=t0, n2=n2, d1=d1, d2=d2)
    t, rank, sv = _translation_from_offsets(planes["n2"], planes["d1"], planes["d2"], w, t0, tol)
    return TranslationFit(t, rank, sv)
