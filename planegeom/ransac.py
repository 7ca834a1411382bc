"""Multi-plane RANSAC: minimal sets of plane correspondences, batched MSAC scoring, least-squares refit.

Candidates are the initial pose, the closed-form pose of all correspondences, and the closed-form
pose of every minimal set of ``sample_size`` correspondences (all sets when there are few, random sets
seeded from the problem's own content otherwise). A correspondence is an
inlier of a pose when the warped view-1 normal is within ``angle_threshold_deg`` of the view-2 normal
and the warped signed offset within ``offset_threshold_m`` of the view-2 offset. The candidate with
the lowest MSAC cost (Torr and Zisserman, CVIU 2000) is refitted on its inliers by the closed-form
solver (``relpose_closed_form``, anchored at the initial pose along unobservable directions), as
long as the refit lowers the cost.

Sets of 2 correspondences fix the rotation and two translation directions; the third comes from the
initial pose, which makes the solver usable on the rank-2 normal sets common indoors. Sets of 3 are
the textbook minimal solver ``relpose_3pl``.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
from functools import lru_cache
from itertools import combinations
from math import comb

import numpy as np

from . import validate
from . import _kernels as kern
from .planes import DEFAULT_RANK_TOL
from .solvers.closed_form import _closed_form

__all__ = ["RansacOptions", "RansacResult", "ransac_planes"]


@dataclass(frozen=True)
class RansacOptions:
    """Options of ``ransac_planes``.

    sample_size: 2 or 3 correspondences per minimal set; angle_threshold_deg, offset_threshold_m:
    inlier thresholds; max_samples: all minimal sets are tried when there are at most this many,
    otherwise this many random sets per problem; refit_iterations: rounds of inlier refitting;
    rank_tol: normal-rank threshold of the solvers; seed: a problem's random sets are drawn from
    ``numpy.random.default_rng([seed, *_problem_key(...)])``, a hash of its own correspondences and
    initial pose, so a problem gets the same bytes alone, in any batch, at any position.
    """

    sample_size: int = 3
    angle_threshold_deg: float = 10.0
    offset_threshold_m: float = 0.3
    max_samples: int = 256
    refit_iterations: int = 3
    rank_tol: float = DEFAULT_RANK_TOL
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.sample_size, bool) or not isinstance(self.sample_size, (int, np.integer)) \
                or self.sample_size not in (2, 3):
            raise ValueError(f"sample_size: expected 2 or 3, got {self.sample_size!r}")
        validate.finite_scalar(self.angle_threshold_deg, "angle_threshold_deg", positive_only=True)
        validate.finite_scalar(self.offset_threshold_m, "offset_threshold_m", positive_only=True)
        for name in ("max_samples", "refit_iterations", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < (1 if name == "max_samples" else 0):
                raise ValueError(f"{name}: expected a {'positive' if name == 'max_samples' else 'non-negative'} integer, got {value!r}")
        validate.finite_scalar(self.rank_tol, "rank_tol", positive_only=True)


@dataclass(frozen=True, eq=False)
class RansacResult:
    """Output of ``ransac_planes``.

    R (..., 3, 3), t (..., 3): the estimated pose; inliers (..., M) bool; num_inliers (...);
    cost (...): the MSAC cost of the pose (sum over valid correspondences of min(e^2, 1), with e the
    larger of the two residuals in threshold units); num_samples (...): valid minimal sets tried;
    from_initial (...) bool: the best candidate before refitting was the initial pose.
    """

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    num_inliers: np.ndarray
    cost: np.ndarray
    num_samples: np.ndarray
    from_initial: np.ndarray


#: Residuals per block when scoring candidates (2^18 float64 values, 2 MB per array): memory linear in M.
RESIDUAL_BLOCK = 1 << 18


def _errors(R, t, planes, opts):
    """Residuals in threshold units (K, M, N) of candidates R (3, 3, K, N), t (3, K, N)."""
    angle, off = kern.residuals(R, t, *planes)
    return np.maximum(angle / opts.angle_threshold_deg, off / opts.offset_threshold_m)


def _residual_scores(R, t, planes, v, opts):
    """MSAC cost (N, K) of flat candidates R (N, K, 3, 3), t (N, K, 3), in blocks of candidates;
    ``planes`` holds the correspondences in kernel layout (n1, d1, n2, d2), v is (N, M)."""
    N, K = R.shape[:2]
    M = v.shape[1]
    vk = kern.scal_in(v)
    kR, kt = kern.mat_in(R), kern.vec_in(t)
    cost = np.empty((K, N))
    rows = max(1, RESIDUAL_BLOCK // max(1, M * N))
    for a in range(0, K, rows):
        e = _errors(kR[:, :, a:a + rows], kt[:, a:a + rows], planes, opts)
        cost[a:a + rows] = kern.ordered_sum(np.where(vk, np.minimum(e * e, 1.0), 0.0), axis=1)
    return cost.T


def _inliers(R, t, planes, v, opts):
    """Inlier masks (N, M) of one candidate per problem, R (N, 3, 3), t (N, 3)."""
    e = _errors(kern.mat_in(R[:, None]), kern.vec_in(t[:, None]), planes, opts)[0]  # (M, N)
    return ((e <= 1.0) & kern.scal_in(v)).T


@lru_cache(maxsize=256)
def _all_sets(m: int, s: int) -> np.ndarray:
    """Every set of ``s`` of the positions 0..m-1 (comb(m, s), s), in lexicographic order."""
    return np.array(list(combinations(range(m), s)), dtype=np.int64).reshape(-1, s)


def _problem_key(n1, d1, n2, d2, R0, t0) -> list[int]:
    """Four 32-bit words hashed (BLAKE2b) from one problem's float64 bytes: its valid correspondences
    n1, n2 (m, 3), d1, d2 (m,), in order, and its initial pose R0 (3, 3), t0 (3,). What seeds the
    problem's random minimal sets, so they depend on its content and nothing else (not on its position
    in a batch, the batch's padding or the other problems)."""
    h = hashlib.blake2b(digest_size=16)
    for x in (n1, d1, n2, d2, R0, t0):
        h.update(np.ascontiguousarray(x, dtype=np.float64).tobytes())
        h.update(b"|")
    return [int(w) for w in np.frombuffer(h.digest(), dtype="<u4")]


def _random_sets(rng: np.random.Generator, m: int, count: int, s: int) -> np.ndarray:
    """``count`` uniformly random sets (count, s) of s distinct positions in 0..m-1, in O(count s) memory:
    draw j picks uniformly among the m - j positions not yet taken (mapped past the taken ones)."""
    out = np.empty((count, s), np.int64)
    for j in range(s):
        x = rng.integers(0, m - j, size=count)
        for c in np.sort(out[:, :j], axis=1).T:  # taken positions in increasing order
            x += x >= c
        out[:, j] = x
    return out


def _samples(R0, t0, n1, d1, n2, d2, v, opts: RansacOptions):
    """Index sets (N, S, s) of each problem's minimal sets and their validity (N, S).

    Per problem, over its m valid correspondences: all comb(m, s) sets when there are at most
    ``max_samples``, else ``max_samples`` random sets drawn from ``default_rng([seed, *_problem_key])``.
    S is the largest count in the chunk; the rows after a problem's own count are invalid.
    """
    N, M = v.shape
    s = opts.sample_size
    per_problem = []
    for b in range(N):
        pos = np.flatnonzero(v[b])
        m = len(pos)
        if m < s:
            per_problem.append(np.zeros((0, s), np.int64))
        elif comb(m, s) <= opts.max_samples:
            per_problem.append(pos[_all_sets(m, s)])
        else:
            rng = np.random.default_rng([opts.seed, *_problem_key(n1[b, pos], d1[b, pos], n2[b, pos], d2[b, pos], R0[b], t0[b])])
            per_problem.append(pos[_random_sets(rng, m, opts.max_samples, s)])
    S = max(len(x) for x in per_problem) if per_problem else 0
    idx = np.zeros((N, S, s), np.int64)
    ok = np.zeros((N, S), bool)
    for b, x in enumerate(per_problem):
        idx[b, :len(x)] = x
        ok[b, :len(x)] = True
    return idx, ok


def _ransac_chunk(R0, t0, n1, d1, n2, d2, v, opts):
    N, M = v.shape
    idx, ok = _samples(R0, t0, n1, d1, n2, d2, v, opts)
    S = idx.shape[1]
    # Candidates: 0 the initial pose; 1 the closed form on every valid correspondence (exact on outlier-free
    # data, where each set of 2 leaves a direction to the initial pose and the inliers of its pose can
    # observe that direction too weakly, below rank_tol, for a refit to correct it); then the minimal sets.
    all_R, all_t, _ = _closed_form(n1, d1, n2, d2, v.astype(np.float64), R0, t0, opts.rank_tol)
    cand_R = np.concatenate([R0[:, None], all_R[:, None]], axis=1)
    cand_t = np.concatenate([t0[:, None], all_t[:, None]], axis=1)
    cand_ok = np.stack([np.ones(N, bool), v.sum(axis=1) >= opts.sample_size], axis=1)
    if S:
        gather = lambda x: np.take_along_axis(x[:, None, ...], idx.reshape(N, S, -1, *([1] * (x.ndim - 2))), axis=2)
        sn1, sn2 = gather(n1), gather(n2)
        sd1, sd2 = gather(d1), gather(d2)
        w = np.broadcast_to(ok[..., None], sd1.shape).astype(np.float64)
        sR, st, _ = _closed_form(sn1, sd1, sn2, sd2, w, np.broadcast_to(R0[:, None], (N, S, 3, 3)),
                                 np.broadcast_to(t0[:, None], (N, S, 3)), opts.rank_tol)
        cand_R = np.concatenate([cand_R, sR], axis=1)
        cand_t = np.concatenate([cand_t, st], axis=1)
        cand_ok = np.concatenate([cand_ok, ok], axis=1)
    planes = (kern.vec_in(n1), kern.scal_in(d1), kern.vec_in(n2), kern.scal_in(d2))
    cost = _residual_scores(cand_R, cand_t, planes, v, opts)
    best = np.argmin(np.where(cand_ok, cost, np.inf), axis=1)  # exact ties: the lowest candidate index
    rows = np.arange(N)
    R, t, best_cost = cand_R[rows, best], cand_t[rows, best], cost[rows, best]
    best_inl = _inliers(R, t, planes, v, opts)
    for _ in range(opts.refit_iterations):
        fR, ft, _ = _closed_form(n1, d1, n2, d2, best_inl.astype(np.float64), R0, t0, opts.rank_tol)
        f_cost = _residual_scores(fR[:, None], ft[:, None], planes, v, opts)
        f_inl = _inliers(fR, ft, planes, v, opts)
        better = f_cost[:, 0] < best_cost
        if not np.any(better):
            break
        R = np.where(better[:, None, None], fR, R)
        t = np.where(better[:, None], ft, t)
        best_cost = np.where(better, f_cost[:, 0], best_cost)
        best_inl = np.where(better[:, None], f_inl, best_inl)
    return R, t, best_inl, best_cost, ok.sum(axis=1), best == 0


def ransac_planes(R0, t0, n1, d1, n2, d2, valid=None, *, options: RansacOptions = RansacOptions(),
                  chunk_size: int = 1024) -> RansacResult:
    """Robust relative pose from candidate plane correspondences (about half may be wrong).

    R0: (..., 3, 3), t0: (..., 3), the initial pose ``cam2_from_cam1`` (candidate 0 and the prior
    for unobservable directions); n1, n2: (..., M, 3) unit normals and d1, d2: (..., M) positive
    offsets (metres); valid: (..., M) bool for padding. Problems are processed ``chunk_size`` at a
    time; the result does not depend on it.
    """
    if not isinstance(options, RansacOptions):
        raise ValueError(f"options: expected RansacOptions, got {type(options).__name__}")
    validate.integer(chunk_size, "chunk_size", minimum=1)
    planes, v = validate.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    lead = validate.lead_shape(R0=(R0, 2), t0=(t0, 1), valid=(v, 1))
    M = v.shape[-1]
    N = int(np.prod(lead))
    flat = {k: np.broadcast_to(planes[k], lead + (M, 3)).reshape(N, M, 3) for k in ("n1", "n2")}
    flat.update({k: np.broadcast_to(planes[k], lead + (M,)).reshape(N, M) for k in ("d1", "d2")})
    vf = np.broadcast_to(v, lead + (M,)).reshape(N, M)
    R0f = np.broadcast_to(R0, lead + (3, 3)).reshape(N, 3, 3)
    t0f = np.broadcast_to(t0, lead + (3,)).reshape(N, 3)
    parts = []
    for a in range(0, N, chunk_size):
        b = min(N, a + chunk_size)
        parts.append(_ransac_chunk(R0f[a:b], t0f[a:b], flat["n1"][a:b], flat["d1"][a:b], flat["n2"][a:b],
                                   flat["d2"][a:b], vf[a:b], options))
    if not parts:
        parts = [(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, M), bool), np.zeros(0), np.zeros(0, int), np.zeros(0, bool))]
    R, t, inl, cost, ns, init = (np.concatenate(x, axis=0) for x in zip(*parts))
    return RansacResult(R.reshape(lead + (3, 3)), t.reshape(lead + (3,)), inl.reshape(lead + (M,)),
                        inl.sum(axis=-1).reshape(lead), cost.reshape(lead), ns.reshape(lead), init.reshape(lead))
