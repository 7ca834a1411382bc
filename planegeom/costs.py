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

from . import validate
from . import _kernels as kern

__all__ = ["plane_costs"]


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
    R, t = validate.hypotheses(R, t)
    planes, v = validate.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    n1, d1, n2, d2 = planes["n1"], planes["d1"], planes["n2"], planes["d2"]
    validate.lead_shape(R=(R, 3), t=(t, 2), n1=(n1, 2))
    eps = validate.finite_scalar(offset_eps, "offset_eps", nonneg=True)
    K, M = R.shape[-3], v.shape[-1]
    lead = np.broadcast_shapes(R.shape[:-3], t.shape[:-2], v.shape[:-1])
    cost_r, cost_t = kern.costs(
        kern.mat_in(kern.flat(R, lead, (K, 3, 3))), kern.vec_in(kern.flat(t, lead, (K, 3))),
        kern.vec_in(kern.flat(n1, lead, (M, 3))), kern.scal_in(kern.flat(d1, lead, (M,))),
        kern.vec_in(kern.flat(n2, lead, (M, 3))), kern.scal_in(kern.flat(d2, lead, (M,))), eps)
    if not v.all():
        pad = ~kern.scal_in(kern.flat(v, lead, (M,)))
        cost_r[:, pad] = 0.0
        cost_t[:, pad] = 0.0
    return (kern.scal_out(cost_r).reshape(lead + (K, M)), kern.scal_out(cost_t).reshape(lead + (K, M)))
