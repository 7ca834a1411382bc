"""Statistics of a synthetic pair set beside the realism targets of real Matterport3D / ScanNet pairs.

Targets (``shared/DESIGN.md``, "Synthetic sparse-view data", and the paper's initial-pose rows):
relative rotation median 42° and translation median 2.3 m (MP3D; tolerance 10° and 0.4 m); mean
image overlap 10-35 %; normal-rank shares 6 / 35 / 59 % for ranks 1 / 2 / 3 (MP3D; 10 points);
initial pose error medians and means within 10 % (MP3D 0.69 m / 11.16°, 1.08 m / 21.49°; ScanNet
0.48 m / 14.68°, 0.72 m / 26.75°); matching precision and recall 50 % (5 points) for the realistic
presets.

Texture (DESIGN.md: SIFT matches inside matched planes at the rates of the real frames in
``shared/data/external/``): ``plane_sift_counts`` counts, per plane correspondence, the SIFT matches
inside both masks that the ground-truth plane homography confirms, with the settings of
``planegeom.keypoints``; ``sift_count_summary`` gives their distribution (``bench/sift_realism.py``
measures it on the real frames and on a preset).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import validate
from ..homography import plane_homography
from ..keypoints import FeatureCache, PlaneMatchOptions, eroded_mask, points_in_mask, ratio_matches, require_masks, sift_features
from ..metrics import PoseSummary, pose_summary, rotation_error_deg, translation_error_m
from ..pose import Pose
from ..problem import PairProblem

__all__ = ["SetStatistics", "set_statistics", "Target", "targets_for", "check_targets", "format_report",
           "SIFT_TOLERANCE_PX", "PlaneSiftCounts", "plane_sift_counts", "SiftCountSummary", "sift_count_summary",
           "SIFT_QUANTILES", "sift_count_distance"]


@dataclass(frozen=True)
class SetStatistics:
    """Summary of N pairs. Angles in degrees, lengths in metres, shares in percent.

    rank_pct: shares of pairs whose true matched normals have rank 0, 1, 2, 3; matched_planes: the
    number of true correspondences per pair (mean, median); detected_planes_mean: detected planes per
    view; initial: the initial pose's errors; precision_pct, recall_pct: of the candidate matches
    against the true matches among the detections (pooled over pairs).
    """

    count: int
    rotation_median_deg: float
    rotation_mean_deg: float
    translation_median_m: float
    translation_mean_m: float
    overlap_mean_pct: float
    overlap_min_pct: float
    overlap_max_pct: float
    rank_pct: tuple[float, float, float, float]
    matched_planes_mean: float
    matched_planes_median: float
    detected_planes_mean: float
    initial: PoseSummary
    precision_pct: float
    recall_pct: float


def set_statistics(items) -> SetStatistics:
    """Statistics of a sequence of ``PairItem`` (a ``Dataset`` or the output of ``generate``)."""
    items = list(items)
    if not items:
        raise ValueError("items: empty set of pairs")
    R = np.stack([it.gt.pose.R for it in items])
    t = np.stack([it.gt.pose.t for it in items])
    R0 = np.stack([it.problem.initial.R for it in items])
    t0 = np.stack([it.problem.initial.t for it in items])
    rot = rotation_error_deg(R, np.broadcast_to(np.eye(3), R.shape))
    trans = np.linalg.norm(t, axis=-1)
    overlap = 100.0 * np.array([it.gt.overlap for it in items])
    ranks = np.array([it.gt.rank for it in items])
    matched = np.array([len(it.gt.gt_matches) for it in items])
    detected = np.array([len(it.problem.planes1) + len(it.problem.planes2) for it in items]) / 2.0
    tp = cand = true = 0
    for it in items:
        c = {tuple(m) for m in it.problem.matches.tolist()}
        g = {tuple(m) for m in it.gt.matches.tolist()}
        tp += len(c & g)
        cand += len(c)
        true += len(g)
    return SetStatistics(
        count=len(items),
        rotation_median_deg=float(np.median(rot)), rotation_mean_deg=float(np.mean(rot)),
        translation_median_m=float(np.median(trans)), translation_mean_m=float(np.mean(trans)),
        overlap_mean_pct=float(overlap.mean()), overlap_min_pct=float(overlap.min()), overlap_max_pct=float(overlap.max()),
        rank_pct=tuple(float(100.0 * np.mean(ranks == r)) for r in range(4)),
        matched_planes_mean=float(matched.mean()), matched_planes_median=float(np.median(matched)),
        detected_planes_mean=float(detected.mean()),
        initial=pose_summary(rotation_error_deg(R0, R), translation_error_m(t0, t)),
        precision_pct=100.0 * tp / cand if cand else float("nan"),
        recall_pct=100.0 * tp / true if true else float("nan"),
    )


@dataclass(frozen=True)
class Target:
    """A realism target: ``value`` within ``low``..``high`` (the tolerance band)."""

    name: str
    target: str
    low: float
    high: float

    def met(self, value: float) -> bool:
        return bool(self.low <= value <= self.high)


_INITIAL = {"mp3d": (0.69, 11.16, 1.08, 21.49), "scannet": (0.48, 14.68, 0.72, 26.75)}


def _within(name: str, value: float, rel: float) -> Target:
    return Target(name, f"{value:g} ±{100 * rel:.0f}%", value * (1 - rel), value * (1 + rel))


def targets_for(family: str, *, realistic: bool = False) -> dict[str, Target]:
    """The targets of a preset family ("mp3d" or "scannet"), keyed by ``SetStatistics`` measure."""
    if family not in _INITIAL:
        raise ValueError(f"family: expected 'mp3d' or 'scannet', got {family!r}")
    tm, rm, tmean, rmean = _INITIAL[family]
    out = {
        "initial.trans_median_m": _within("initial translation median (m)", tm, 0.1),
        "initial.rot_median_deg": _within("initial rotation median (deg)", rm, 0.1),
        "initial.trans_mean_m": _within("initial translation mean (m)", tmean, 0.1),
        "initial.rot_mean_deg": _within("initial rotation mean (deg)", rmean, 0.1),
        "overlap_mean_pct": Target("overlap mean (%)", "10-35", 10.0, 35.0),
    }
    if family == "mp3d":
        out.update({
            "rotation_median_deg": Target("relative rotation median (deg)", "42 ±10", 32.0, 52.0),
            "translation_median_m": Target("relative translation median (m)", "2.3 ±0.4", 1.9, 2.7),
            "rank_pct.1": Target("rank-1 share (%)", "6 ±10", 0.0, 16.0),
            "rank_pct.2": Target("rank-2 share (%)", "35 ±10", 25.0, 45.0),
            "rank_pct.3": Target("rank-3 share (%)", "59 ±10", 49.0, 69.0),
        })
    if realistic:
        out.update({
            "precision_pct": Target("matching precision (%)", "50 ±5", 45.0, 55.0),
            "recall_pct": Target("matching recall (%)", "50 ±5", 45.0, 55.0),
        })
    return out


def _measure(stats: SetStatistics, key: str) -> float:
    if key.startswith("initial."):
        return float(getattr(stats.initial, key.split(".", 1)[1]))
    if key.startswith("rank_pct."):
        return stats.rank_pct[int(key.split(".")[1])]
    return float(getattr(stats, key))


def check_targets(stats: SetStatistics, targets: dict[str, Target]) -> dict[str, tuple[float, bool]]:
    """{measure: (value, met)} for every target."""
    return {k: (_measure(stats, k), t.met(_measure(stats, k))) for k, t in targets.items()}


def format_report(stats: SetStatistics, targets: dict[str, Target], *, title: str = "") -> str:
    """A plain-text table of every statistic, with its target and whether it is met."""
    checks = check_targets(stats, targets)
    rows = [("pairs", f"{stats.count}", "", "")]

    def add(label, key, value, fmt="{:.2f}"):
        t = targets.get(key)
        rows.append((label, fmt.format(value), t.target if t else "", ("yes" if checks[key][1] else "NO") if t else ""))

    add("relative rotation median (deg)", "rotation_median_deg", stats.rotation_median_deg, "{:.1f}")
    add("relative rotation mean (deg)", "rotation_mean_deg", stats.rotation_mean_deg, "{:.1f}")
    add("relative translation median (m)", "translation_median_m", stats.translation_median_m)
    add("relative translation mean (m)", "translation_mean_m", stats.translation_mean_m)
    add("overlap mean (%)", "overlap_mean_pct", stats.overlap_mean_pct, "{:.1f}")
    add("overlap min (%)", "overlap_min_pct", stats.overlap_min_pct, "{:.2f}")
    add("overlap max (%)", "overlap_max_pct", stats.overlap_max_pct, "{:.1f}")
    for r in range(4):
        add(f"rank-{r} share (%)", f"rank_pct.{r}", stats.rank_pct[r], "{:.1f}")
    add("matched planes per pair (mean)", "matched_planes_mean", stats.matched_planes_mean)
    add("matched planes per pair (median)", "matched_planes_median", stats.matched_planes_median, "{:.1f}")
    add("detected planes per view (mean)", "detected_planes_mean", stats.detected_planes_mean)
    ini = stats.initial
    for key, label, fmt in (("trans_median_m", "initial translation median (m)", "{:.2f}"),
                            ("trans_mean_m", "initial translation mean (m)", "{:.2f}"),
                            ("trans_le_1m_pct", "initial translation <= 1 m (%)", "{:.1f}"),
                            ("trans_le_0_5m_pct", "initial translation <= 0.5 m (%)", "{:.1f}"),
                            ("trans_le_0_2m_pct", "initial translation <= 0.2 m (%)", "{:.1f}"),
                            ("rot_median_deg", "initial rotation median (deg)", "{:.2f}"),
                            ("rot_mean_deg", "initial rotation mean (deg)", "{:.2f}"),
                            ("rot_le_30deg_pct", "initial rotation <= 30 deg (%)", "{:.1f}"),
                            ("rot_le_15deg_pct", "initial rotation <= 15 deg (%)", "{:.1f}"),
                            ("rot_le_10deg_pct", "initial rotation <= 10 deg (%)", "{:.1f}")):
        add(label, f"initial.{key}", getattr(ini, key), fmt)
    add("matching precision (%)", "precision_pct", stats.precision_pct, "{:.1f}")
    add("matching recall (%)", "recall_pct", stats.recall_pct, "{:.1f}")
    widths = [max(len(r[i]) for r in rows + [("measure", "generated", "target", "met")]) for i in range(4)]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
    out = [title] if title else []
    out += [line(("measure", "generated", "target", "met")), line(tuple("-" * w for w in widths))]
    out += [line(r) for r in rows]
    return "\n".join(out)


# Texture: SIFT matches per plane correspondence -------------------------------------------------------

#: How far (pixels) a view-2 keypoint may lie from its view-1 match moved by the ground-truth plane
#: homography and still count as correct: the real frames' poses and depth planes are good to a few
#: pixels (on ICL-NUIM the essential-matrix inliers lie a median 1-5 px from the ground-truth reprojection).
SIFT_TOLERANCE_PX = 8.0
#: Quantiles reported by ``sift_count_summary``.
SIFT_QUANTILES = (0.25, 0.5, 0.75, 0.9)


@dataclass(frozen=True, eq=False)
class PlaneSiftCounts:
    """SIFT matches of the M plane correspondences of one view pair, each (M,) int64.

    keypoints1, keypoints2: keypoints inside the eroded masks of the two planes; putative: their
    ratio-test matches (the candidates ``planegeom.keypoints.plane_matches`` gives RANSAC); correct:
    the putative matches that the ground-truth plane homography maps to within the tolerance.
    """

    keypoints1: np.ndarray
    keypoints2: np.ndarray
    putative: np.ndarray
    correct: np.ndarray

    def __len__(self) -> int:
        return int(self.correct.shape[0])


def plane_sift_counts(problem: PairProblem, pose: Pose, *, options: PlaneMatchOptions = PlaneMatchOptions(),
                      tolerance_px: float = SIFT_TOLERANCE_PX, cache: FeatureCache | None = None) -> PlaneSiftCounts:
    """Per plane correspondence of ``problem.matches``, the SIFT matches inside both plane masks that
    the ground truth confirms.

    problem: a ``PairProblem`` with both images, full-resolution masks and the correspondences to
    count (row j = (a, b): planes1[a] with planes2[b]; give the true ones); pose: the ground-truth
    ``cam2_from_cam1``; options: the SIFT settings, Lowe ratio and mask erosion of
    ``planegeom.keypoints.plane_matches`` (its RANSAC fields are not used); tolerance_px: pixels. A
    putative match (x1, x2) is correct when ``|pi(H x1) - x2| < tolerance_px`` with
    ``H = K (R + t n1^T / d1) K^-1`` of planes1[a] (``planegeom.homography.plane_homography``).
    cache: a ``FeatureCache`` that reuses detections.
    """
    if not isinstance(problem, PairProblem):
        raise ValueError(f"problem: expected a PairProblem, got {type(problem).__name__}")
    if not isinstance(pose, Pose) or pose.shape != ():
        raise ValueError("pose: expected an unbatched Pose (the ground-truth cam2_from_cam1)")
    if not isinstance(options, PlaneMatchOptions):
        raise ValueError(f"options: expected PlaneMatchOptions, got {type(options).__name__}")
    tol = validate.finite_scalar(tolerance_px, "tolerance_px", positive_only=True)
    masks1, masks2 = require_masks(problem, "plane_sift_counts")
    M = problem.num_matches
    counts = np.zeros((4, M), dtype=np.int64)
    if M:
        f1 = sift_features(problem.image1, options.sift, cache, "image1")
        f2 = sift_features(problem.image2, options.sift, cache, "image2")
        a, b = problem.matches[:, 0], problem.matches[:, 1]
        H = plane_homography(pose.R, pose.t, problem.planes1.normals[a], problem.planes1.offsets[a], problem.K)
        for j in range(M):
            i1 = np.flatnonzero(points_in_mask(f1.points, eroded_mask(masks1[a[j]], options.mask_erosion_px)))
            i2 = np.flatnonzero(points_in_mask(f2.points, eroded_mask(masks2[b[j]], options.mask_erosion_px)))
            pairs = ratio_matches(f1.descriptors[i1], f2.descriptors[i2], options.ratio)
            x1, x2 = f1.points[i1[pairs[:, 0]]], f2.points[i2[pairs[:, 1]]]
            mapped = np.c_[x1, np.ones(len(x1))] @ H[j].T
            with np.errstate(divide="ignore", invalid="ignore"):
                error = np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - x2, axis=1)
            counts[:, j] = len(i1), len(i2), len(pairs), np.count_nonzero((mapped[:, 2] > 0) & (error < tol))
    for row in counts:
        row.flags.writeable = False
    return PlaneSiftCounts(*counts)


@dataclass(frozen=True)
class SiftCountSummary:
    """Distribution of correct SIFT matches (``PlaneSiftCounts.correct``) over a set of view pairs.

    pairs, planes: how many pairs and plane correspondences it rests on; weight: the sum of the pair
    weights; plane_quantiles: the per-plane counts at ``SIFT_QUANTILES``; plane_mean; zero_pct: share
    of planes with no correct match; enough_pct: share of planes with at least ``enough`` (the
    refiners' ``min_inliers``); pair_quantiles: the per-pair sums at ``SIFT_QUANTILES``;
    pairs_enough_pct: share of pairs with a plane of at least ``enough``. Pair weights weigh every
    plane of the pair; shares in percent.
    """

    pairs: int
    planes: int
    weight: float
    plane_quantiles: tuple[float, ...]
    plane_mean: float
    zero_pct: float
    enough_pct: float
    pair_quantiles: tuple[float, ...]
    pairs_enough_pct: float
    enough: int


def _quantiles(x: np.ndarray, w: np.ndarray) -> tuple[float, ...]:
    if not x.size or w.sum() <= 0:
        return tuple(float("nan") for _ in SIFT_QUANTILES)
    return tuple(float(v) for v in np.quantile(x, SIFT_QUANTILES, weights=w, method="inverted_cdf"))


def _share(flags: np.ndarray, w: np.ndarray) -> float:
    return 100.0 * float(np.sum(w * flags) / w.sum()) if w.sum() > 0 else float("nan")


def sift_count_summary(counts: Sequence[PlaneSiftCounts], weights=None, *, enough: int = 12) -> SiftCountSummary:
    """The distribution of correct matches of a sequence of ``PlaneSiftCounts`` (one per pair).

    weights: None (every pair 1) or (N,) non-negative pair weights (e.g. to give a synthetic set the
    rotation histogram of the real pairs); enough: the per-plane count a refiner needs (12, the
    ``min_inliers`` of ``PlaneMatchOptions``). Weighted quantiles use the inverted CDF.
    """
    counts = list(counts)
    if not all(isinstance(c, PlaneSiftCounts) for c in counts):
        raise ValueError("counts: expected a sequence of PlaneSiftCounts")
    w = np.ones(len(counts)) if weights is None else validate.as_float(weights, "weights")
    if w.shape != (len(counts),) or np.any(w < 0):
        raise ValueError(f"weights: expected {len(counts)} non-negative pair weights, got shape {w.shape}")
    enough = validate.integer(enough, "enough", minimum=1)
    per_plane = np.concatenate([c.correct for c in counts] or [np.zeros(0, np.int64)])
    plane_w = np.repeat(w, [len(c) for c in counts])
    sums = np.array([c.correct.sum() for c in counts])
    has = np.array([bool(np.any(c.correct >= enough)) for c in counts])
    return SiftCountSummary(
        pairs=len(counts), planes=int(per_plane.size), weight=float(w.sum()),
        plane_quantiles=_quantiles(per_plane, plane_w),
        plane_mean=float(np.sum(plane_w * per_plane) / plane_w.sum()) if plane_w.sum() > 0 else float("nan"),
        zero_pct=_share(per_plane == 0, plane_w), enough_pct=_share(per_plane >= enough, plane_w),
        pair_quantiles=_quantiles(sums, w), pairs_enough_pct=_share(has, w), enough=enough)


def _weighted_cdf(values: np.ndarray, w: np.ndarray, grid: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(w[order]) / w.sum()
    k = np.searchsorted(values[order], grid, side="right")
    return np.where(k > 0, cumulative[np.maximum(k - 1, 0)], 0.0)


def sift_count_distance(counts: Sequence[PlaneSiftCounts], reference: Sequence[PlaneSiftCounts], weights=None) -> float:
    """Kolmogorov-Smirnov distance in [0, 1] between the per-plane correct-match counts of ``counts``
    (pair weights ``weights``, None: all 1) and those of ``reference``: the largest gap between their
    cumulative distributions."""
    a = sift_count_summary(counts, weights)            # checks the arguments
    sift_count_summary(reference)
    if a.planes == 0 or not any(len(c) for c in reference) or a.weight == 0:
        raise ValueError("counts, reference: both need plane correspondences with weight")
    w = np.ones(len(counts)) if weights is None else np.asarray(weights, dtype=float)
    x = np.concatenate([c.correct for c in counts]).astype(float)
    wx = np.repeat(w, [len(c) for c in counts])
    y = np.concatenate([c.correct for c in reference]).astype(float)
    grid = np.union1d(x, y)
    return float(np.max(np.abs(_weighted_cdf(x, wx, grid) - _weighted_cdf(y, np.ones_like(y), grid))))
