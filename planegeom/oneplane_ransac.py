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

from . import validate
from . import _kernels as kern
from .fusion import FUSION_RULES, FUSIONS, _take

#: Costs per block when ``oneplane_ransac`` scores hypotheses in blocks (``keep_costs=False``): 2^18
#: float64 values, 2 MB per array.
COST_BLOCK = 1 << 18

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
    Rows of invalid correspondences may hold any rotation; they are never used. The driver checks
    the returned rotations unless the generator has an attribute ``trusted_output = True`` (set only
    when proper rotations are guaranteed by construction, as for ``analytic_hypotheses``)."""

    def __call__(self, R0, t0, n1, d1, n2, d2, valid) -> tuple[np.ndarray, np.ndarray]: ...


class HypothesisScorer(Protocol):
    """Scores hypotheses from their costs: (cost_r, cost_t (..., K, M), hyp_valid (..., K),
    corr_valid (..., M)) -> (score_r, score_t (..., K)), non-negative, summing to 1 over valid rows.

    A scorer whose score of a hypothesis depends on the other rows only through a final step over K may
    also offer ``row_values(cost_r, cost_t, corr_valid) -> (value_r, value_t (..., k))`` for any block
    of k rows and ``from_row_values(value_r, value_t, hyp_valid) -> (score_r, score_t)``
    (``SoftInlierScorer`` does); then ``oneplane_ransac`` with ``keep_costs=False`` scores the
    hypotheses in blocks and its memory stays linear in M."""

    def __call__(self, cost_r, cost_t, hyp_valid, corr_valid) -> tuple[np.ndarray, np.ndarray]: ...


def analytic_hypotheses(R0, t0, n1, d1, n2, d2, valid):
    """The analytic generator: ``one_plane_hypothesis`` of the initial pose for every correspondence.

    Inputs are already validated by the driver; returns transposed views of the kernels' layout
    (which the driver takes back without a copy).
    """
    lead, M = valid.shape[:-1], valid.shape[-1]
    R, t = kern.one_plane(kern.mat_in(kern.flat(R0, lead, (3, 3)))[:, :, None, :],
                          kern.vec_in(kern.flat(t0, lead, (3,)))[:, None, :],
                          kern.vec_in(kern.flat(n1, lead, (M, 3))), kern.scal_in(kern.flat(d1, lead, (M,))),
                          kern.vec_in(kern.flat(n2, lead, (M, 3))), kern.scal_in(kern.flat(d2, lead, (M,))))
    return kern.mat_out(R).reshape(lead + (M, 3, 3)), kern.vec_out(t).reshape(lead + (M, 3))


# Its rotations are built orthonormal to rounding from renormalised inputs (``_kernels.rotation_between``).
analytic_hypotheses.trusted_output = True


def _masked_softmax(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    x = np.where(v, x, -np.inf)
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / kern.ordered_sum(e)[..., None]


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
            validate.finite_scalar(getattr(self, name), name, positive_only=True)

    def __call__(self, cost_r, cost_t, hyp_valid, corr_valid):
        return self.from_row_values(*self.row_values(cost_r, cost_t, corr_valid), hyp_valid)

    def row_values(self, cost_r, cost_t, corr_valid):
        """The soft inlier counts (..., k) of a block of hypotheses, from their costs (..., k, M)."""
        out = []
        for c, scale in ((cost_r, self.rot_scale), (cost_t, self.trans_scale)):
            x = c * c  # elementwise results keep the memory order of c, which may be a transposed view
            x *= -0.5 / scale**2
            np.exp(x, out=x)
            if not np.all(corr_valid):
                x *= corr_valid[..., None, :]
            out.append(kern.ordered_sum(x))
        return out[0], out[1]

    def from_row_values(self, count_r, count_t, hyp_valid):
        """Scores (..., K) from the soft inlier counts of all K hypotheses: the softmax with ``temperature``."""
        return _masked_softmax(count_r / self.temperature, hyp_valid), _masked_softmax(count_t / self.temperature, hyp_valid)



@dataclass(frozen=True)
class OnePlaneOptions:
    """Options of ``oneplane_ransac``.

    fusion: one of ``FUSIONS``; scorer: the hypothesis scorer (used by max-score and soft);
    offset_eps: passed to ``plane_costs`` (1e-5 reproduces the official warp); keep_costs: return the
    (..., K, M) cost matrices (K = M + 1, so memory quadratic in M); with False they are None and, for
    a scorer with ``row_values`` (see ``HypothesisScorer``), the hypotheses are scored in blocks of
    about ``COST_BLOCK`` costs, so memory stays linear in M (what the refiners use). Same results.
    """

    fusion: str = "soft"
    scorer: Callable = field(default_factory=SoftInlierScorer)
    offset_eps: float = 0.0
    keep_costs: bool = True

    def __post_init__(self):
        validate.option(self.fusion, "fusion", FUSIONS)
        if not callable(self.scorer):
            raise ValueError(f"scorer: expected a callable, got {type(self.scorer).__name__}")
        validate.finite_scalar(self.offset_eps, "offset_eps", nonneg=True)
        if not isinstance(self.keep_costs, bool):
            raise ValueError(f"keep_costs: expected True or False, got {self.keep_costs!r}")


@dataclass(frozen=True, eq=False)
class OnePlaneResult:
    """Output of ``oneplane_ransac`` (K = M + 1 hypotheses, row 0 the initial pose).

    R (..., 3, 3), t (..., 3): the fused pose; hyp_R (..., K, 3, 3), hyp_t (..., K, 3): hypotheses;
    hyp_valid (..., K); cost_r, cost_t (..., K, M), or None with ``keep_costs=False``; total_r,
    total_t (..., K): each hypothesis' summed costs over the valid correspondences; score_r, score_t
    (..., K); num_matches (...).
    """

    R: np.ndarray
    t: np.ndarray
    hyp_R: np.ndarray
    hyp_t: np.ndarray
    hyp_valid: np.ndarray
    cost_r: np.ndarray | None
    cost_t: np.ndarray | None
    total_r: np.ndarray
    total_t: np.ndarray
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
    planes, v = validate.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    lead = validate.lead_shape(R0=(R0, 2), t0=(t0, 1), valid=(v, 1))
    M = v.shape[-1]
    n1, n2 = (np.broadcast_to(planes[k], lead + (M, 3)) for k in ("n1", "n2"))
    d1, d2 = (np.broadcast_to(planes[k], lead + (M,)) for k in ("d1", "d2"))
    v = np.broadcast_to(v, lead + (M,))
    R0 = np.broadcast_to(R0, lead + (3, 3))
    t0 = np.broadcast_to(t0, lead + (3,))

    gen_R, gen_t = generator(R0, t0, n1, d1, n2, d2, v)
    if np.shape(gen_R) != lead + (M, 3, 3) or np.shape(gen_t) != lead + (M, 3):
        raise ValueError(f"generator: expected hypotheses of shapes {lead + (M, 3, 3)} and {lead + (M, 3)}, "
                         f"got {np.shape(gen_R)} and {np.shape(gen_t)}")
    # Kernel layout (see planegeom._kernels): hypotheses (3, 3, K, N), planes (3, M, N), scalars (M, N).
    N, K = int(np.prod(lead)), M + 1
    kv = kern.scal_in(kern.flat(v, lead, (M,)))
    kR = np.empty((3, 3, K, N))
    kt = np.empty((3, K, N))
    kR[:, :, 0] = kern.mat_in(kern.flat(R0, lead, (3, 3)))
    kt[:, 0] = kern.vec_in(kern.flat(t0, lead, (3,)))
    kR[:, :, 1:] = kern.mat_in(kern.flat(np.asarray(gen_R, dtype=np.float64), lead, (M, 3, 3)))
    kt[:, 1:] = kern.vec_in(kern.flat(np.asarray(gen_t, dtype=np.float64), lead, (M, 3)))
    if not kv.all():  # padding rows may hold anything; they become the identity and are never used
        pad = ~kv
        kR[:, :, 1:][:, :, pad] = np.eye(3)[:, :, None]
        kt[:, 1:][:, pad] = 0.0
    if not getattr(generator, "trusted_output", False):
        validate.rotations(kern.mat_out(kR[:, :, 1:]), "generator rotations")
        validate.as_float(kern.vec_out(kt[:, 1:]), "generator translations")
    hyp_valid_k = np.concatenate([np.ones((1, N), bool), kv], axis=0)

    kn1, kn2 = (kern.vec_in(kern.flat(x, lead, (M, 3))) for x in (n1, n2))
    kd1, kd2 = (kern.scal_in(kern.flat(x, lead, (M,))) for x in (d1, d2))
    hyp_R = kern.mat_out(kR).reshape(lead + (K, 3, 3))
    hyp_t = kern.vec_out(kt).reshape(lead + (K, 3))
    hyp_valid = kern.scal_out(hyp_valid_k).reshape(lead + (K,))

    def block_costs(a, b):
        """Costs (b - a, M, N) of hypotheses a..b-1, zero on padding columns."""
        kcr, kct = kern.costs(kR[:, :, a:b], kt[:, a:b], kn1, kd1, kn2, kd2, options.offset_eps)
        if not kv.all():
            kcr[:, ~kv] = 0.0
            kct[:, ~kv] = 0.0
        return kcr, kct

    scorer = options.scorer
    blocked = not options.keep_costs and hasattr(scorer, "row_values") and hasattr(scorer, "from_row_values")
    cost_r = cost_t = None
    if blocked:
        rows = max(1, COST_BLOCK // max(1, M * N))
        totals = np.empty((2, K, N))
        values = np.empty((2, K, N))
        for a in range(0, K, rows):
            b = min(K, a + rows)
            kcr, kct = block_costs(a, b)
            totals[0, a:b], totals[1, a:b] = kern.ordered_sum(kcr, axis=1), kern.ordered_sum(kct, axis=1)
            vr, vt = scorer.row_values(kern.scal_out(kcr), kern.scal_out(kct), kern.flat(v, lead, (M,)))
            values[0, a:b], values[1, a:b] = np.asarray(vr).T, np.asarray(vt).T
        total_r, total_t = (kern.scal_out(x).reshape(lead + (K,)) for x in totals)
        score_r, score_t = scorer.from_row_values(*(kern.scal_out(x).reshape(lead + (K,)) for x in values), hyp_valid)
    else:
        kcr, kct = block_costs(0, K)
        # Batch-first views for the scorer and the result.
        cost_r = kern.scal_out(kcr).reshape(lead + (K, M))
        cost_t = kern.scal_out(kct).reshape(lead + (K, M))
        total_r, total_t = kern.ordered_sum(cost_r), kern.ordered_sum(cost_t)
        score_r, score_t = scorer(cost_r, cost_t, hyp_valid, v)
        if not options.keep_costs:
            cost_r = cost_t = None
    score_r = np.asarray(score_r, dtype=np.float64)
    score_t = np.asarray(score_t, dtype=np.float64)
    if score_r.shape != hyp_valid.shape or score_t.shape != hyp_valid.shape:
        raise ValueError(f"scorer: expected scores of shape {hyp_valid.shape}, got {score_r.shape} and {score_t.shape}")
    if not (np.all(np.isfinite(score_r)) and np.all(np.isfinite(score_t))):
        raise ValueError("scorer: returned NaN or infinite scores")

    # The batch-first views go back to the kernel layout without copies inside the fusion helpers.
    R, t = FUSION_RULES[options.fusion](hyp_R, hyp_t, hyp_valid, total_r, total_t, score_r, score_t)

    m = v.sum(axis=-1)
    if np.any(m <= 1):
        # Official small-m rule: m = 0 keeps the initial pose (row 0), m = 1 returns the single hypothesis.
        single = np.where(m == 1, 1 + np.argmax(v, axis=-1), 0) if M else np.zeros(lead, int)
        R_s, t_s = _take(hyp_R, hyp_t, single, single)
        R = np.where((m <= 1)[..., None, None], R_s, R)
        t = np.where((m <= 1)[..., None], t_s, t)
    return OnePlaneResult(R, t, hyp_R, hyp_t, hyp_valid, cost_r, cost_t, total_r, total_t, score_r, score_t, m)
