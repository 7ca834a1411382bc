"""Plane-matching quality: NOPE-SAC's precision / recall / F-score and SparsePlanes' IPAA-X.

* **Precision / recall / F** (the paper's ``tab:matching_compare``; NOPE-SAC ``eval.py``,
  ``evaluate_matching_precision_recall``; research/nopesac_official.md section 6.2 item 8): each
  predicted plane takes its best-IoU GT plane of its view (the first on ties); a predicted pair (i, j)
  is correct when both best IoUs are >= 0.5 and the two GT planes form a GT correspondence. Counts are
  pooled over the set: precision = correct / predicted pairs, recall = correct / GT correspondences
  (predicted pairs are counted, so two predicted pairs on one GT correspondence count twice, as the
  official code does), F = 2PR / (P + R).
* **IPAA-X** (SparsePlanes ``compute_IPAA``, run on GT planes; research/baselines.md section 2.2): per
  pair, wrong = GT correspondences not predicted + view-1 planes outside the GT correspondences with a
  prediction + view-2 planes likewise; p = wrong / (N1 + N2 - |GT|); IPAA-X is the percentage of pairs
  with ``(1 - p) * 100 >= X``, X in 0, 10, ..., 100.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import validate

__all__ = ["MatchingCounts", "best_gt_planes", "matching_counts", "ipaa_error", "ipaa_table", "IPAA_LEVELS"]

#: The IPAA levels X of SparsePlanes' table (percent of correct decisions).
IPAA_LEVELS = tuple(range(0, 101, 10))


@dataclass(frozen=True)
class MatchingCounts:
    """Counts of one pair or pooled over pairs (``a + b``): true_positives (correct predicted pairs),
    predicted (predicted pairs) and actual (the correspondences the recall is relative to).

    precision = TP / predicted and recall = TP / actual are NaN when their denominator is 0 (no
    prediction, no correspondence); f_score = 2PR / (P + R), NaN when P + R is 0 or undefined.
    """

    true_positives: int
    predicted: int
    actual: int

    def __add__(self, other: MatchingCounts) -> MatchingCounts:
        if not isinstance(other, MatchingCounts):
            return NotImplemented
        return MatchingCounts(self.true_positives + other.true_positives, self.predicted + other.predicted,
                              self.actual + other.actual)

    @property
    def precision(self) -> float:
        return self.true_positives / self.predicted if self.predicted else float("nan")

    @property
    def recall(self) -> float:
        return self.true_positives / self.actual if self.actual else float("nan")

    @property
    def f_score(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else float("nan")

    def as_dict(self) -> dict[str, float]:
        """Percentages keyed as the columns of ``tab:matching_compare`` in ``tables.json``, plus the counts."""
        return {"precision_pct": 100.0 * self.precision, "recall_pct": 100.0 * self.recall,
                "f_score_pct": 100.0 * self.f_score, "true_positives": self.true_positives, "predicted": self.predicted,
                "actual": self.actual}


def _pairs(x, name: str) -> np.ndarray:
    m = np.asarray(x)
    if m.size == 0:
        return np.zeros((0, 2), np.int64)
    if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2 or m.min() < 0:
        raise ValueError(f"{name}: expected non-negative integer index pairs (K, 2), got {m.dtype} {m.shape}")
    return m.astype(np.int64)


def _iou(x, name: str) -> np.ndarray:
    iou = validate.as_float(x, name, min_ndim=2)
    if iou.ndim != 2 or np.any(iou < 0) or np.any(iou > 1):
        raise ValueError(f"{name}: expected a matrix (predicted planes, GT planes) of IoUs in [0, 1], got shape {iou.shape}")
    return iou


def best_gt_planes(iou, min_iou: float = 0.5) -> np.ndarray:
    """For each predicted plane, its best-IoU GT plane (the first on ties), or -1 when that IoU is below
    ``min_iou`` or the view has no GT plane. iou: (M_pred, M_gt) mask IoUs of one view. Returns (M_pred,) int64."""
    iou = _iou(iou, "iou")
    min_iou = validate.finite_scalar(min_iou, "min_iou", nonneg=True)
    if iou.shape[1] == 0:
        return np.full(iou.shape[0], -1, np.int64)
    best = iou.argmax(axis=1)
    return np.where(iou[np.arange(len(best)), best] >= min_iou, best, -1).astype(np.int64)


def matching_counts(pred_matches, gt_matches, iou1, iou2, *, min_iou: float = 0.5) -> MatchingCounts:
    """Counts of one pair for the matching precision and recall.

    pred_matches (K, 2): predicted pairs (view-1 plane, view-2 plane) of the predicted planes;
    gt_matches (C, 2): GT correspondences among the GT planes; iou1 (M1p, M1g), iou2 (M2p, M2g): mask
    IoUs of the predicted against the GT planes of each view (``planegeom.metrics_planes.mask_iou``).
    """
    pm, gm = _pairs(pred_matches, "pred_matches"), _pairs(gt_matches, "gt_matches")
    iou1, iou2 = _iou(iou1, "iou1"), _iou(iou2, "iou2")
    for col, (name, iou) in enumerate((("iou1", iou1), ("iou2", iou2))):
        if pm.size and pm[:, col].max() >= iou.shape[0]:
            raise ValueError(f"pred_matches: column {col} indexes {iou.shape[0]} predicted planes ({name}) out of range")
        if gm.size and gm[:, col].max() >= iou.shape[1]:
            raise ValueError(f"gt_matches: column {col} indexes {iou.shape[1]} GT planes ({name}) out of range")
    g1, g2 = best_gt_planes(iou1, min_iou), best_gt_planes(iou2, min_iou)
    truth = set(map(tuple, gm.tolist()))
    correct = sum(1 for i, j in pm.tolist() if g1[i] >= 0 and g2[j] >= 0 and (int(g1[i]), int(g2[j])) in truth)
    return MatchingCounts(int(correct), int(pm.shape[0]), int(gm.shape[0]))


def ipaa_error(pred_matches, gt_matches, num_planes1: int, num_planes2: int) -> float:
    """SparsePlanes' per-pair share of wrong decisions p in [0, 1] (``compute_IPAA``).

    pred_matches (K, 2) and gt_matches (C, 2) index the same planes (the GT planes, as the official
    protocol runs with GT boxes): num_planes1 in view 1, num_planes2 in view 2.
    """
    pm, gm = _pairs(pred_matches, "pred_matches"), _pairs(gt_matches, "gt_matches")
    n1 = validate.integer(num_planes1, "num_planes1")
    n2 = validate.integer(num_planes2, "num_planes2")
    for name, m in (("pred_matches", pm), ("gt_matches", gm)):
        if m.size and (m[:, 0].max() >= n1 or m[:, 1].max() >= n2):
            raise ValueError(f"{name}: indices out of range for {n1} and {n2} planes")
    denominator = n1 + n2 - gm.shape[0]
    if denominator <= 0:
        raise ValueError(f"num_planes1, num_planes2: {n1} + {n2} planes less {gm.shape[0]} GT correspondences leave no decision")
    assigned = np.zeros((n1, n2), bool)
    assigned[pm[:, 0], pm[:, 1]] = True
    wrong = int(np.sum(~assigned[gm[:, 0], gm[:, 1]]))
    wrong += int(np.sum(assigned[np.setdiff1d(np.arange(n1), gm[:, 0])].any(axis=1)))
    wrong += int(np.sum(assigned[:, np.setdiff1d(np.arange(n2), gm[:, 1])].any(axis=0)))
    return float(wrong) / denominator


def ipaa_table(errors, levels=IPAA_LEVELS) -> dict[str, float]:
    """IPAA-X in percent of pairs, keyed ``ipaa_<X>``: the share of pairs whose ``(1 - p) * 100 >= X``.

    errors: (N,) per-pair ``ipaa_error`` values, N >= 1; levels: the X values (default 0, 10, ..., 100).
    """
    p = validate.as_float(errors, "errors").reshape(-1)
    if p.size == 0 or np.any(p < 0) or np.any(p > 1):
        raise ValueError(f"errors: expected one or more shares in [0, 1], got {p.size} values")
    score = (1 - p) * 100   # the official expression
    return {f"ipaa_{x:g}": 100.0 * float(np.mean(score >= x)) for x in levels}
