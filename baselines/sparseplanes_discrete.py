"""SparsePlanes' discrete optimiser: the best of the 32 x 32 pose templates, with its own plane assignment.

Research/baselines.md section 1.2 (the ``Discrete_Optimizer`` of SparsePlanes). For every template
pose (R, t), each view-1 plane is warped into view 2 and compared with each view-2 plane:

* E_ij = ||e_i - e_j|| / 2 on L2-normalised appearance embeddings;
* theta_ij = arccos(|n'_i . n_j|) in radians, in [0, pi / 2];
* Delta_ij = |o_i - o_j|, or o_i + o_j when n'_i . n_j < 0, with (n'_i, o_i) the warped plane split
  into a unit normal and a positive offset (a negative warped offset flips the normal);
* D_ij = 0.47 E_ij + 0.25 theta_ij / pi + 0.28 min(Delta_ij, 4) / 4.

The assignment has SparsePlanes' ``KMSolver`` semantics: integer costs floor(1000 D) (the original
truncates, the same for D >= 0), capped at tau + 1 with tau = int(1000 (1 - 0.7)) = 300, a min-cost
Hungarian (scipy ``linear_sum_assignment``), then only the assigned pairs with cost <= tau are kept. The template's score is

    s = 0.311 |A| + 0.166 log p_t + 0.092 log p_R - 0.432 sum_{(i,j) in A} D_ij / (N1 N2),

maximised with a strict >, so of equal scores the first in the loop order wins: translations
outer, rotations inner, each ranked by the classifier's probability (a stable descending sort, so
tied bins keep their index order; the original sorts logits with a reversed ``argsort``, which puts
exact ties in the opposite order).

Convention and frames: OpenCV axes, ``cam2_from_cam1``; SparsePlanes flips planes and poses to
Habitat axes first, but theta and Delta are built from dot products and norms, which the orthogonal
flip F = diag(1, -1, -1) preserves, and the templates come converted from ``load_templates``, so the
distances (and everything after them) are the same in OpenCV axes. The warp keeps the original's
1e-5 guard: it divides by (|p| + 1e-5)^2 instead of |p|^2, scaling the warped offset by
(d / (d + 1e-5))^2 (``offset_eps``). The original computes in float32 torch; this is float64, so a
cost exactly at an integer boundary may round differently. The original's L2 term has weight 0 and
is left out. An exactly zero warped offset (a plane through camera 2's centre) counts as positive
here; the original gives NaN.

Speed: all hypotheses' distances are computed in one vectorised pass. Hypotheses whose kept pairs
are already disjoint (each row and column has at most one cost <= tau) need no Hungarian: the
min-cost assignment then keeps exactly those pairs. The others are solved in decreasing order of an
upper bound on their score (0.311 min(rows, columns with a cost <= tau) plus the prior terms) and the
search stops when no remaining bound can beat, or tie earlier than, the best score: the result is
identical to solving every hypothesis (``prune=False``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.optimize import linear_sum_assignment

from planegeom import validate
from planegeom.pose import Pose
from planegeom.problem import PairProblem, RefineResult
from planegeom.refiners import Refiner
from planegeom.templates import load_templates

__all__ = [
    "DiscreteOptions",
    "SearchResult",
    "DiscreteResult",
    "plane_distances",
    "integer_costs",
    "km_assignment",
    "hypothesis_scores",
    "discrete_search",
    "sparseplanes_discrete",
    "discrete_status",
    "SparsePlanesDiscreteRefiner",
]


@dataclass(frozen=True)
class DiscreteOptions:
    """Constants of the discrete optimiser; defaults are SparsePlanes' values.

    embedding_weight, normal_weight, offset_weight: the weights of E, theta / pi and
    min(Delta, offset_clamp_m) / offset_clamp_m in D; match_threshold: KMSolver's threshold (a pair
    is kept when floor(1000 D) <= int(1000 (1 - match_threshold))); score_weights: the weights of
    |A|, log p_t, log p_R and the mean matched distance; offset_eps: the warp's guard (metres);
    prune: skip hypotheses that provably cannot win (exact; False solves all of them).
    """

    embedding_weight: float = 0.47
    normal_weight: float = 0.25
    offset_weight: float = 0.28
    offset_clamp_m: float = 4.0
    match_threshold: float = 0.7
    score_weights: tuple[float, float, float, float] = (0.311, 0.166, 0.092, -0.432)
    offset_eps: float = 1e-5
    prune: bool = True

    def __post_init__(self):
        for name in ("embedding_weight", "normal_weight", "offset_weight", "offset_eps"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        validate.finite_scalar(self.offset_clamp_m, "offset_clamp_m", positive_only=True)
        thr = validate.finite_scalar(self.match_threshold, "match_threshold")
        if not 0.0 <= thr <= 1.0:
            raise ValueError(f"match_threshold: expected a value in [0, 1], got {thr}")
        w = self.score_weights
        if not isinstance(w, tuple) or len(w) != 4:
            raise ValueError(f"score_weights: expected a tuple of 4 numbers, got {w!r}")
        for v in w:
            validate.finite_scalar(v, "score_weights")
        if not isinstance(self.prune, bool):
            raise ValueError(f"prune: expected a bool, got {self.prune!r}")

    @property
    def cost_threshold(self) -> int:
        """tau, the largest integer cost kept (300 for the default 0.7)."""
        return int((1.0 - self.match_threshold) * 1000)


@dataclass(frozen=True, eq=False)
class SearchResult:
    """index: the winning hypothesis' position in the loop order; assignment: (K, 2) int kept pairs
    (view-1 plane, view-2 plane), sorted by the first; score: its score; num_solved: Hungarian runs."""

    index: int
    assignment: np.ndarray
    score: float
    num_solved: int


@dataclass(frozen=True, eq=False)
class DiscreteResult:
    """The chosen template: rotation_index, translation_index into ``load_templates(template_set)``;
    pose: its OpenCV ``cam2_from_cam1``; assignment (K, 2), score, num_solved as in ``SearchResult``."""

    rotation_index: int
    translation_index: int
    pose: Pose
    assignment: np.ndarray
    score: float
    num_solved: int


def _unit_embeddings(e, name: str, count: int) -> np.ndarray:
    e = validate.as_float(e, name, min_ndim=2)
    if e.ndim != 2 or e.shape[0] != count:
        raise ValueError(f"{name}: expected shape ({count}, D), got {e.shape}")
    norms = np.linalg.norm(e, axis=1)
    if np.any(norms == 0):
        raise ValueError(f"{name}: zero embedding at row {int(np.argmax(norms == 0))} (cannot be L2-normalised)")
    return e / norms[:, None]


def plane_distances(n1, d1, e1, n2, d2, e2, R, t, options: DiscreteOptions = DiscreteOptions()) -> np.ndarray:
    """SparsePlanes' combined distance D for every hypothesis and plane pair (module docstring).

    n1: (N1, 3) unit, d1: (N1,) positive metres, e1: (N1, D) embeddings of view 1; n2, d2, e2 the
    same for view 2 (N2 planes); R: (H, 3, 3), t: (H, 3) hypotheses ``cam2_from_cam1``.
    Embeddings are L2-normalised here. Returns D (H, N1, N2), in [0, 0.47 + 0.125 + 0.28] by default.
    """
    arrs = {}
    for tag, n, d in (("1", n1, d1), ("2", n2, d2)):
        n = validate.unit_vectors(n, f"n{tag}")
        d = validate.positive(d, f"d{tag}")
        if n.ndim != 2 or d.shape != n.shape[:1]:
            raise ValueError(f"n{tag}, d{tag}: expected (N, 3) and (N,), got {n.shape} and {d.shape}")
        arrs[tag] = (n, d)
    (n1, d1), (n2, d2) = arrs["1"], arrs["2"]
    e1 = _unit_embeddings(e1, "e1", n1.shape[0])
    e2 = _unit_embeddings(e2, "e2", n2.shape[0])
    if e1.shape[1] != e2.shape[1]:
        raise ValueError(f"e1, e2: embedding sizes differ, {e1.shape[1]} vs {e2.shape[1]}")
    R = validate.rotations(R, "R")
    t = validate.as_float(t, "t", trailing=(3,))
    if R.ndim != 3 or t.shape != (R.shape[0], 3):
        raise ValueError(f"R, t: expected (H, 3, 3) and (H, 3), got {R.shape} and {t.shape}")
    o = options
    H, N1 = R.shape[0], n1.shape[0]
    # One matrix product each instead of stacked 3 x 3 products: R n1 for every hypothesis and plane,
    # and the warped offset d1 + (R n1) . t = d1 + n1 . (R^T t).
    rn = (R.reshape(3 * H, 3) @ n1.T).reshape(H, 3, N1).transpose(0, 2, 1)   # (H, N1, 3)
    s = d1 + np.einsum("hji,hj->hi", R, t) @ n1.T
    s *= (d1 / (d1 + o.offset_eps)) ** 2                                    # the original's guard
    cos = (rn.reshape(H * N1, 3) @ n2.T).reshape(H, N1, n2.shape[0])         # (H, N1, N2)
    # Split the warped plane into a normal and a positive offset (a negative offset flips the normal);
    # Delta = |o1 - d2| unless the normals then point apart, where it is o1 + d2 (written |o1 - (-d2)|).
    apart = (cos * np.where(s < 0, -1.0, 1.0)[:, :, None]) < 0
    delta = np.abs(s)[:, :, None] - np.where(apart, -d2, d2)
    np.abs(delta, out=delta)
    np.minimum(delta, o.offset_clamp_m, out=delta)
    delta /= o.offset_clamp_m
    delta *= o.offset_weight
    theta = np.abs(cos, out=cos)
    np.minimum(theta, 1.0, out=theta)
    np.arccos(theta, out=theta)
    theta /= np.pi
    theta *= o.normal_weight
    # Summed in the original's order: embedding, normal, offset terms, each weight times its normalised distance.
    D = o.embedding_weight * (np.linalg.norm(e1[:, None, :] - e2[None, :, :], axis=-1) / 2.0) + theta
    D += delta
    return D


def integer_costs(D, cost_threshold: int = 300) -> np.ndarray:
    """KMSolver's integer costs: floor(1000 D), capped at cost_threshold + 1; D (..., N1, N2) >= 0.
    Returned as float64 holding integers (what ``linear_sum_assignment`` works on anyway)."""
    c = np.floor(np.asarray(D, dtype=np.float64) * 1000.0)
    return np.minimum(c, float(cost_threshold + 1), out=c)


def km_assignment(D, cost_threshold: int = 300) -> np.ndarray:
    """KMSolver on one distance matrix D (N1, N2): the min-cost assignment of the capped integer costs,
    keeping the pairs whose cost is <= cost_threshold. Returns (K, 2) int64 pairs sorted by row."""
    D = validate.as_float(D, "D", min_ndim=2)
    if D.ndim != 2:
        raise ValueError(f"D: expected one matrix (N1, N2), got {D.shape}")
    if D.size == 0:
        return np.zeros((0, 2), np.int64)
    c = integer_costs(D, cost_threshold)
    rows, cols = linear_sum_assignment(c)
    keep = c[rows, cols] <= cost_threshold
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def hypothesis_scores(num_matches, log_p_t, log_p_r, matched_sum, num_pairs: int, weights=(0.311, 0.166, 0.092, -0.432)):
    """SparsePlanes' hypothesis score w0 |A| + w1 log p_t + w2 log p_R + w3 sum_A D / (N1 N2) (arrays broadcast).

    The terms are added in that order, so with w0 >= 0 and w3 <= 0 the score is monotone in |A| and
    never above its value at matched_sum = 0, also in floating point (the pruning bound relies on it).
    A zero weight drops its term (so a zero probability under a zero weight gives no NaN).
    """
    w0, w1, w2, w3 = weights
    mean = np.asarray(matched_sum, dtype=np.float64) / num_pairs if num_pairs else 0.0
    with np.errstate(divide="ignore"):
        prior_t = w1 * np.asarray(log_p_t, dtype=np.float64) if w1 else 0.0
        prior_r = w2 * np.asarray(log_p_r, dtype=np.float64) if w2 else 0.0
    return w0 * np.asarray(num_matches, dtype=np.float64) + prior_t + prior_r + w3 * mean


def _matched_sum(values) -> float:
    """sum_A D added left to right from 0 in row order; the vectorised path adds in the same order, so
    both give the same bits and ties between hypotheses break the same way with or without pruning."""
    total = 0.0
    for v in values:
        total += v
    return total


def discrete_search(n1, d1, e1, n2, d2, e2, R, t, log_p_t, log_p_r,
                    options: DiscreteOptions = DiscreteOptions()) -> SearchResult:
    """The best of H hypotheses, given in loop order (the first of equal scores wins).

    Planes and hypotheses as in ``plane_distances``; log_p_t, log_p_r: (H,) log probabilities of
    each hypothesis' translation and rotation bins (-inf allowed). With no plane in a view, no pair
    can match and the prior alone decides.
    """
    R = validate.rotations(R, "R")
    H = R.shape[0] if R.ndim == 3 else -1
    lpt = np.asarray(log_p_t, dtype=np.float64)
    lpr = np.asarray(log_p_r, dtype=np.float64)
    if lpt.shape != (H,) or lpr.shape != (H,) or np.any(np.isnan(lpt)) or np.any(np.isnan(lpr)) or H < 1:
        raise ValueError(f"log_p_t, log_p_r: expected ({max(H, 1)},) arrays without NaN for {max(H, 0)} hypotheses, "
                         f"got {lpt.shape} and {lpr.shape}")
    D = plane_distances(n1, d1, e1, n2, d2, e2, R, t, options)
    N1, N2 = D.shape[1:]
    w = options.score_weights
    if N1 * N2 == 0:
        scores = hypothesis_scores(0, lpt, lpr, 0.0, 0, w)
        best = int(np.argmax(scores))  # the first maximum
        return SearchResult(best, np.zeros((0, 2), np.int64), float(scores[best]), 0)

    tau = options.cost_threshold
    c = integer_costs(D, tau)
    ok = c <= tau
    row_hits, col_hits = ok.sum(axis=2), ok.sum(axis=1)
    disjoint = (row_hits.max(axis=1) <= 1) & (col_hits.max(axis=1) <= 1)
    if not options.prune:
        disjoint[:] = False

    # Hypotheses whose kept pairs are disjoint: the Hungarian would keep exactly those pairs.
    simple = np.flatnonzero(disjoint)
    best, best_score = -1, -np.inf
    if simple.size:
        per_row = np.where(ok[simple], D[simple], 0.0).sum(axis=2)  # at most one kept pair per row: exact
        total = np.zeros(simple.size)
        for i in range(N1):  # left to right in row order, as _matched_sum (adding 0 changes nothing)
            total += per_row[:, i]
        scores = hypothesis_scores(ok[simple].sum(axis=(1, 2)), lpt[simple], lpr[simple], total, N1 * N2, w)
        k = int(np.argmax(scores))  # the first maximum in loop order
        best, best_score = int(simple[k]), float(scores[k])

    hard = np.flatnonzero(~disjoint)
    bound_ok = options.prune and w[0] >= 0 and w[3] <= 0
    if bound_ok:
        bound = hypothesis_scores(np.minimum((row_hits[hard] > 0).sum(axis=1), (col_hits[hard] > 0).sum(axis=1)),
                                  lpt[hard], lpr[hard], 0.0, N1 * N2, w)
        order = np.argsort(-bound, kind="stable")  # decreasing bound, ties in loop order
        hard, bound = hard[order], bound[order]
    best_pairs = None
    solved = 0
    for k, h in enumerate(hard):
        if bound_ok and best >= 0 and (bound[k] < best_score or (bound[k] == best_score and h > best)):
            break  # every remaining bound is lower, or equal and later in the loop order
        rows, cols = linear_sum_assignment(c[h])
        solved += 1
        keep = ok[h, rows, cols]
        rows, cols = rows[keep], cols[keep]
        score = hypothesis_scores(len(rows), lpt[h], lpr[h], _matched_sum(D[h, rows, cols].tolist()), N1 * N2, w)
        if best < 0 or score > best_score or (score == best_score and h < best):
            best, best_score, best_pairs = int(h), float(score), (rows, cols)
    rows, cols = np.nonzero(ok[best]) if best_pairs is None else best_pairs  # both sorted by row
    return SearchResult(best, np.stack([rows, cols], axis=1).astype(np.int64), float(best_score), solved)


@cache
def _template_grid(name: str):
    poses = load_templates(name).all_poses()  # (T, R): translation outer, rotation inner
    return poses.R, poses.t


def _problem_embeddings(problem: PairProblem):
    """(e1, e2) of a problem; a non-empty plane set without embeddings is an error, an empty one needs none."""
    es = []
    for tag, planes in (("1", problem.planes1), ("2", problem.planes2)):
        if planes.embeddings is None and len(planes):
            raise ValueError(f"planes{tag}.embeddings: the SparsePlanes discrete optimiser needs appearance "
                             "embeddings, got None")
        es.append(planes.embeddings)
    if len(problem.planes1) and len(problem.planes2):
        return es[0], es[1]
    dim = next((e.shape[1] for e in es if e is not None), 1)  # no pair to compare: only the size must agree
    return tuple(e if e is not None and e.shape[1] == dim else np.zeros((0, dim)) for e in es)


def sparseplanes_discrete(problem: PairProblem, options: DiscreteOptions = DiscreteOptions()) -> DiscreteResult:
    """Run the discrete optimiser on a problem's planes, embeddings and classifier probabilities.

    Needs ``problem.template_probs`` (rotation (32,), translation (32,)) and the planes' embeddings
    (an empty plane set needs none); ignores ``problem.matches`` and ``problem.initial``.
    """
    if not isinstance(problem, PairProblem):
        raise ValueError(f"problem: expected a PairProblem, got {type(problem).__name__}")
    if not isinstance(options, DiscreteOptions):
        raise ValueError(f"options: expected DiscreteOptions, got {type(options).__name__}")
    if problem.template_probs is None:
        raise ValueError("template_probs: the SparsePlanes discrete optimiser needs the pose classifier's "
                         "(rotation, translation) template probabilities, got None")
    p_r, p_t = problem.template_probs
    e1, e2 = _problem_embeddings(problem)
    R_grid, t_grid = _template_grid(problem.template_set)
    order_t = np.argsort(-p_t, kind="stable")
    order_r = np.argsort(-p_r, kind="stable")
    ti, ri = np.meshgrid(order_t, order_r, indexing="ij")
    ti, ri = ti.ravel(), ri.ravel()
    with np.errstate(divide="ignore"):
        lpt, lpr = np.log(p_t[ti]), np.log(p_r[ri])
    res = discrete_search(problem.planes1.normals, problem.planes1.offsets, e1, problem.planes2.normals,
                          problem.planes2.offsets, e2, R_grid[ti, ri], t_grid[ti, ri], lpt, lpr, options)
    r, t = int(ri[res.index]), int(ti[res.index])
    return DiscreteResult(r, t, Pose.trusted(R_grid[t, r], t_grid[t, r]), res.assignment, res.score, res.num_solved)


def discrete_status(problem: PairProblem, assignment: np.ndarray) -> str:
    """'no-planes' when a view has no plane, 'no-matches' when nothing was assigned, else 'ok'."""
    if len(problem.planes1) == 0 or len(problem.planes2) == 0:
        return "no-planes"
    return "no-matches" if len(assignment) == 0 else "ok"


class SparsePlanesDiscreteRefiner(Refiner):
    """SparsePlanes' discrete optimiser: the best pose template and its own Hungarian plane assignment
    (``RefineResult.matches``); ignores the problem's candidate matches and initial pose; iterations
    counts the Hungarian runs."""

    name = "sparseplanes-discrete"
    Options = DiscreteOptions
    requires = frozenset({"embeddings", "template_probs"})

    def _solve(self, problems):
        out = []
        for p in problems:
            res = sparseplanes_discrete(p, self.options)
            out.append(RefineResult(res.pose, matches=res.assignment, iterations=res.num_solved,
                                    status=discrete_status(p, res.assignment)))
        return out
