"""One-plane RANSAC: one pose hypothesis per plane correspondence, scored against all, then fused.

The structure of NOPE-SAC's pose refinement (paper Sec. 4; research/nopesac_official.md sections
2.4 to 2.7) with pluggable parts:

1. hypotheses: row 0 is the initial pose, rows 1..M come from a *generator* (here the analytic
   ``one_plane_hypothesis``; the learned one-plane head plugs in the same way);
2. costs: ``plane_costs`` of every hypothesis against every correspondence (paper Eq. (16));
3. scores: a *scorer* maps the costs to a distribution over the valid hypotheses;
4. fusion: Avg, Min-Cost, Max-Score or Soft (``planegeom.fusion``).

As in the official inference, a problem with no correspondence returns the initial pose and one
with a single correspondence returns that correspondence's hypothesis, whatever the fusion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from . import _checks
from .costs import _plane_costs
from .fusion import _fuse_weighted, _take
from .solvers.one_plane import _one_plane_hypothesis

__all__ = [
    "HypothesisGenerator",
    "HypothesisScorer",
    "analytic_hypotheses",
    "SoftInlierScorer",
    "OnePlaneOptions",
    "OnePlaneResult",
    "FUSIONS",
    "oneplane_ransac",
]


class HypothesisGenerator(Protocol):
    """Makes one pose per correspondence: (R0 (..., 3, 3), t0 (..., 3), n1, d1, n2, d2, valid) with
    planes (..., M, 3) / (..., M) and valid (..., M) -> (R (..., M, 3, 3), t (..., M, 3)).
    Rows of invalid correspondences may hold any rotation; they are never used."""

    def __call__(self, R0, t0, n1, d1, n2, d2, valid) -> tuple[np.ndarray, np.ndarray]: ...


class HypothesisScorer(Protocol):
    """Scores hypotheses from their costs: (cost_r, cost_t (..., K, M), hyp_valid (..., K),
    corr_valid (..., M)) -> (score_r, score_t (..., K)), non-negative, summing to 1 over valid rows."""

    def __call__(self, cost_r, cost_t, hyp_valid, corr_valid) -> tuple[np.ndarray, np.ndarray]: ...


def analytic_hypotheses(R0, t0, n1, d1, n2, d2, valid):
    """The analytic generator: ``one_plane_hypothesis`` of the initial pose for every correspondence."""
    return _one_plane_hypothesis(R0[..., None, :, :], t0[..., None, :], n1, d1, n2, d2)


def _masked_softmax(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    x = np.where(v, x, -np.inf)
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


@dataclass(frozen=True)
class SoftInlierScorer:
    """Soft consensus: a hypothesis scores the number of correspondences it explains, softly.

    Each correspondence counts ``exp(-(c / scale)^2 / 2)`` for its cost c; the counts of the valid
    hypotheses go through a softmax with ``temperature`` (one more inlier multiplies the weight by
    e^(1 / temperature)).

    rot_scale: unit-normal distance (2 sin(angle / 2); 0.1 is about 5.7 degrees); trans_scale: metres.
    """

    rot_scale: float = 0.1
    trans_scale: float = 0.25
    temperature: float = 1.0

    def __post_init__(self):
        for name in ("rot_scale", "trans_scale", "temperature"):
            _checks.finite_scalar(getattr(self, name), name, positive_only=True)

    def __call__(self, cost_r, cost_t, hyp_valid, corr_valid):
        out = []
        for c, scale in ((cost_r, self.rot_scale), (cost_t, self.trans_scale)):
            z = c / scale
            count = np.einsum("...km,...m->...k", np.exp(-0.5 * z * z), corr_valid.astype(np.float64))
            out.append(_masked_softmax(count / self.temperature, hyp_valid))
        return out[0], out[1]


FUSIONS = ("avg", "min-cost", "max-score", "soft")


@dataclass(frozen=True)
class OnePlaneOptions:
    """Options of ``oneplane_ransac``.

    fusion: one of ``FUSIONS``; scorer: the hypothesis scorer (used by max-score and soft);
    offset_eps: passed to ``plane_costs`` (1e-5 reproduces the official warp).
    """

    fusion: str = "soft"
    scorer: Callable = field(default_factory=SoftInlierScorer)
    offset_eps: float = 0.0

    def __post_init__(self):
        _checks.option(self.fusion, "fusion", FUSIONS)
        if not callable(self.scorer):
            raise ValueError(f"scorer: expected a callable, got {type(self.scorer).__name__}")
        _checks.finite_scalar(self.offset_eps, "offset_eps", nonneg=True)


@dataclass(frozen=True, eq=False)
class OnePlaneResult:
    """Output of ``oneplane_ransac`` (K = M + 1 hypotheses, row 0 the initial pose).

    R (..., 3, 3), t (..., 3): the fused pose; hyp_R (..., K, 3, 3), hyp_t (..., K, 3): hypotheses;
    hyp_valid (..., K); cost_r, cost_t (..., K, M); score_r, score_t (..., K); num_matches (...).
    """

    R: np.ndarray
    t: np.ndarray
    hyp_R: np.ndarray
    hyp_t: np.ndarray
    hyp_valid: np.ndarray
    cost_r: np.ndarray
    cost_t: np.ndarray
    score_r: np.ndarray
    score_t: np.ndarray
    num_matches: np.ndarray


def oneplane_ransac(R0, t0, n1, d1, n2, d2, valid=None, *, generator: HypothesisGenerator = analytic_hypotheses,
                    options: OnePlaneOptions = OnePlaneOptions()) -> OnePlaneResult:
    """Refine an initial pose with one-plane hypotheses (NOPE-SAC's scheme, analytic by default).

    R0: (..., 3, 3), t0: (..., 3), the initial pose ``cam2_from_cam1``; n1, n2: (..., M, 3) unit
    normals and d1, d2: (..., M) positive offsets (metres) of M candidate correspondences, some
    possibly wrong; valid: (..., M) bool for padding. generator, options: see the module docstring.
    """
    if not isinstance(options, OnePlaneOptions):
        raise ValueError(f"options: expected OnePlaneOptions, got {type(options).__name__}")
    planes, v = _checks.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    R0 = _checks.rotations(R0, "R0")
    t0 = _checks.as_float(t0, "t0", trailing=(3,))
    lead = _checks.lead_shape(R0=(R0, 2), t0=(t0, 1), valid=(v, 1))
    M = v.shape[-1]
    n1, n2 = (np.broadcast_to(planes[k], lead + (M, 3)) for k in ("n1", "n2"))
    d1, d2 = (np.broadcast_to(planes[k], lead + (M,)) for k in ("d1", "d2"))
    v = np.broadcast_to(v, lead + (M,))
    R0 = np.broadcast_to(R0, lead + (3, 3))
    t0 = np.broadcast_to(t0, lead + (3,))

    gen_R, gen_t = generator(R0, t0, n1, d1, n2, d2, v)
    gen_R = np.asarray(gen_R, dtype=np.float64)
    gen_t = np.asarray(gen_t, dtype=np.float64)
    if gen_R.shape != lead + (M, 3, 3) or gen_t.shape != lead + (M, 3):
        raise ValueError(f"generator: expected hypotheses of shapes {lead + (M, 3, 3)} and {lead + (M, 3)}, "
                         f"got {gen_R.shape} and {gen_t.shape}")
    # Padding rows may hold anything; only the used rows must be proper rotations.
    gen_R = np.where(v[..., None, None], gen_R, np.eye(3))
    gen_t = np.where(v[..., None], gen_t, 0.0)
    _checks.rotations(gen_R, "generator rotations")
    _checks.as_float(gen_t, "generator translations")

    hyp_R = np.concatenate([R0[..., None, :, :], gen_R], axis=-3)
    hyp_t = np.concatenate([t0[..., None, :], gen_t], axis=-2)
    hyp_valid = np.concatenate([np.ones(lead + (1,), bool), v], axis=-1)
    cost_r, cost_t = _plane_costs(hyp_R, hyp_t, n1, d1, n2, d2, v, options.offset_eps)
    score_r, score_t = options.scorer(cost_r, cost_t, hyp_valid, v)
    score_r = np.asarray(score_r, dtype=np.float64)
    score_t = np.asarray(score_t, dtype=np.float64)
    if score_r.shape != hyp_valid.shape or score_t.shape != hyp_valid.shape:
        raise ValueError(f"scorer: expected scores of shape {hyp_valid.shape}, got {score_r.shape} and {score_t.shape}")
    if not (np.all(np.isfinite(score_r)) and np.all(np.isfinite(score_t))):
        raise ValueError("scorer: returned NaN or infinite scores")

    if options.fusion == "min-cost":
        inf = np.where(hyp_valid, 0.0, np.inf)
        R, t = _take(hyp_R, hyp_t, np.argmin(cost_r.sum(-1) + inf, -1), np.argmin(cost_t.sum(-1) + inf, -1))
    elif options.fusion == "max-score":
        ninf = np.where(hyp_valid, 0.0, -np.inf)
        R, t = _take(hyp_R, hyp_t, np.argmax(score_r + ninf, -1), np.argmax(score_t + ninf, -1))
    else:
        if options.fusion == "avg":
            w_r = w_t = hyp_valid / hyp_valid.sum(axis=-1, keepdims=True)
        else:
            w_r, w_t = (np.where(hyp_valid, np.clip(s, 0.0, None), 0.0) for s in (score_r, score_t))
            if np.any(w_r.sum(-1) <= 0) or np.any(w_t.sum(-1) <= 0):
                raise ValueError("scorer: every problem needs a positive score on a valid hypothesis")
            w_r, w_t = w_r / w_r.sum(-1, keepdims=True), w_t / w_t.sum(-1, keepdims=True)
        R, t = _fuse_weighted(hyp_R, hyp_t, w_r, w_t)

    m = v.sum(axis=-1)
    if np.any(m <= 1):
        # Official small-m rule: m = 0 keeps the initial pose (row 0), m = 1 returns the single hypothesis.
        single = np.where(m == 1, 1 + np.argmax(v, axis=-1), 0) if M else np.zeros(lead, int)
        R_s, t_s = _take(hyp_R, hyp_t, single, single)
        R = np.where((m <= 1)[..., None, None], R_s, R)
        t = np.where((m <= 1)[..., None], t_s, t)
    return OnePlaneResult(R, t, hyp_R, hyp_t, hyp_valid, cost_r, cost_t, score_r, score_t, m)
