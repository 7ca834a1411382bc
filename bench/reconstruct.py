"""``planegeom reconstruct``: the planar scene of a synthetic pair, exported and scored as the paper does.

For one pair (``--pair I``): the pose comes from a refiner (``planegeom.refiners.get(NAME)``) or is the
ground truth (``--method gt``); the matches merged are the refiner's own assignment when it makes one
(``RefineResult.matches``), else the problem's candidate matches, kept only where they agree with the
pose (``pose_consistent_matches``, NOPE-SAC's filter before merging; ``--no-pose-check`` keeps them
all). The scene is reconstructed from the detected planes (scores 1: the synthetic detections have no
confidences) and written as ``scene.ply``, ``scene.glb`` and ``scene.png`` in ``--out``, with
``metrics.json``; the printed metrics are the nine AP columns of ``tab:3DPlane`` against the GT scene
(GT planes, masks, correspondences and pose), the matching precision / recall / F of the merged
matches (``tab:matching_compare``'s rule) and the pose errors. With ``--pairs N`` instead, the first N
pairs are scored and the metrics pooled over them (the paper's protocol), and nothing but
``metrics.json`` is written.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import planegeom as pg
from planegeom.metrics_matching import MatchingCounts, matching_counts
from planegeom.metrics_planes import PlaneAPCounts, mask_iou, scene_ap_counts
from planegeom.reconstruct import PlanarScene, ground_truth_scene, pose_consistent_matches, reconstruct
from planegeom.files import write_text

__all__ = ["PairReconstruction", "reconstruct_pair", "evaluate_pairs", "format_ap_table", "run_reconstruct",
           "GT_METHOD"]

#: The method name that uses the ground-truth pose.
GT_METHOD = "gt"
MESH_FILES = ("scene.ply", "scene.glb")
PNG_FILE = "scene.png"


@dataclass(frozen=True, eq=False)
class PairReconstruction:
    """One pair's reconstruction: index in the set, method, the predicted and GT scenes, the matches
    merged (K, 2) and the candidates they came from (C,), the pose errors (degrees, metres), the AP
    counts and matching counts, and the seconds spent refining (the refiner's share of its batch) and
    reconstructing (the scene and its scoring, without export)."""

    index: int
    method: str
    pred: PlanarScene
    gt: PlanarScene
    matches: np.ndarray
    candidates: int
    rot_err_deg: float
    trans_err_m: float
    ap: PlaneAPCounts
    matching: MatchingCounts
    refine_s: float
    reconstruct_s: float


def _refiner(method: str, problems):
    """The refiner called ``method`` (None for the GT pose), checked against what the problems hold."""
    if method == GT_METHOD:
        return None
    cls = pg.refiners.refiner_class(method)          # ValueError naming the known methods
    reason = cls.unavailable()
    if reason:
        raise ValueError(f"method: {method!r} is unavailable ({reason})")
    missing = sorted({m for p in problems for m in cls.missing(p)})
    if missing:
        raise ValueError(f"method: {method!r} needs {', '.join(missing)}, which the set's problems lack")
    return pg.refiners.get(method)


def _results(refiner, problems):
    if refiner is None:
        return [None] * len(problems)
    if type(refiner).requires or type(refiner).slow:
        return [refiner.refine_batch([p])[0] for p in problems]
    return refiner.refine_batch(problems)


def reconstruct_pair(item, index: int, method: str, result=None, *, pose_check: bool = True) -> PairReconstruction:
    """Reconstruct and score one ``PairItem`` (``planegeom.synth``) with the pose of ``result`` (a
    ``RefineResult``) or, for ``method == "gt"``, the GT pose."""
    problem, truth = item.problem, item.gt
    pose = truth.pose if result is None else result.pose
    candidates = problem.matches if result is None or result.matches is None else result.matches
    start = time.perf_counter()
    matches = np.asarray(candidates, np.int64).reshape(-1, 2)
    if pose_check and len(matches):
        matches = matches[pose_consistent_matches(problem.planes1, problem.planes2, matches, pose)]
    images = (problem.image1, problem.image2)
    pred = reconstruct(problem.planes1, problem.planes2, matches, pose, problem.K, images=images)
    gt = ground_truth_scene(truth.planes1, truth.planes2, truth.gt_matches, truth.pose, problem.K, images=images)
    ap = scene_ap_counts(pred, gt)
    matching = matching_counts(matches, truth.gt_matches, mask_iou(problem.planes1.masks, truth.planes1.masks),
                               mask_iou(problem.planes2.masks, truth.planes2.masks))
    seconds = time.perf_counter() - start
    rot = float(pg.rotation_error_deg(pose.R, truth.pose.R))
    trans = float(pg.translation_error_m(pose.t, truth.pose.t))
    return PairReconstruction(index, method, pred, gt, matches, len(candidates), rot, trans, ap, matching,
                              0.0 if result is None else result.wall_time_s, seconds)


def evaluate_pairs(items, method: str, *, pose_check: bool = True, first_index: int = 0) -> list[PairReconstruction]:
    """``reconstruct_pair`` of every item (refined in one batch where the refiner vectorises)."""
    items = list(items)
    refiner = _refiner(method, [it.problem for it in items])
    results = _results(refiner, [it.problem for it in items])
    return [reconstruct_pair(it, first_index + i, method, r, pose_check=pose_check)
            for i, (it, r) in enumerate(zip(items, results))]


def _pooled(runs):
    ap, matching = runs[0].ap, runs[0].matching
    for r in runs[1:]:
        ap, matching = ap + r.ap, matching + r.matching
    return ap, matching


def format_ap_table(ap: dict[str, float]) -> str:
    """The nine AP columns as a 3 x 3 text table (thresholds by row; All, -Offset, -Normal by column)."""
    rows = [("1 m, 30°", "1m_30deg"), ("0.5 m, 15°", "0.5m_15deg"), ("0.2 m, 5°", "0.2m_5deg")]
    lines = [f"{'AP (%)':<12}{'All':>8}{'-Offset':>9}{'-Normal':>9}"]
    for title, key in rows:
        lines.append(f"{title:<12}{ap[f'ap_all_{key}']:>8.2f}{ap[f'ap_minus_offset_{key}']:>9.2f}"
                     f"{ap[f'ap_minus_normal_{key}']:>9.2f}")
    return "\n".join(lines)


def _matching_line(m: MatchingCounts) -> str:
    pct = lambda x: "-" if x != x else f"{100 * x:.1f} %"
    return (f"matching: precision {pct(m.precision)}, recall {pct(m.recall)}, F {pct(m.f_score)} "
            f"({m.true_positives} correct of {m.predicted} merged, {m.actual} GT correspondences)")


def _out_dir(out) -> Path:
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"out: {str(path)!r} is not a directory") from None
    except OSError as exc:
        raise ValueError(f"out: cannot create {str(path)!r} ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"out: {str(path)!r} is not writable")
    return path


def _write_json(path: Path, payload: dict) -> None:
    text = json.dumps(payload, indent=2, sort_keys=True) + "\n"
    write_text(path, text)


def _metrics(runs, ap: dict, matching: MatchingCounts, data: str, method: str) -> dict:
    return {"data": data, "method": method, "pairs": [r.index for r in runs], "ap_pct": ap,
            "npos": int(sum(r.ap.npos for r in runs)), "detections": int(sum(r.ap.detections for r in runs)),
            "matching": matching.as_dict(),
            "rot_err_deg": [r.rot_err_deg for r in runs], "trans_err_m": [r.trans_err_m for r in runs],
            "reconstruct_ms_median": 1e3 * float(np.median([r.reconstruct_s for r in runs])),
            "refine_ms_median": 1e3 * float(np.median([r.refine_s for r in runs]))}


def run_reconstruct(data: str, method: str, out: str | None, *, pair: int | None = None, pairs: int | None = None,
                    pose_check: bool = True) -> str:
    """What ``planegeom reconstruct`` does; returns the text it prints."""
    from planegeom.synth import load_dataset

    dataset = load_dataset(data)             # ValueError for a missing or unreadable file
    if (pair is None) == (pairs is None):
        raise ValueError("pair: give --pair I (one pair, exported) or --pairs N (the first N pairs, pooled)")
    if pair is not None:
        if not 0 <= pair < len(dataset):
            raise ValueError(f"pair: {pair} is out of range for {len(dataset)} pairs (0 to {len(dataset) - 1})")
        chosen, first = [dataset[pair]], pair
    else:
        chosen, first = list(dataset[: pairs]), 0
    out_dir = _out_dir(out) if out is not None else None
    if pair is not None and out_dir is None:
        raise ValueError("out: give --out DIR for the exported scene")
    runs = evaluate_pairs(chosen, method, pose_check=pose_check, first_index=first)
    ap_counts, matching = _pooled(runs)
    ap = ap_counts.ap()
    preset = dataset.meta.get("preset", "?")
    lines = []
    if pair is not None:
        r = runs[0]
        lines.append(f"planegeom reconstruct: pair {pair} of {data} (preset {preset}), method {method}")
        lines.append(f"pose error: {r.rot_err_deg:.2f}° rotation, {r.trans_err_m:.3f} m translation")
        lines.append(f"scene: {len(r.pred)} planes ({int(r.pred.merged.sum())} merged) from "
                     f"{len(r.pred.planes1)} + {len(r.pred.planes2)} detected planes; GT scene {len(r.gt)} planes; "
                     f"{len(r.matches)} of {r.candidates} matches merged")
    else:
        lines.append(f"planegeom reconstruct: the first {len(runs)} pairs of {data} (preset {preset}), method {method}")
        rot = np.array([r.rot_err_deg for r in runs])
        trans = np.array([r.trans_err_m for r in runs])
        lines.append(f"pose error: median {np.median(rot):.2f}° rotation, {np.median(trans):.3f} m translation")
        lines.append(f"scenes: {ap_counts.detections} planes against {ap_counts.npos} GT planes")
    lines.append(format_ap_table(ap))
    lines.append(_matching_line(matching))
    lines.append(f"time per pair: refine {1e3 * np.median([r.refine_s for r in runs]):.2f} ms, reconstruct and "
                 f"score {1e3 * np.median([r.reconstruct_s for r in runs]):.2f} ms (median)")
    if out_dir is not None:
        written = []
        if pair is not None:
            for name in MESH_FILES + (PNG_FILE,):
                runs[0].pred.save(out_dir / name)
                written.append(str(out_dir / name))
        _write_json(out_dir / "metrics.json", _metrics(runs, ap, matching, data, method))
        written.append(str(out_dir / "metrics.json"))
        lines.append("wrote " + ", ".join(written))
    return "\n".join(lines)
