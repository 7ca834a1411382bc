"""Statistics of a synthetic pair set beside the realism targets of real Matterport3D / ScanNet pairs.

Targets (``shared/DESIGN.md``, "Synthetic sparse-view data", and the paper's initial-pose rows):
relative rotation median 42° and translation median 2.3 m (MP3D; tolerance 10° and 0.4 m); mean
image overlap 10-35 %; normal-rank shares 6 / 35 / 59 % for ranks 1 / 2 / 3 (MP3D; 10 points);
initial pose error medians and means within 10 % (MP3D 0.69 m / 11.16°, 1.08 m / 21.49°; ScanNet
0.48 m / 14.68°, 0.72 m / 26.75°); matching precision and recall 50 % (5 points) for the realistic
presets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..metrics import PoseSummary, pose_summary, rotation_error_deg, translation_error_m

__all__ = ["SetStatistics", "set_statistics", "Target", "targets_for", "check_targets", "format_report"]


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
