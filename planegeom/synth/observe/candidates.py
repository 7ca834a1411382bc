"""Seeded and deterministic plane matchers over simulated detections, and their precision / recall.

Every matcher returns ``CandidateMatches``: (K, 2) int index pairs into (detected planes of view 1,
detected planes of view 2) and (K,) scores in [0, 1], ready for ``PairProblem(matches=...,
match_scores=...)``. A candidate is *true* when both detections come from the two GT planes of a
GT correspondence (``true_matches``); spurious detections never match truly.

* ``oracle_matches``: exactly the true matches, score 1.
* ``CorruptedMatcher``: hits a target precision and recall in expectation, pooled over pairs.
* ``SinkhornMatcher``: the core's matcher, paper Sec. 3.2: ``S = S_e + S_g``, Sinkhorn with a
  dustbin, mutual maxima above 0.2 (research/nopesac_official.md sections 5.3 to 5.5).
* ``match_quality``: true positives, precision and recall of candidates, summed over pairs with ``+``
  (the official evaluation pools precision and recall over the dataset, section 6.2 item 8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import validate
from ...matching import geometric_affinity, mutual_matches, sinkhorn
from ...metrics_matching import MatchingCounts as MatchQuality   # one counts type with the core's metric
from ...planes import PlaneSet
from ...pose import Pose
from . import _knobs

__all__ = [
    "CandidateMatches",
    "CorruptedMatcher",
    "MatchQuality",
    "SinkhornMatcher",
    "match_quality",
    "oracle_matches",
    "true_matches",
]


@dataclass(frozen=True, eq=False)
class CandidateMatches:
    """matches: (K, 2) int64 pairs (view-1 detection, view-2 detection); scores: (K,) float64 in [0, 1]."""

    matches: np.ndarray
    scores: np.ndarray

    def __post_init__(self):
        m = np.asarray(self.matches)
        if m.size == 0:
            m = np.zeros((0, 2), np.int64)
        if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2 or (m.size and m.min() < 0):
            raise ValueError(f"matches: expected non-negative integers (K, 2), got {m.dtype} {m.shape}")
        s = validate.as_float(self.scores, "scores")
        if s.shape != (m.shape[0],) or np.any((s < 0) | (s > 1)):
            raise ValueError(f"scores: expected {m.shape[0]} values in [0, 1], got shape {s.shape}")
        for name, a in (("matches", m.astype(np.int64)), ("scores", s.astype(np.float64))):
            a = a.copy()
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return self.matches.shape[0]


_NO_MATCHES = CandidateMatches(np.zeros((0, 2), np.int64), np.zeros(0))  # read-only, shared


def _sources(source1, source2, gt_correspondences):
    s1 = _knobs.indices(source1, "source1", low=-1)
    s2 = _knobs.indices(source2, "source2", low=-1)
    gt = _knobs.index_pairs(gt_correspondences, "gt_correspondences")
    for name, s in (("source1", s1), ("source2", s2)):
        real = s[s >= 0]
        if np.unique(real).size != real.size:
            raise ValueError(f"{name}: a GT plane appears twice among the true detections")
    for col in (0, 1):
        if np.unique(gt[:, col]).size != gt.shape[0]:
            raise ValueError(f"gt_correspondences: a GT plane of view {col + 1} appears in two correspondences")
    return s1, s2, gt


def true_matches(source1, source2, gt_correspondences) -> np.ndarray:
    """The true candidate matches among the detections, (T, 2) int64 sorted by view-1 index.

    source1 (M1,), source2 (M2,): GT plane index of each detection (-1 for spurious), as in
    ``Detections.source``; gt_correspondences: (C, 2) pairs of GT plane indices (view 1, view 2),
    one-to-one.
    """
    s1, s2, gt = _sources(source1, source2, gt_correspondences)
    return _true_matches(s1, s2, gt)


def _true_matches(s1: np.ndarray, s2: np.ndarray, gt: np.ndarray) -> np.ndarray:
    det1 = {int(g): k for k, g in enumerate(s1) if g >= 0}
    det2 = {int(g): k for k, g in enumerate(s2) if g >= 0}
    pairs = [(det1[a], det2[b]) for a, b in gt.tolist() if a in det1 and b in det2]
    out = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    return out


def oracle_matches(source1, source2, gt_correspondences) -> CandidateMatches:
    """Exactly the true matches (``true_matches``), each with score 1."""
    t = true_matches(source1, source2, gt_correspondences)
    return CandidateMatches(t, np.ones(t.shape[0]))


def _cosines(e1, e2, M1: int, M2: int) -> np.ndarray | None:
    if e1 is None and e2 is None:
        return None
    if e1 is None or e2 is None:
        raise ValueError("embeddings1, embeddings2: give both or neither")
    a = validate.as_float(e1, "embeddings1", min_ndim=2)
    b = validate.as_float(e2, "embeddings2", min_ndim=2)
    if a.ndim != 2 or a.shape[0] != M1 or b.ndim != 2 or b.shape[0] != M2:
        raise ValueError(f"embeddings1, embeddings2: expected ({M1}, D) and ({M2}, D), got {a.shape} and {b.shape}")
    return _cosine_matrix(a, b)   # which checks that both have one D


def _cosine_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cosines (M1, M2) of finite float64 embeddings (M1, D) and (M2, D) (e.g. a ``PlaneSet``'s)."""
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"embeddings1, embeddings2: expected one embedding size D, got {a.shape} and {b.shape}")
    na, nb = np.linalg.norm(a, axis=1, keepdims=True), np.linalg.norm(b, axis=1, keepdims=True)
    if np.any(na == 0) or np.any(nb == 0):
        raise ValueError("embeddings1, embeddings2: zero embedding")
    return np.clip((a / na) @ (b / nb).T, -1.0, 1.0)


@dataclass(frozen=True)
class CorruptedMatcher:
    """The true matches corrupted to a target precision and recall, in expectation over pairs.

    Model, per pair with T true matches among M1 x M2 detection pairs: each true match is kept with
    probability ``recall``; then W wrong pairs are added, W the stochastic rounding of
    ``recall * T * (1 - precision) / precision`` (so E[TP] / (E[TP] + E[W]) = precision, the pooled
    precision), drawn without replacement among the M1 * M2 - T non-true pairs (W is capped there,
    which only binds for tiny pairs) with weights ``exp(cos / similarity_temperature)``, cos the
    cosine similarity of the two detections' embeddings when given (wrong matches prefer
    similar-looking planes), uniform otherwise. Wrong pairs may share a plane with another match.
    Recall is with respect to the true matches among the detections; against all GT
    correspondences it is further reduced by missed detections.

    Scores: ``(1 + cos) / 2`` with embeddings, 1 without. Output sorted by (view-1, view-2) index.
    """

    precision: float = 0.5
    recall: float = 0.5
    similarity_temperature: float = 0.1

    def __post_init__(self):
        _knobs.probability(self.precision, "precision", open_low=True)
        _knobs.probability(self.recall, "recall")
        _knobs.positive(self.similarity_temperature, "similarity_temperature")

    def match(self, source1, source2, gt_correspondences, rng, *, embeddings1=None,
              embeddings2=None) -> CandidateMatches:
        """Candidate matches of one pair. source1 (M1,), source2 (M2,), gt_correspondences (C, 2) as in
        ``true_matches``; embeddings1 (M1, D), embeddings2 (M2, D) optional."""
        s1, s2, gt = _sources(source1, source2, gt_correspondences)
        _knobs.generator(rng)
        M1, M2 = s1.size, s2.size
        cos = _cosines(embeddings1, embeddings2, M1, M2)
        true = _true_matches(s1, s2, gt)
        T = true.shape[0]
        kept = true[rng.random(T) < self.recall]

        expected_wrong = self.recall * T * (1.0 - self.precision) / self.precision
        W = int(np.floor(expected_wrong))
        W += int(rng.random() < expected_wrong - W)
        is_true = np.zeros((M1, M2), bool)
        is_true[true[:, 0], true[:, 1]] = True
        free = np.flatnonzero(~is_true.ravel())
        W = min(W, free.size)
        if W:
            # Gumbel top-W: the same law as drawing W pairs one by one, without replacement, by weight.
            keys = rng.gumbel(size=free.size)
            if cos is not None:
                keys += cos.ravel()[free] / self.similarity_temperature
            chosen = free[np.argsort(-keys, kind="stable")[:W]]
            wrong = np.stack(np.unravel_index(chosen, (M1, M2)), axis=1).astype(np.int64)
        else:
            wrong = np.zeros((0, 2), np.int64)
        pairs = np.concatenate([kept, wrong])
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        scores = np.ones(pairs.shape[0]) if cos is None else (1.0 + cos[pairs[:, 0], pairs[:, 1]]) / 2.0
        return CandidateMatches(pairs, np.clip(scores, 0.0, 1.0))


@dataclass(frozen=True)
class SinkhornMatcher:
    """The core's matcher on simulated detections (paper Sec. 3.2, Eq. (4) and ``eq:full_score``).

    ``S = S_e + S_g``: S_e[i, j] = embedding_scale * <e1_i, e2_j> for the unit appearance embeddings
    (the official S_e is <d1, d2> / 16 for 256-d descriptors, section 5.3; the default
    embedding_scale = 16 is that formula on embeddings rescaled to unit variance per component, i.e.
    norm sqrt(256)); S_g = ``planegeom.matching.geometric_affinity`` of the view-1 planes warped by the
    *initial* pose against the view-2 planes (normal_weight per degree, offset_weight per metre).
    Then log-domain Sinkhorn with a constant dustbin score (official: a learned scalar initialised to
    1.0) for ``iters`` iterations, and the mutual maxima with assignment probability above
    ``threshold``. Scores are those probabilities. ``use_appearance`` / ``use_geometry`` switch the
    two terms off (the paper's matching ablation, tab:matching_ab).

    Precision and recall rise and fall with embedding_scale (appearance weight against geometry),
    dustbin (a larger one leaves more planes unmatched), threshold, and, upstream, the appearance
    model's view_noise and group_share and the initial pose error.
    """

    embedding_scale: float = 16.0
    dustbin: float = 1.0
    threshold: float = 0.2
    iters: int = 200
    normal_weight: float = 1.0 / 8.0
    offset_weight: float = 1.0 / 4.0
    use_appearance: bool = True
    use_geometry: bool = True

    def __post_init__(self):
        _knobs.nonneg(self.embedding_scale, "embedding_scale")
        _knobs.finite(self.dustbin, "dustbin")
        _knobs.probability(self.threshold, "threshold")
        _knobs.count(self.iters, "iters", minimum=1)
        _knobs.nonneg(self.normal_weight, "normal_weight")
        _knobs.nonneg(self.offset_weight, "offset_weight")
        for name in ("use_appearance", "use_geometry"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        if not (self.use_appearance or self.use_geometry):
            raise ValueError("use_appearance, use_geometry: at least one score term must be on")

    def _check(self, planes1: PlaneSet, planes2: PlaneSet, initial: Pose) -> None:
        for name, ps in (("planes1", planes1), ("planes2", planes2)):
            if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
                raise ValueError(f"{name}: expected an unbatched PlaneSet, got {type(ps).__name__}")
            if self.use_appearance and ps.embeddings is None:
                raise ValueError(f"{name}: embeddings are required when use_appearance is on "
                                 "(make them with AppearanceModel.embed)")
        if not isinstance(initial, Pose) or initial.shape != ():
            raise ValueError("initial: expected an unbatched Pose")

    def scores(self, planes1: PlaneSet, planes2: PlaneSet, initial: Pose) -> np.ndarray:
        """The score matrix S (M1, M2) of the detected planes under the initial pose ``cam2_from_cam1``."""
        self._check(planes1, planes2, initial)
        M1, M2 = len(planes1), len(planes2)
        S = np.zeros((M1, M2))
        if self.use_appearance:
            S += self.embedding_scale * _cosines(planes1.embeddings, planes2.embeddings, M1, M2)
        if self.use_geometry and M1 and M2:
            S += geometric_affinity(planes1.normals, planes1.offsets, planes2.normals, planes2.offsets,
                                    initial.R, initial.t, normal_weight=self.normal_weight,
                                    offset_weight=self.offset_weight)
        return S

    def match(self, planes1: PlaneSet, planes2: PlaneSet, initial: Pose) -> CandidateMatches:
        """Candidate matches of the detected planes (with embeddings) of both views under ``initial``."""
        S = self.scores(planes1, planes2, initial)
        if S.size == 0:
            return _NO_MATCHES
        return self._candidates(sinkhorn(S, self.dustbin, self.iters))

    def match_many(self, pairs) -> list[CandidateMatches]:
        """``match`` of several pairs [(planes1, planes2, initial), ...] with one batched score matrix
        and Sinkhorn.

        The pairs are padded to the largest plane sets (the padding is masked out), which changes the
        order of some sums: a pair's scores agree with ``match`` to about 1e-15, not to the last bit.
        A list of one pair gives ``match``'s bytes.
        """
        pairs = list(pairs)
        if len(pairs) == 1:
            return [self.match(*pairs[0])]
        for p in pairs:
            self._check(*p)
        sizes = [(len(p1), len(p2)) for p1, p2, _ in pairs]
        full = [b for b, (m1, m2) in enumerate(sizes) if m1 and m2]
        out = [_NO_MATCHES] * len(pairs)
        if not full:
            return out
        B, K1, K2 = len(full), max(sizes[b][0] for b in full), max(sizes[b][1] for b in full)
        S, rv, cv = np.zeros((B, K1, K2)), np.zeros((B, K1), bool), np.zeros((B, K2), bool)
        # Padding planes: the unit normal z at offset 1 m (any valid plane; their scores are masked out).
        n1, d1 = np.tile([0.0, 0.0, 1.0], (B, K1, 1)), np.ones((B, K1))
        n2, d2 = np.tile([0.0, 0.0, 1.0], (B, K2, 1)), np.ones((B, K2))
        for k, b in enumerate(full):
            (p1, p2, _), (m1, m2) = pairs[b], sizes[b]
            rv[k, :m1], cv[k, :m2] = True, True
            n1[k, :m1], d1[k, :m1], n2[k, :m2], d2[k, :m2] = p1.normals, p1.offsets, p2.normals, p2.offsets
            if self.use_appearance:   # PlaneSet embeddings are checked finite float64 (M, D) already
                S[k, :m1, :m2] += self.embedding_scale * _cosine_matrix(p1.embeddings, p2.embeddings)
        if self.use_geometry:
            R = np.stack([pairs[b][2].R for b in full])
            t = np.stack([pairs[b][2].t for b in full])
            S += geometric_affinity(n1, d1, n2, d2, R, t, normal_weight=self.normal_weight,
                                    offset_weight=self.offset_weight)
        log_p = sinkhorn(S, self.dustbin, self.iters, row_valid=rv, col_valid=cv)
        for b, cand in zip(full, self._candidates_many(log_p)):
            out[b] = cand
        return out

    def _candidates(self, log_p: np.ndarray) -> CandidateMatches:
        """Mutual matches of one Sinkhorn output (M1 + 1, M2 + 1) and their probabilities."""
        return self._candidates_many(log_p[None])[0]

    def _candidates_many(self, log_p: np.ndarray) -> list[CandidateMatches]:
        """``_candidates`` of each Sinkhorn output of a batch (B, K1 + 1, K2 + 1). Padding entries of log P
        are -inf: they never win a row or column of a real plane, nor pass the threshold, so the batch's
        mutual maxima are each problem's own (in ``assignment_pairs`` order)."""
        k, i, j = np.nonzero(mutual_matches(log_p, self.threshold))
        scores = np.clip(np.exp(log_p[k, i, j]), 0.0, 1.0)
        bounds = np.searchsorted(k, np.arange(len(log_p) + 1))
        ij = np.stack([i, j], axis=1).astype(np.int64, copy=False)
        return [validate.unchecked(CandidateMatches, matches=ij[lo:hi], scores=scores[lo:hi])
                for lo, hi in zip(bounds[:-1], bounds[1:])]


def match_quality(matches, truth, *, num_true: int | None = None) -> MatchQuality:
    """Precision and recall counts of candidate matches (K, 2) against the true matches truth (T, 2).

    num_true: the recall's denominator, default T (recall among the detections); pass the number of
    GT correspondences for the recall against all of them (the paper's, where missed planes count).
    """
    m = _knobs.index_pairs(matches, "matches")
    t = _knobs.index_pairs(truth, "truth")
    for name, a in (("matches", m), ("truth", t)):
        if np.unique(a, axis=0).shape[0] != a.shape[0]:
            raise ValueError(f"{name}: contains a repeated pair")
    actual = t.shape[0] if num_true is None else _knobs.count(num_true, "num_true")
    if actual < t.shape[0]:
        raise ValueError(f"num_true: {actual} is fewer than the {t.shape[0]} true matches given")
    true_set = set(map(tuple, t.tolist()))
    tp = sum(1 for pair in map(tuple, m.tolist()) if pair in true_set)
    return MatchQuality(tp, m.shape[0], actual)
