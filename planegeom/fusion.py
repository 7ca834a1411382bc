"""Fusion of pose hypotheses into one pose (paper Sec. 4.2: Avg, Min-Cost, Max-Score, Soft).

Hypotheses are K poses ``cam2_from_cam1`` per problem: R (..., K, 3, 3), t (..., K, 3), with an
optional (..., K) bool ``valid`` for padding. Rotations are averaged as the chordal L2 mean on SO(3)
(``planegeom.rotation_mean``), which does not depend on quaternion signs; translations as the
arithmetic mean. Min-Cost and Max-Score choose the rotation and the translation independently, as
the official code does.

The official Avg and Soft fuse the learned pose *features* and decode them; these analytic
counterparts fuse the poses themselves.
"""

from __future__ import annotations

import numpy as np

from . import validate
from . import _kernels as kern

__all__ = ["fuse_avg", "fuse_soft", "fuse_min_cost", "fuse_max_score", "FUSION_RULES", "FUSIONS"]


def _check_hypotheses(R, t, valid):
    R, t = validate.hypotheses(R, t)
    if R.shape[:-2] != t.shape[:-1]:
        raise ValueError(f"R, t: expected (..., K, 3, 3) and (..., K, 3) with equal (..., K), got {R.shape} and {t.shape}")
    if R.shape[-3] == 0:
        raise ValueError("R: empty hypothesis set (K = 0)")
    shape = t.shape[:-1]
    v = np.ones(shape, bool) if valid is None else validate.mask(valid, "valid", shape)
    if not np.all(v.any(axis=-1)):
        raise ValueError("valid: every problem needs at least one valid hypothesis")
    return R, t, v


def _normalised(w: np.ndarray, v: np.ndarray, name: str) -> np.ndarray:
    w = np.where(v, w, 0.0)
    total = kern.ordered_sum(w)[..., None]
    if np.any(total <= 0):
        raise ValueError(f"{name}: every problem needs positive weight on a valid hypothesis")
    return w / total


def _fuse_weighted(R, t, w_r, w_t):
    lead, K = R.shape[:-3], R.shape[-3]
    Rm, tm = kern.weighted_pose_mean(kern.mat_in(kern.flat(R, lead, (K, 3, 3))), kern.vec_in(kern.flat(t, lead, (K, 3))),
                                     kern.scal_in(kern.flat(w_r, lead, (K,))), kern.scal_in(kern.flat(w_t, lead, (K,))))
    return kern.mat_out(Rm).reshape(lead + (3, 3)), kern.vec_out(tm).reshape(lead + (3,))


def _take(R, t, i_r, i_t):
    R_sel = np.take_along_axis(R, i_r[..., None, None, None], axis=-3)[..., 0, :, :]
    t_sel = np.take_along_axis(t, i_t[..., None, None], axis=-2)[..., 0, :]
    return R_sel, t_sel


def fuse_avg(R, t, valid=None):
    """Uniform mean of the valid hypotheses (the paper's Avg: every weight 1 / (M + 1)).

    Returns (R (..., 3, 3), t (..., 3)).
    """
    R, t, v = _check_hypotheses(R, t, valid)
    w = _normalised(np.ones(v.shape), v, "valid")
    return _fuse_weighted(R, t, w, w)


def fuse_soft(R, t, score_r, score_t, valid=None):
    """Score-weighted mean (the paper's Soft): rotation weighted by score_r, translation by score_t.

    score_r, score_t: (..., K) non-negative scores, normalised over the valid hypotheses here
    (a softmax output passes through unchanged). Returns (R (..., 3, 3), t (..., 3)).
    """
    R, t, v = _check_hypotheses(R, t, valid)
    w_r = _normalised(validate.weights(score_r, "score_r", v.shape), v, "score_r")
    w_t = _normalised(validate.weights(score_t, "score_t", v.shape), v, "score_t")
    return _fuse_weighted(R, t, w_r, w_t)


def _argmin_valid(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.argmin(np.where(v, x, np.inf), axis=-1)


def fuse_min_cost(R, t, cost_r, cost_t, valid=None, *, return_index: bool = False):
    """Min-Cost: the rotation of the hypothesis with the least summed rotation cost, and independently
    the translation of the hypothesis with the least summed translation cost.

    cost_r, cost_t: (..., K, M) per-correspondence costs (``plane_costs``) or (..., K) totals.
    Ties go to the lowest index. Returns (R, t), plus (rot_index, trans_index) (...) when
    ``return_index``.
    """
    R, t, v = _check_hypotheses(R, t, valid)
    totals = []
    for name, c in (("cost_r", cost_r), ("cost_t", cost_t)):
        c = validate.as_float(c, name)
        if c.shape[:-1] == v.shape:
            c = kern.ordered_sum(c)
        if c.shape != v.shape:
            raise ValueError(f"{name}: expected shape {v.shape} or {v.shape} + (M,), got {c.shape}")
        totals.append(c)
    i_r, i_t = _argmin_valid(totals[0], v), _argmin_valid(totals[1], v)
    out = _take(R, t, i_r, i_t)
    return (*out, i_r, i_t) if return_index else out


def fuse_max_score(R, t, score_r, score_t, valid=None, *, return_index: bool = False):
    """Max-Score: the rotation of the highest rotation score and, independently, the translation of
    the highest translation score. score_r, score_t: (..., K). Ties go to the lowest index.
    Returns (R, t), plus (rot_index, trans_index) when ``return_index``.
    """
    R, t, v = _check_hypotheses(R, t, valid)
    s_r = validate.as_float(score_r, "score_r")
    s_t = validate.as_float(score_t, "score_t")
    for name, s in (("score_r", s_r), ("score_t", s_t)):
        if s.shape != v.shape:
            raise ValueError(f"{name}: expected shape {v.shape}, got {s.shape}")
    i_r, i_t = _argmin_valid(-s_r, v), _argmin_valid(-s_t, v)
    out = _take(R, t, i_r, i_t)
    return (*out, i_r, i_t) if return_index else out


# The fusion rules of ``oneplane_ransac``, on inputs it has already checked: hypotheses R (..., K, 3, 3),
# t (..., K, 3), valid (..., K), summed costs (..., K), scores (..., K) -> (R (..., 3, 3), t (..., 3)).

def _rule_avg(R, t, valid, total_r, total_t, score_r, score_t):
    ones = np.ones(valid.shape)
    return _fuse_weighted(R, t, _normalised(ones, valid, "scorer"), _normalised(ones, valid, "scorer"))


def _rule_soft(R, t, valid, total_r, total_t, score_r, score_t):
    w_r, w_t = (validate.weights(s, "scorer", valid.shape) for s in (score_r, score_t))
    return _fuse_weighted(R, t, _normalised(w_r, valid, "scorer"), _normalised(w_t, valid, "scorer"))


def _rule_min_cost(R, t, valid, total_r, total_t, score_r, score_t):
    return _take(R, t, _argmin_valid(total_r, valid), _argmin_valid(total_t, valid))


def _rule_max_score(R, t, valid, total_r, total_t, score_r, score_t):
    return _take(R, t, _argmin_valid(-score_r, valid), _argmin_valid(-score_t, valid))


#: Fusion name -> rule (paper Sec. 4.2), as ``oneplane_ransac`` and the fusion refiners use them.
FUSION_RULES = {"avg": _rule_avg, "min-cost": _rule_min_cost, "max-score": _rule_max_score, "soft": _rule_soft}
#: The fusion names, in the paper's order.
FUSIONS = tuple(FUSION_RULES)
