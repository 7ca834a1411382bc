"""The RGB-D benchmark: the planar path and Open3D's registration side by side on real frame pairs.

For every pair of a dataset folder (``planegeom.rgbd.load_rgbd_pairs``: Redwood / ICL-NUIM or TUM
layouts with a ``pairs.csv``), the planar path builds the problem (``rgbd_problem``: planes of both
frames, colour histograms, the plane-hypothesis initial pose, Sinkhorn matches) and each refiner
refines it. Beside it:

* the same refiners on the same planes and initial pose, with the matches made under the
  ground-truth pose (rows marked "GT-pose matches"): what the refiners reach when matching is right;
* Open3D's FPFH + RANSAC + point-to-plane ICP (``baselines.open3d_fpfh``), the baseline.

Per pair it records the planes found per view, the matches, how many of them the ground-truth pose
confirms, the pose errors (rotation in degrees, translation in metres, as the paper) and the seconds:
for the planar path, both frames' plane extraction, the initial pose, the matching and the refiner
(each frame is extracted once and its time counted in every pair that uses it, as a pair alone would
pay it); for the baseline the whole registration; one untimed warm-up of each runs first. The reconstruction's agreement with the one the
ground-truth pose gives is the mean distance (m) between the view-1 plane points placed in camera 2 by
the estimated and by the ground-truth pose (every 8th mask pixel lifted onto its plane); with
``planegeom.reconstruct`` present, also the plane AP of the estimated scene against the GT-pose scene.
A pair succeeds at rotation <= 10 degrees and translation <= 0.2 m. Pairs whose frames lack depth or
ground truth are listed with the reason. Results go to ``rgbd.json``; the table is printed.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

import planegeom as pg
from planegeom.files import write_text
from planegeom.rgbd import RGBDOptions, load_rgbd_pairs, match_planes, observe_frame, reconstruct_pair, rgbd_problem

__all__ = ["RGBDBenchConfig", "DEFAULT_REFINERS", "run_rgbd_bench", "summarise", "format_rgbd", "run_and_print",
           "rgbd_headline"]

#: The refiners run by default: every core refiner without an upright prior (RGB-D pairs are not upright).
DEFAULT_REFINERS = ("initial", "closed-form", "ransac-3pl", "oneplane-soft", "oneplane-maxscore", "nume-ref-2",
                    "nume-ref-1", "homo-ref")
SUCCESS_DEG, SUCCESS_M = 10.0, 0.2
BASELINE = "open3d-fpfh"


@dataclass(frozen=True)
class RGBDBenchConfig:
    """dataset: a folder (or a folder of folders) with pairs.csv; out: where rgbd.json (and exported
    scenes) go, or None; refiners: names; method: the plane segmenter ("patches" or "ransac");
    baseline: run Open3D's registration too; pairs: at most this many runnable pairs per dataset (None:
    all); export: write the reconstructed scenes (PLY and PNG) of this many pairs per dataset."""

    dataset: str
    out: str | None = None
    refiners: tuple[str, ...] = DEFAULT_REFINERS
    method: str = "patches"
    baseline: bool = True
    pairs: int | None = None
    export: int = 0
    options: RGBDOptions = field(default_factory=RGBDOptions)


def _errors(pose: pg.Pose, gt: pg.Pose) -> tuple[float, float]:
    return float(pg.rotation_error_deg(pose.R, gt.R)), float(pg.translation_error_m(pose.t, gt.t))


def _plane_points(planes: pg.PlaneSet, K: np.ndarray, stride: int = 8) -> np.ndarray:
    """View-1 mask pixels (every ``stride``-th row and column) lifted onto their planes: (P, 3)."""
    pts = []
    Kinv = np.linalg.inv(K)
    for n, d, m in zip(planes.normals, planes.offsets, planes.masks):
        v, u = np.nonzero(m[::stride, ::stride])
        rays = np.stack([u * stride, v * stride, np.ones_like(u)], axis=1) @ Kinv.T
        pts.append(rays * (d / (rays @ n))[:, None])
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def _displacement(points: np.ndarray, pose: pg.Pose, gt: pg.Pose) -> float:
    if not len(points):
        return float("nan")
    return float(np.linalg.norm(pose.apply(points) - gt.apply(points), axis=1).mean())


def _scene_ap(problem, pose, gt_pose):
    """Plane AP (the paper's nine settings) of the scene under ``pose`` against the scene under the GT
    pose, or None without ``planegeom.reconstruct``."""
    try:
        from planegeom.metrics_planes import scene_ap_counts
    except ImportError:
        return None
    est, ref = reconstruct_pair(problem, pose), reconstruct_pair(problem, gt_pose)
    return scene_ap_counts(est, ref)


def _match_quality(matches: np.ndarray, truth: np.ndarray) -> tuple[int, int]:
    """(matches the ground-truth matching also has, ground-truth matches)."""
    t = {tuple(m) for m in truth.tolist()}
    return sum(tuple(m) in t for m in matches.tolist()), len(t)


def _refine_all(names, problem, gt):
    out = {}
    for name in names:
        r = pg.refiners.get(name).refine(problem)
        R_err, t_err = _errors(r.pose, gt)
        out[name] = {"rot_deg": R_err, "trans_m": t_err, "refine_s": r.wall_time_s, "status": r.status, "pose": r.pose}
    return out


def run_rgbd_bench(config: RGBDBenchConfig, *, progress: bool = False) -> dict:
    """Run the benchmark (module docstring); returns the JSON-ready report."""
    import dataclasses

    for name in config.refiners:
        pg.refiners.refiner_class(name)  # unknown names fail before any work
    options = dataclasses.replace(config.options, extraction=dataclasses.replace(config.options.extraction,
                                                                                 method=config.method))
    pairs = load_rgbd_pairs(config.dataset)
    if config.baseline:
        from baselines.open3d_fpfh import fpfh_registration
    observed, records, skipped, counts, ap = {}, [], [], {}, {}
    first = next((p for p in pairs if not p.missing), None)
    if first is not None:  # warm-up, untimed: the first calls pay for imports and library set-up
        observe_frame(first.frame1, options)
        if config.baseline:
            fpfh_registration(first.frame1, first.frame2)
    for p in pairs:
        if p.missing:
            skipped.append({"dataset": p.dataset, "pair": p.name, "reason": p.missing})
            continue
        counts[p.dataset] = counts.get(p.dataset, 0) + 1
        if config.pairs is not None and counts[p.dataset] > config.pairs:
            continue
        if progress:
            print(f"  {p.dataset} {p.name} ...", flush=True)
        for f in (p.frame1, p.frame2):
            if f.name not in observed:
                observed[f.name] = observe_frame(f, options)
        res = rgbd_problem(observed[p.frame1.name], observed[p.frame2.name], options)
        prob, gt = res.problem, p.gt_pose
        gt_matches, _ = match_planes(prob.planes1, prob.planes2, gt, options.matching)
        confirmed, truth = _match_quality(prob.matches, gt_matches)
        front = sum(res.seconds.values())
        rec = {"dataset": p.dataset, "pair": p.name, "planes1": len(prob.planes1), "planes2": len(prob.planes2),
               "matches": prob.num_matches, "matches_confirmed": confirmed, "gt_pose_matches": truth,
               "initial_status": res.initial.status, "stage_s": res.seconds, "methods": {}, "gt_matched": {}}
        points = _plane_points(prob.planes1, prob.K)
        for name, r in _refine_all(config.refiners, prob, gt).items():
            pose = r.pop("pose")
            rec["methods"][name] = dict(r, seconds=front + r["refine_s"], scene_m=_displacement(points, pose, gt))
            if config.export and counts[p.dataset] <= config.export and name == config.refiners[-1]:
                rec["exported"] = _export(config, p, prob, pose)
            counts_ap = _scene_ap(prob, pose, gt) if name in ("initial", "closed-form", "oneplane-soft") else None
            if counts_ap is not None:
                ap[name] = counts_ap if name not in ap else ap[name] + counts_ap
        gt_prob = pg.PairProblem(prob.planes1, prob.planes2, gt_matches, prob.initial, prob.K, image1=prob.image1,
                                 image2=prob.image2)
        for name, r in _refine_all(config.refiners, gt_prob, gt).items():
            r.pop("pose")
            rec["gt_matched"][name] = r
        if config.baseline:
            b = fpfh_registration(p.frame1, p.frame2)
            R_err, t_err = _errors(b.pose, gt)
            rec["baseline"] = {"rot_deg": R_err, "trans_m": t_err, "seconds": b.seconds, "fitness": b.fitness,
                               "scene_m": _displacement(points, b.pose, gt)}
        records.append(rec)
    report = {"config": {"dataset": config.dataset, "refiners": list(config.refiners), "method": config.method,
                         "baseline": config.baseline, "pairs": config.pairs,
                         "options": json.loads(json.dumps(asdict(options)))},
              "success": {"rot_deg": SUCCESS_DEG, "trans_m": SUCCESS_M}, "pairs": records, "skipped": skipped,
              "summary": summarise(records, config.refiners),
              "scene_ap": {k: v.ap() for k, v in ap.items()} if ap else None}
    if config.out:
        os.makedirs(config.out, exist_ok=True)
        write_text(os.path.join(config.out, "rgbd.json"), json.dumps(report, indent=1, default=float), name="out")
    return report


def _export(config: RGBDBenchConfig, pair, problem, pose) -> list[str] | str:
    try:
        scene = reconstruct_pair(problem, pose)
    except ImportError as e:
        return f"not exported: {e}"
    os.makedirs(config.out, exist_ok=True)
    stem = os.path.join(config.out, f"{pair.dataset.replace(os.sep, '_')}_{pair.name}")
    written = []
    for ext in (".ply", ".png"):
        scene.save(stem + ext)
        written.append(stem + ext)
    return written


def _row(name: str, rows: list[dict], seconds_key: str = "seconds") -> dict:
    R = np.array([r["rot_deg"] for r in rows])
    t = np.array([r["trans_m"] for r in rows])
    s = np.array([r.get(seconds_key, np.nan) for r in rows], float)
    ok = (R <= SUCCESS_DEG) & (t <= SUCCESS_M)
    return {"method": name, "pairs": int(len(R)), "success": int(ok.sum()),
            "success_pct": float(100 * ok.mean()) if len(R) else float("nan"),
            "rot_median_deg": float(np.median(R)) if len(R) else float("nan"),
            "trans_median_m": float(np.median(t)) if len(R) else float("nan"),
            "seconds_median": float(np.median(s)) if len(s) else float("nan")}


def summarise(records: list[dict], refiners) -> dict:
    """Per dataset and over all: success (R <= 10 deg, t <= 0.2 m), median errors and seconds per method."""
    out = {}
    for ds in sorted({r["dataset"] for r in records}) + ["all"]:
        rs = [r for r in records if ds in ("all", r["dataset"])]
        rows = [_row(f"planes + {n}", [r["methods"][n] for r in rs]) for n in refiners]
        rows += [_row(f"planes + {n} (GT-pose matches)", [r["gt_matched"][n] for r in rs], "refine_s") for n in refiners]
        if rs and "baseline" in rs[0]:
            rows.append(_row(BASELINE, [r["baseline"] for r in rs]))
        out[ds] = rows
    return out


def format_rgbd(report: dict) -> str:
    """The per-pair table and the summary, as text."""
    best = _best(report)
    lines = [f"RGB-D pairs of {report['config']['dataset']} (planes: {report['config']['method']}); success = "
             f"R <= {SUCCESS_DEG:g} deg and t <= {SUCCESS_M:g} m; best planar refiner: {best}"]
    head = (f"{'dataset':<42} {'pair':<12} {'planes':>7} {'match':>7} | {best + ' R/t':>22} {'s':>6} | "
            f"{'GT-matched R/t':>16} | {BASELINE + ' R/t':>22} {'s':>6} | {'scene m':>7}")
    lines.append(head)
    for r in report["pairs"]:
        m, g = r["methods"][best], r["gt_matched"][best]
        b = r.get("baseline")
        base = f"{b['rot_deg']:>12.2f}/{b['trans_m']:<9.3f} {b['seconds']:>6.2f}" if b else f"{'-':>22} {'-':>6}"
        lines.append(f"{r['dataset']:<42} {r['pair']:<12} {r['planes1']:>3}/{r['planes2']:<3} "
                     f"{r['matches_confirmed']:>3}/{r['matches']:<3} | {m['rot_deg']:>12.2f}/{m['trans_m']:<9.3f} "
                     f"{m['seconds']:>6.2f} | {g['rot_deg']:>7.2f}/{g['trans_m']:<8.3f} | {base} | {m['scene_m']:>7.3f}")
    for s in report["skipped"]:
        lines.append(f"{s['dataset']:<42} {s['pair']:<12} skipped: {s['reason']}")
    for ds, rows in report["summary"].items():
        lines.append(f"summary, {ds}:")
        lines.append(f"  {'method':<44} {'pairs':>5} {'success':>9} {'R med':>7} {'t med':>7} {'s med':>7}")
        for row in rows:
            lines.append(f"  {row['method']:<44} {row['pairs']:>5} {row['success']:>4} ({row['success_pct']:3.0f}%) "
                         f"{row['rot_median_deg']:>7.2f} {row['trans_median_m']:>7.3f} {row['seconds_median']:>7.3f}")
    if report.get("scene_ap"):
        for name, ap in report["scene_ap"].items():
            lines.append(f"  plane AP of the {name} scene against the GT-pose scene: "
                         + ", ".join(f"{k} {v:.1f}" for k, v in ap.items()))
    return "\n".join(lines)


def _best(report: dict) -> str:
    """The refiner (other than "initial", when others ran) with the most successes over all pairs, then
    the lowest median rotation error."""
    rows = [r for r in report["summary"].get("all", []) if r["method"].startswith("planes + ") and "GT-pose" not in r["method"]]
    if len(rows) > 1:
        rows = [r for r in rows if r["method"] != "planes + initial"]
    if not rows:
        return report["config"]["refiners"][0]
    top = max(rows, key=lambda r: (r["success"], -r["rot_median_deg"]))
    return top["method"][len("planes + "):]


def rgbd_headline(report: dict) -> dict[str, str]:
    """The results-record headline: pairs, and success and median seconds of the best planar refiner and the baseline."""
    rows = {r["method"]: r for r in report["summary"].get("all", [])}
    best = _best(report)
    out = {"pairs": str(len(report["pairs"]))}
    for label, key in ((f"planes + {best}", f"planes + {best}"), (BASELINE, BASELINE)):
        r = rows.get(key)
        if r:
            out[label] = (f"{r['success']}/{r['pairs']} within {SUCCESS_DEG:g} deg / {SUCCESS_M:g} m, "
                          f"median {r['rot_median_deg']:.2f} deg / {r['trans_median_m']:.3f} m, {r['seconds_median']:.3f} s")
    return out


def run_and_print(config: RGBDBenchConfig, progress: bool = True) -> dict:
    """Run, print the table and the total time; returns the report."""
    start = time.perf_counter()
    report = run_rgbd_bench(config, progress=progress)
    print(format_rgbd(report))
    print(f"({time.perf_counter() - start:.0f} s)")
    return report
