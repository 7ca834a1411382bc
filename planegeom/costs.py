"""Rotation and translation costs of pose hypotheses against plane correspondences.

Paper Eq. (16) ``eq:cost_pose``, as the official NOPE-SAC code computes them
(research/nopesac_official.md section 2.5), for hypothesis k = (R_k, t_k) and correspondence j:

* rotation cost    ``C_r[k, j] = || R_k n1_j - n2_j ||``  (distance of unit normals, in [0, 2], not an angle);
* translation cost ``C_t[k, j] = || d1'_j n1'_j - d2_j n2_j ||`` with ``n1' = R_k n1`` and the signed
  warped offset ``d1' = d1 + n1' . t_k``: the distance of the planes' foot points in view 2 (metres).

Both are invariant to the OpenCV / Habitat axis flip, so they are computed in OpenCV axes.
"""

from __future__ import annotations

import numpy as np

from . import _checks
from .planes import _official_warp_scale

__all__ = ["plane_costs"]


def _warp_terms(Rf, tf, n1f, d1f):
    """For flat R (N, K, 3, 3), t (N, K, 3), n1 (N, M, 3), d1 (N, 1, M): the components of R_k n1_j as
    a (N, K, 3, M) array and the signed warped offsets d1 + (R n1) . t as (N, K, M)."""
    N, K = Rf.shape[:2]
    M = n1f.shape[-2]
    n1T = np.swapaxes(n1f, -1, -2)
    Rn = np.matmul(Rf.reshape(N, K * 3, 3), n1T).reshape(N, K, 3, M)  # one stacked matmul
    u = np.einsum("nkj,nkji->nki", tf, Rf)  # R^T t, so that (R n1) . t = n1 . (R^T t)
    return Rn, np.matmul(u, n1T) + d1f


def _plane_costs(R, t, n1, d1, n2, d2, valid, offset_eps=0.0):
    """Costs without validation. R (..., K, 3, 3), t (..., K, 3), planes (..., M, ·), valid (..., M)."""
    K, M = R.shape[-3], n1.shape[-2]
    lead = np.broadcast_shapes(R.shape[:-3], t.shape[:-2], n1.shape[:-2], n2.shape[:-2], d1.shape[:-1], d2.shape[:-1])
    N = int(np.prod(lead))
    Rf = np.broadcast_to(R, lead + (K, 3, 3)).reshape(N, K, 3, 3)
    tf = np.broadcast_to(t, lead + (K, 3)).reshape(N, K, 3)
    n1f, n2f = (np.broadcast_to(x, lead + (M, 3)).reshape(N, M, 3) for x in (n1, n2))
    d1f, d2f = (np.broadcast_to(x, lead + (M,)).reshape(N, 1, M) for x in (d1, d2))
    Rn, s = _warp_terms(Rf, tf, n1f, d1f)
    x, y, z = Rn[:, :, 0], Rn[:, :, 1], Rn[:, :, 2]
    a, b, c = (n2f[:, None, :, i] for i in range(3))
    cost_r = np.sqrt((x - a) ** 2 + (y - b) ** 2 + (z - c) ** 2)
    s = _official_warp_scale(s, d1f, offset_eps)
    cost_t = np.sqrt((s * x - d2f * a) ** 2 + (s * y - d2f * b) ** 2 + (s * z - d2f * c) ** 2)
    vf = np.broadcast_to(valid, lead + (M,)).reshape(N, 1, M)
    if not vf.all():
        cost_r = np.where(vf, cost_r, 0.0)
        cost_t = np.where(vf, cost_t, 0.0)
    return cost_r.reshape(lead + (K, M)), cost_t.reshape(lead + (K, M))


def plane_costs(R, t, n1, d1, n2, d2, valid=None, *, offset_eps: float = 0.0):
    """Rotation and translation cost of every (hypothesis, correspondence) pair (paper Eq. (16)).

    R: (..., K, 3, 3) and t: (..., K, 3), the K hypotheses ``cam2_from_cam1``;
    n1, n2: (..., M, 3) unit normals and d1, d2: (..., M) positive offsets (metres) of the M
    correspondences in views 1 and 2; valid: optional (..., M) bool, False for padding.
    offset_eps: 1e-5 reproduces the official warp's ``(|p| + 1e-5)^2`` denominator exactly; the
    default 0 is the exact geometry.

    Returns (cost_r, cost_t), each (..., K, M); padding columns are 0 (the official mask M[k, j]).
    For a single pose pass ``R[..., None, :, :]`` and ``t[..., None, :]``.
    """
    R = _checks.rotations(R, "R")
    t = _checks.as_float(t, "t", trailing=(3,))
    if R.ndim < 3 or t.ndim < 2 or R.shape[-3] != t.shape[-2]:
        raise ValueError(f"R, t: expected (..., K, 3, 3) and (..., K, 3) with the same K, got {R.shape} and {t.shape}")
    planes, v = _checks.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    n1, d1, n2, d2 = planes["n1"], planes["d1"], planes["n2"], planes["d2"]
    _checks.lead_shape(R=(R, 3), t=(t, 2), n1=(n1, 2))
    eps = _checks.finite_scalar(offset_eps, "offset_eps", nonneg=True)
    return _plane_costs(R, t, n1, d1, n2, d2, v, eps)
