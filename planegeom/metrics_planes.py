"""Plane reconstruction AP of merged two-view scenes, counted exactly as the SparsePlanes evaluation
(``sparsePlane/tools/eval.py``, the protocol of the paper's ``tab:3DPlane``).

Each scene entry is a plane (unit normal, offset in metres, score) in the scene frame, tagged with the
plane it came from in each view (``sources`` (P, 2), -1 where absent: a single-view entry has one
source, a merged pair two). Per pair of scenes (predicted, ground truth):

* errors of every (prediction, GT) entry pair: offset ``|d_p - d_g|`` in metres; normal
  ``arccos(clip(|n_p . n_g|))`` in degrees (sign-agnostic); mask IoU, the mean of the per-view mask
  IoUs over the views both entries have (0 when they share none: single entries of different views);
* a prediction "hits" a GT entry under a setting when IoU >= min_iou, normal error <= max_normal_deg
  and offset error <= max_offset_m (``>=`` and ``<=`` as the official code; the paper's text says
  "less than" for the normal and offset);
* predictions are walked in list order (not by score); each takes the *first* GT entry it hits: a
  true positive if that entry is free, else a false positive (a duplicate), and a false positive when
  it hits none;
* npos is the number of GT entries.

Over a set, all pairs' detections are pooled, sorted by score descending (the official
``argsort(scores)[::-1]``: here a stable ascending sort reversed, so tied scores come last-listed
first; numpy's default sort gives that order up to 16 detections and leaves ties unspecified beyond),
and the VOC all-point AP is taken: recall TP / npos, precision TP / (TP + FP), precision made
non-increasing from the right, summed over the recall steps. AP is reported in percent.

The paper's nine columns (``PAPER_AP_SETTINGS``, keyed as ``shared/paper/tables.json``): "all",
"-offset" and "-normal" at (1 m, 30°), (0.5 m, 15°) and (0.2 m, 5°), mask IoU >= 0.5 throughout; a
dropped condition is the official 1000 (degrees or metres). References: research/baselines.md
section 2.3, research/nopesac_official.md section 6.2.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from . import validate

__all__ = [
    "APSetting",
    "PAPER_AP_SETTINGS",
    "PlaneAPCounts",
    "mask_iou",
    "entry_mask_iou",
    "plane_errors",
    "first_free_hits",
    "average_precision",
    "plane_ap_counts",
    "scene_ap_counts",
    "plane_ap_table",
]

#: The official value of a dropped condition (``EP_*_delta_thresh`` = 1000 degrees or metres).
NO_LIMIT = 1000.0


@dataclass(frozen=True)
class APSetting:
    """One AP setting: a hit needs mask IoU >= min_iou, normal error <= max_normal_deg (degrees) and
    offset error <= max_offset_m (metres)."""

    min_iou: float = 0.5
    max_normal_deg: float = NO_LIMIT
    max_offset_m: float = NO_LIMIT

    def __post_init__(self):
        for name in ("min_iou", "max_normal_deg", "max_offset_m"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)


def _paper_settings() -> dict[str, APSetting]:
    out = {}
    for metres, degrees, label in ((1.0, 30.0, "1m_30deg"), (0.5, 15.0, "0.5m_15deg"), (0.2, 5.0, "0.2m_5deg")):
        out[f"ap_all_{label}"] = APSetting(0.5, degrees, metres)
        out[f"ap_minus_offset_{label}"] = APSetting(0.5, degrees, NO_LIMIT)
        out[f"ap_minus_normal_{label}"] = APSetting(0.5, NO_LIMIT, metres)
    return out


#: The nine columns of the paper's ``tab:3DPlane``, in the column order of ``tables.json``.
PAPER_AP_SETTINGS: Mapping[str, APSetting] = MappingProxyType(_paper_settings())


def mask_iou(masks_a, masks_b) -> np.ndarray:
    """Pixel IoU (A, B) of boolean masks (A, H, W) and (B, H, W) (pycocotools' RLE IoU with
    iscrowd = 0 is the same number); 0 where both masks are empty."""
    a, b = _masks(masks_a, "masks_a"), _masks(masks_b, "masks_b")
    if a.shape[1:] != b.shape[1:]:
        raise ValueError(f"masks_a, masks_b: different mask sizes {a.shape[1:]} and {b.shape[1:]}")
    fa = a.reshape(len(a), -1).astype(np.float32)
    fb = b.reshape(len(b), -1).astype(np.float32)
    # float32 sums of 0/1 products are exact below 2**24 pixels (a 4096 x 4096 mask).
    inter = (fa @ fb.T).astype(np.float64)
    union = fa.sum(1, dtype=np.float64)[:, None] + fb.sum(1, dtype=np.float64)[None, :] - inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=union > 0)
    return out


def _masks(m, name: str) -> np.ndarray:
    m = np.asarray(m)
    if m.dtype != np.bool_ or m.ndim != 3:
        raise ValueError(f"{name}: expected bool masks (M, H, W), got {m.dtype} {m.shape}")
    if m.shape[1] * m.shape[2] >= 1 << 24:
        raise ValueError(f"{name}: masks of {m.shape[1]} x {m.shape[2]} pixels are too large (at most 2**24 pixels)")
    return m


def _sources(s, name: str) -> np.ndarray:
    s = np.asarray(s)
    if s.size == 0:
        s = np.zeros((0, 2), np.int64)
    if s.dtype.kind not in "iu" or s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"{name}: expected integers (P, 2) (view-1 and view-2 plane index, -1 for none), got "
                         f"{s.dtype} {s.shape}")
    s = s.astype(np.int64)
    if np.any(s < -1) or np.any((s == -1).all(axis=1)):
        raise ValueError(f"{name}: every entry needs a source plane in at least one view, and indices >= -1")
    return s


def entry_mask_iou(sources_pred, sources_gt, iou1, iou2) -> np.ndarray:
    """Mask IoU (P, G) of merged-scene entries: the mean, over the views both entries have, of the
    per-view IoU; 0 when they share no view.

    sources_pred (P, 2), sources_gt (G, 2): view-1 and view-2 plane index of each entry (-1 for none);
    iou1 (M1p, M1g), iou2 (M2p, M2g): per-view mask IoUs of the predicted against the GT planes. This
    is the official table: single vs single, the IoU in their common view (else 0); merged vs single,
    the IoU in the single's view; merged vs merged, the mean of both views' IoUs.
    """
    sp, sg = _sources(sources_pred, "sources_pred"), _sources(sources_gt, "sources_gt")
    total = np.zeros((len(sp), len(sg)))
    count = np.zeros((len(sp), len(sg)), np.int64)
    for v, iou in enumerate((iou1, iou2)):
        name = f"iou{v + 1}"
        iou = validate.as_float(iou, name, min_ndim=2)
        if iou.ndim != 2:
            raise ValueError(f"{name}: expected a matrix (planes predicted, planes GT), got shape {iou.shape}")
        a, b = sp[:, v], sg[:, v]
        if (a.size and a.max() >= iou.shape[0]) or (b.size and b.max() >= iou.shape[1]):
            raise ValueError(f"{name}: shape {iou.shape} too small for the view-{v + 1} plane indices of the entries")
        both = (a[:, None] >= 0) & (b[None, :] >= 0)
        total += np.where(both, iou[np.maximum(a, 0)[:, None], np.maximum(b, 0)[None, :]] if iou.size else 0.0, 0.0)
        count += both
    out = np.zeros_like(total)
    np.divide(total, count, out=out, where=count > 0)
    return out


def plane_errors(normals_pred, offsets_pred, normals_gt, offsets_gt) -> tuple[np.ndarray, np.ndarray]:
    """(normal error (P, G) in degrees, offset error (P, G) in metres) of planes (P, 3), (P,) against
    (G, 3), (G,): ``arccos(clip(|n_p . n_g|, -1, 1))`` (sign-agnostic) and ``|d_p - d_g|``."""
    npred = validate.unit_vectors(normals_pred, "normals_pred").reshape(-1, 3)
    ngt = validate.unit_vectors(normals_gt, "normals_gt").reshape(-1, 3)
    dpred = validate.as_float(offsets_pred, "offsets_pred").reshape(-1)
    dgt = validate.as_float(offsets_gt, "offsets_gt").reshape(-1)
    validate.same_count("normals_pred", npred, 0, "offsets_pred", dpred, 0)
    validate.same_count("normals_gt", ngt, 0, "offsets_gt", dgt, 0)
    # The official formula, operation for operation (``arccos(...) / pi * 180``).
    normal = np.arccos(np.clip(np.abs(npred @ ngt.T), -1, 1)) / np.pi * 180
    return normal, np.abs(dpred[:, None] - dgt[None, :])


def first_free_hits(hits) -> np.ndarray:
    """True positives (P,) bool of predictions walked in list order over a hit matrix (P, G) bool.

    Each prediction takes the first GT entry it hits (the official ``argmax`` of its binary row): a true
    positive when that entry is not taken yet; a duplicate (taken) or no hit is a false positive.
    """
    h = np.asarray(hits)
    if h.dtype != np.bool_ or h.ndim != 2:
        raise ValueError(f"hits: expected a bool matrix (P, G), got {h.dtype} {h.shape}")
    tp = np.zeros(h.shape[0], bool)
    if h.shape[1] == 0:
        return tp
    first = h.argmax(axis=1)
    any_hit = h.any(axis=1)
    taken = np.zeros(h.shape[1], bool)
    for i in np.flatnonzero(any_hit):
        j = first[i]
        if not taken[j]:
            tp[i] = taken[j] = True
    return tp


def average_precision(true_positive, scores, npos: int) -> float:
    """VOC all-point average precision (a fraction in [0, 1]) of pooled detections.

    true_positive (N,) bool, scores (N,) (any real order); npos >= 1 the number of GT entries. Sorted
    by score descending as the official ``argsort(scores)[::-1]`` (stable ascending, reversed: tied
    scores come last-listed first); detections beyond npos true positives add nothing.
    """
    tp = np.asarray(true_positive)
    if tp.dtype != np.bool_ or tp.ndim != 1:
        raise ValueError(f"true_positive: expected a bool vector (N,), got {tp.dtype} {tp.shape}")
    sc = validate.as_float(scores, "scores").reshape(-1)
    if sc.shape != tp.shape:
        raise ValueError(f"scores: expected {tp.shape[0]} values to match true_positive, got {sc.shape[0]}")
    npos = validate.integer(npos, "npos", minimum=1)
    if int(tp.sum()) > npos:
        raise ValueError(f"true_positive: {int(tp.sum())} true positives for npos = {npos} GT entries")
    order = np.argsort(sc, kind="stable")[::-1]
    tps = np.cumsum(tp[order].astype(np.float64))
    fps = np.cumsum((~tp[order]).astype(np.float64))
    rec = tps / npos
    prec = tps / (fps + tps)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    ap = 0.0
    for i in steps:  # summed in order, as the official loop
        ap += (mrec[i] - mrec[i - 1]) * mpre[i]
    return float(ap)


@dataclass(frozen=True, eq=False)
class PlaneAPCounts:
    """Detections of one pair or of several pooled (``a + b``): true_positives (S, N) bool, one row per
    setting (``settings`` names, in order); scores (N,); npos, the number of GT entries."""

    settings: tuple[str, ...]
    true_positives: np.ndarray
    scores: np.ndarray
    npos: int

    def __add__(self, other: PlaneAPCounts) -> PlaneAPCounts:
        if not isinstance(other, PlaneAPCounts):
            return NotImplemented
        if other.settings != self.settings:
            raise ValueError(f"other: settings {other.settings} differ from {self.settings}")
        return PlaneAPCounts(self.settings, np.concatenate([self.true_positives, other.true_positives], axis=1),
                             np.concatenate([self.scores, other.scores]), self.npos + other.npos)

    @property
    def detections(self) -> int:
        return int(self.scores.shape[0])

    def ap(self) -> dict[str, float]:
        """AP in percent per setting (0 to 100), keyed by setting name."""
        if self.npos == 0:
            raise ValueError("npos: no ground-truth planes, the AP is undefined")
        return {name: 100.0 * average_precision(tp, self.scores, self.npos)
                for name, tp in zip(self.settings, self.true_positives)}


def plane_ap_counts(normals_pred, offsets_pred, scores_pred, sources_pred, normals_gt, offsets_gt, sources_gt,
                    iou1, iou2, settings: Mapping[str, APSetting] = PAPER_AP_SETTINGS) -> PlaneAPCounts:
    """True positives of one pair's merged predicted scene against its merged GT scene, per setting.

    Predicted entries: normals (P, 3), offsets (P,) metres, scores (P,), sources (P, 2); GT entries:
    normals (G, 3), offsets (G,), sources (G, 2); both in the same (scene) frame. iou1 (M1p, M1g) and
    iou2 (M2p, M2g): per-view mask IoUs of the predicted against the GT planes (``mask_iou``).
    """
    settings = _settings(settings)
    sc = validate.as_float(scores_pred, "scores_pred").reshape(-1)
    normal, offset = plane_errors(normals_pred, offsets_pred, normals_gt, offsets_gt)
    iou = entry_mask_iou(sources_pred, sources_gt, iou1, iou2)
    if iou.shape != normal.shape or sc.shape[0] != normal.shape[0]:
        raise ValueError(f"sources_pred, sources_gt, scores_pred: {iou.shape[0]} and {iou.shape[1]} entries and "
                         f"{sc.shape[0]} scores for {normal.shape[0]} predicted and {normal.shape[1]} GT planes")
    tp = np.stack([first_free_hits((iou >= s.min_iou) & (normal <= s.max_normal_deg) & (offset <= s.max_offset_m))
                   for s in settings.values()]) if settings else np.zeros((0, len(sc)), bool)
    return PlaneAPCounts(tuple(settings), tp.reshape(len(settings), len(sc)), sc, int(normal.shape[1]))


def _settings(settings) -> Mapping[str, APSetting]:
    if not isinstance(settings, Mapping) or not settings or not all(isinstance(s, APSetting) for s in settings.values()):
        raise ValueError("settings: expected a non-empty mapping of name -> APSetting")
    return settings


def scene_ap_counts(pred, gt, settings: Mapping[str, APSetting] = PAPER_AP_SETTINGS) -> PlaneAPCounts:
    """``plane_ap_counts`` of two ``PlanarScene``s of one pair (predicted, GT), with the per-view mask IoUs
    of their planes' masks. Both scenes must be in the same frame and carry masks in both views."""
    from .reconstruct import PlanarScene

    for name, s in (("pred", pred), ("gt", gt)):
        if not isinstance(s, PlanarScene):
            raise ValueError(f"{name}: expected a PlanarScene, got {type(s).__name__}")
        for view, planes in ((1, s.planes1), (2, s.planes2)):
            if planes.masks is None:
                raise ValueError(f"{name}: the view-{view} planes have no masks (the AP needs mask IoU)")
    if not np.allclose(pred.world_from_cam2.as_matrix(), gt.world_from_cam2.as_matrix(), atol=1e-12):
        raise ValueError("pred, gt: the scenes are not in the same frame (their camera-2 poses differ)")
    return plane_ap_counts(pred.normals, pred.offsets, pred.scores, pred.sources, gt.normals, gt.offsets, gt.sources,
                           mask_iou(pred.planes1.masks, gt.planes1.masks), mask_iou(pred.planes2.masks, gt.planes2.masks),
                           settings)


def plane_ap_table(pred_scenes, gt_scenes, settings: Mapping[str, APSetting] = PAPER_AP_SETTINGS) -> dict[str, float]:
    """AP in percent per column of ``tab:3DPlane`` (or ``settings``) over one pair or many.

    pred_scenes, gt_scenes: a ``PlanarScene`` each, or equal-length sequences of them (pair by pair);
    detections are pooled over the pairs before the AP (the official protocol).
    """
    from .reconstruct import PlanarScene

    if isinstance(pred_scenes, PlanarScene) or isinstance(gt_scenes, PlanarScene):
        pred_scenes, gt_scenes = [pred_scenes], [gt_scenes]
    if not isinstance(pred_scenes, Sequence) or not isinstance(gt_scenes, Sequence):
        raise ValueError("pred_scenes, gt_scenes: expected PlanarScenes or sequences of them")
    if len(pred_scenes) != len(gt_scenes) or not pred_scenes:
        raise ValueError(f"pred_scenes, gt_scenes: expected equal non-zero numbers of scenes, got {len(pred_scenes)} "
                         f"and {len(gt_scenes)}")
    counts = None
    for p, g in zip(pred_scenes, gt_scenes):
        c = scene_ap_counts(p, g, settings)
        counts = c if counts is None else counts + c
    return counts.ap()
