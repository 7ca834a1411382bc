"""SIFT matches per matched plane on the real frames of ``shared/data/external/`` beside a synthetic preset.

The texture target of DESIGN.md ("SIFT matches inside matched planes at the rates measured on the
real frames"), measured the same way on both sides with ``planegeom.synth.realism.plane_sift_counts``
(SIFT settings, ratio and mask erosion of ``planegeom.keypoints``; a match is correct within
``SIFT_TOLERANCE_PX`` of the ground-truth plane homography), plus per pair what the pixel refiners
get: planes with a MAGSAC++ homography (Homo-Ref's options), keypoint inliers (Nume-Ref-I's options,
SIFT on the halved image), and whether the whole-image 5-point estimate succeeds (sift-5pt).

Real pairs: ICL-NUIM living room 1 (``clean_micro``: 15 frames with clean depth, the 105 pairs of its
``pairs.csv``, read by ``planegeom.rgbd.load_rgbd_pairs``; Open3D-estimated poses within 0.07 deg /
2 mm of the ground truth where both exist) and TUM fr3 long office household (its one frame with
depth, 1341847980.72, against the other 8 frames; that frame precedes the motion-capture
trajectory, so its pose is extrapolated from the first 10 samples as in the folder's README). Planes
and masks come from depth by ``planegeom.rgbd.extract_planes`` (its defaults). Planes of the two
views correspond when the ground-truth warp of one agrees with the other (normals within 10 deg,
offsets within 10 cm) and the depth-checked projection of its pixels lands on it (Hungarian
assignment on those shared pixels). A view without depth (TUM) gets its masks by projecting the
other view's planes with a depth buffer.

Synthetic pairs: the true planes of a preset with images (``rgb=True``), their true correspondences
and the ground-truth pose. The comparison is also made with the synthetic pairs weighted so that their
relative rotations follow the real pairs' histogram (``ROTATION_BINS_DEG``): match counts fall fast with
the viewpoint change, and the real pairs are narrower than the MP3D-like ones.

Convention: OpenCV camera frames, metres, planes ``n . X = d`` with d > 0, poses ``cam2_from_cam1``;
the real trajectories are camera-to-world, so ``cam2_from_cam1 = inv(world_from_cam2) world_from_cam1``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planegeom import PairProblem, PlaneSet, Pose
from planegeom.keypoints import FeatureCache, image_matches, plane_matches, sift_features
from planegeom.planes import warp_planes
from planegeom.refiners.image import HomoRefOptions, NumeRef1RefinerOptions
from planegeom.rotations import rotation_angle_deg

__all__ = ["ROTATION_BINS_DEG", "REAL_SOURCES", "LabelledPair", "match_planes_by_pose", "project_plane_masks",
           "real_pairs", "synthetic_pairs", "refiner_counts", "SiftRealismConfig", "run_sift_realism",
           "format_sift_realism", "sift_realism_headline", "default_data_root"]

#: Relative-rotation bins (degrees) of the comparison and of the rotation weighting.
ROTATION_BINS_DEG = (0.0, 20.0, 45.0, 70.0, 180.0)
#: The real sources, in the order ``real_pairs`` gives them.
REAL_SOURCES = ("icl-nuim", "tum-fr3")
_ICL_FOLDER = "icl_nuim_livingroom1_open3d/clean_micro"
_TUM_FOLDER = "tum_fr3_long_office_household"
_TUM_DEPTH_FRAME = "1341847980.722988"


@dataclass(frozen=True, eq=False)
class LabelledPair:
    """One view pair with its ground truth: ``problem`` (images, true planes with full-resolution
    masks, true correspondences as ``matches``; its initial pose is the ground truth), ``pose``
    (``cam2_from_cam1``), ``source`` (data set) and ``name`` (frames or pair index)."""

    problem: PairProblem
    pose: Pose
    source: str
    name: str

    @property
    def rotation_deg(self) -> float:
        return float(rotation_angle_deg(self.pose.R))

    @property
    def translation_m(self) -> float:
        return float(np.linalg.norm(self.pose.t))


def default_data_root() -> Path:
    """``$PLANEGEOM_SHARED/data/external``, else ``../shared/data/external`` beside the repository."""
    shared = os.environ.get("PLANEGEOM_SHARED")
    base = Path(shared) if shared else Path(__file__).resolve().parents[1].parent / "shared"
    return base / "data" / "external"


# Ground-truth plane correspondences -------------------------------------------------------------------

def _project(points: np.ndarray, pose: Pose, K: np.ndarray, shape) -> tuple:
    """Pixels (row, col) of camera-1 points (N, 3) in camera 2, their view-2 depths, and which land in the image."""
    Y = points @ pose.R.T + pose.t
    z = Y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.rint(K[0, 0] * Y[:, 0] / z + K[0, 1] * Y[:, 1] / z + K[0, 2])
        row = np.rint(K[1, 1] * Y[:, 1] / z + K[1, 2])
    inside = (z > 1e-6) & (col >= 0) & (col < shape[1]) & (row >= 0) & (row < shape[0])
    return row[inside].astype(np.int64), col[inside].astype(np.int64), z[inside], inside


def match_planes_by_pose(planes1: PlaneSet, depth1, planes2: PlaneSet, depth2, pose: Pose, K, *,
                         angle_deg: float = 10.0, offset_m: float = 0.10, min_shared_pixels: int = 200) -> np.ndarray:
    """True correspondences (K, 2) between the depth planes of two views with the ground-truth pose.

    planes1, planes2: ``PlaneSet``s with (P, H, W) masks; depths (H, W) metres (0 = none); pose:
    ``cam2_from_cam1``; K (3, 3) of both. Plane a and b may correspond when a warped into view 2
    agrees with b (normals within ``angle_deg``, offsets within ``offset_m``); their score is the
    number of a's pixels whose projection into view 2 is confirmed by view 2's depth (within
    max(5 cm, 5 %)) and lands in b's mask (every fourth pixel counted four times); the Hungarian
    assignment keeps pairs that share at least ``min_shared_pixels``.
    """
    from scipy.optimize import linear_sum_assignment

    from planegeom.rgbd import lift_depth

    if len(planes1) == 0 or len(planes2) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    n2, d2 = planes2.normals, planes2.offsets
    X1, _ = lift_depth(depth1, K)
    wn, wd = warp_planes(planes1.normals, planes1.offsets, pose.R, pose.t)
    agree = (np.degrees(np.arccos(np.clip(wn @ n2.T, -1.0, 1.0))) <= angle_deg) & (np.abs(wd[:, None] - d2[None]) <= offset_m)
    score = np.zeros((len(planes1), len(planes2)))
    for a in np.flatnonzero(agree.any(axis=1)):
        row, col, z, _ = _project(X1[planes1.masks[a]][::4], pose, K, depth2.shape)
        seen = depth2[row, col]
        confirmed = (seen > 0) & (np.abs(seen - z) < np.maximum(0.05, 0.05 * z))
        for b in np.flatnonzero(agree[a]):
            score[a, b] = 4 * np.count_nonzero(planes2.masks[b][row[confirmed], col[confirmed]])
    rows, cols = linear_sum_assignment(-score)
    keep = score[rows, cols] >= min_shared_pixels
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def project_plane_masks(masks1, depth1, pose: Pose, K, shape) -> np.ndarray:
    """View-2 masks (P, H, W) of view-1 planes for a view without depth: view 1's points projected with a
    depth buffer (the nearest point of each pixel wins), each plane's pixels closed by a 5 x 5 kernel."""
    import cv2

    from planegeom.rgbd import lift_depth

    X1, valid = lift_depth(depth1, K)
    label = np.full(depth1.shape, -1, dtype=np.int64)
    for a, m in enumerate(masks1):
        label[m] = a
    row, col, z, inside = _project(X1[valid], pose, K, shape)
    lab = label[valid][inside]
    order = np.argsort(-z, kind="stable")              # far first, so the nearest point is written last
    nearest = np.full(shape, -1, dtype=np.int64)
    nearest[row[order], col[order]] = lab[order]
    kernel = np.ones((5, 5), np.uint8)
    out = [cv2.morphologyEx((nearest == a).astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) for a in range(len(masks1))]
    return np.array(out, dtype=bool).reshape((len(masks1),) + tuple(shape))


# The real frames --------------------------------------------------------------------------------------

def _tum_world_from_camera(t: float, times: np.ndarray, positions: np.ndarray, quats_xyzw: np.ndarray) -> Pose:
    """Camera-to-world pose at an image time from TUM's trajectory: linear position and slerp rotation
    between samples; before the first sample, position extrapolated along a line fitted to the first 10
    samples and rotation at the first-to-tenth sample's rate (the README's check of frame 1341847980.72)."""
    from scipy.spatial.transform import Rotation, Slerp

    rot = Rotation.from_quat(quats_xyzw)
    if t >= times[0]:
        p = np.array([np.interp(t, times, positions[:, k]) for k in range(3)])
        return Pose(Slerp(times, rot)([t]).as_matrix()[0], p)
    A = np.c_[times[:10] - times[0], np.ones(10)]
    slope, start = np.linalg.lstsq(A, positions[:10], rcond=None)[0]
    rate = (rot[9] * rot[0].inv()).as_rotvec() / (times[9] - times[0])
    return Pose((Rotation.from_rotvec(rate * (t - times[0])) * rot[0]).as_matrix(), start + slope * (t - times[0]))


def _labelled(source: str, name: str, image1, image2, planes1: PlaneSet, planes2: PlaneSet, matches, pose, K) -> LabelledPair:
    a, b = matches[:, 0], matches[:, 1]
    problem = PairProblem(planes1.take(a), planes2.take(b), np.stack([np.arange(len(a))] * 2, axis=1), pose, K,
                          image1, image2)
    return LabelledPair(problem, pose, source, name)


def _icl_pairs(root: Path) -> list[LabelledPair]:
    from planegeom.rgbd import extract_planes, load_rgbd_pairs

    planes: dict[str, PlaneSet] = {}
    out = []
    for pair in load_rgbd_pairs(root / _ICL_FOLDER, REAL_SOURCES[0]):
        if pair.missing:
            raise ValueError(f"data_root: the ICL-NUIM pair {pair.name} cannot be read: {pair.missing}")
        f1, f2 = pair.frame1, pair.frame2
        for f in (f1, f2):
            if f.name not in planes:
                planes[f.name] = extract_planes(f).planes
        p1, p2 = planes[f1.name], planes[f2.name]
        matches = match_planes_by_pose(p1, f1.depth, p2, f2.depth, pair.gt_pose, f1.K)
        out.append(_labelled(REAL_SOURCES[0], pair.name, f1.image, f2.image, p1, p2, matches, pair.gt_pose, f1.K))
    return out


def _tum_pairs(root: Path) -> list[LabelledPair]:
    from planegeom.rgbd import PlaneExtractionOptions, extract_planes, read_colour, read_frame, read_tum_trajectory
    from planegeom.rgbd.datasets import TUM_DEPTH_SCALE, TUM_FR3_K

    min_area = PlaneExtractionOptions().min_area_fraction    # a projected plane as large as an extracted one
    folder = root / _TUM_FOLDER
    names = sorted(p.stem for p in (folder / "rgb").glob("*.png"))
    if _TUM_DEPTH_FRAME not in names:
        raise ValueError(f"data_root: {folder} lacks the frame {_TUM_DEPTH_FRAME} that has depth")
    trajectory = read_tum_trajectory(folder / "groundtruth.txt")
    frame = read_frame(folder / "depth" / f"{_TUM_DEPTH_FRAME}.png", folder / "rgb" / f"{_TUM_DEPTH_FRAME}.png",
                       TUM_FR3_K, TUM_DEPTH_SCALE, f"{REAL_SOURCES[1]}/{_TUM_DEPTH_FRAME}")
    planes1 = extract_planes(frame).planes
    world1 = _tum_world_from_camera(float(_TUM_DEPTH_FRAME), *trajectory)
    out = []
    for name in names:
        if name == _TUM_DEPTH_FRAME:
            continue
        pose = _tum_world_from_camera(float(name), *trajectory).inverse().compose(world1)
        masks2 = project_plane_masks(planes1.masks, frame.depth, pose, frame.K, frame.depth.shape)
        n2, d2 = warp_planes(planes1.normals, planes1.offsets, pose.R, pose.t)
        seen = np.flatnonzero((masks2.reshape(len(masks2), -1).sum(axis=1) >= min_area * frame.depth.size) & (d2 > 0))
        planes2 = PlaneSet(n2[seen], d2[seen], masks=masks2[seen])
        out.append(_labelled(REAL_SOURCES[1], f"{_TUM_DEPTH_FRAME[-9:]}-{name[-9:]}", frame.image,
                             read_colour(folder / "rgb" / f"{name}.png"), planes1.take(seen), planes2,
                             np.stack([np.arange(len(seen))] * 2, axis=1), pose, frame.K))
    return out


def real_pairs(data_root: Path | str | None = None, sources=REAL_SOURCES) -> list[LabelledPair]:
    """The labelled real pairs of ``sources`` (of ``REAL_SOURCES``: ICL-NUIM's 105, TUM's 8) under
    ``data_root`` (default ``default_data_root()``); ValueError naming data_root when it lacks them."""
    root = Path(data_root) if data_root is not None else default_data_root()
    sources = tuple(sources)
    if not sources or any(s not in REAL_SOURCES for s in sources):
        raise ValueError(f"sources: expected some of {REAL_SOURCES}, got {sources!r}")
    needs = {"icl-nuim": f"{_ICL_FOLDER}/pairs.csv", "tum-fr3": f"{_TUM_FOLDER}/groundtruth.txt"}
    for source in sources:
        if not (root / needs[source]).is_file():
            raise ValueError(f"data_root: {root} has no {needs[source]} (set PLANEGEOM_SHARED or pass --data-root)")
    return ((_icl_pairs(root) if "icl-nuim" in sources else [])
            + (_tum_pairs(root) if "tum-fr3" in sources else []))


def synthetic_pairs(preset, n: int, seed: int, *, workers: int = 1) -> list[LabelledPair]:
    """``n`` pairs of a preset (a ``SyntheticPreset`` or a name) rendered with images, each in its own
    room (training presets share a room between consecutive pairs; here every pair should show other
    textures): the true planes of both views with their masks, their true correspondences and the
    ground-truth pose."""
    from planegeom.synth import generate, get_preset

    preset = get_preset(preset) if isinstance(preset, str) else preset
    items = generate(dataclasses.replace(preset, rgb=True, pairs_per_room=1), n, seed, workers=workers)
    return [LabelledPair(PairProblem(it.gt.planes1, it.gt.planes2, it.gt.gt_matches, it.gt.pose, it.problem.K,
                                     it.problem.image1, it.problem.image2), it.gt.pose, preset.name, str(k))
            for k, it in enumerate(items)]


# Counting -------------------------------------------------------------------------------------------

def refiner_counts(problem: PairProblem, cache: FeatureCache | None = None) -> dict:
    """What the pixel refiners get from one pair with its true correspondences: ``homography_planes``
    (correspondences with a MAGSAC++ homography under Homo-Ref's options; 0 means status
    "no-homography"), ``nume_inliers`` (keypoint inliers under Nume-Ref-I's options; 0 means
    "no-keypoints"), ``image_matches`` and ``essential_inliers`` (sift-5pt's whole-image ratio matches and
    the inliers of its 5-point estimate; 0 means "failed"), and ``image_keypoints`` (SIFT keypoints per
    whole image, the mean of the two)."""
    from baselines.sift_5pt import Sift5ptOptions, essential_pose

    homo = plane_matches(problem, HomoRefOptions().keypoints, cache)
    nume = plane_matches(problem, NumeRef1RefinerOptions().keypoints, cache)
    five = Sift5ptOptions()
    p1, p2 = image_matches(problem.image1, problem.image2, five.sift, five.ratio, cache)
    estimate = essential_pose(p1, p2, problem.K, five)
    keypoints = [len(sift_features(im, five.sift, cache)) for im in (problem.image1, problem.image2)]
    return {"homography_planes": sum(m.homography is not None for m in homo),
            "nume_inliers": int(sum(m.num_inliers for m in nume)),
            "image_matches": int(len(p1)), "essential_inliers": 0 if estimate is None else int(estimate[2].sum()),
            "image_keypoints": float(np.mean(keypoints))}


def _bin(rotation_deg: float) -> int:
    return int(np.clip(np.searchsorted(ROTATION_BINS_DEG, rotation_deg, side="right") - 1, 0, len(ROTATION_BINS_DEG) - 2))


def _bin_label(k: int) -> str:
    return f"{ROTATION_BINS_DEG[k]:g}-{ROTATION_BINS_DEG[k + 1]:g} deg"


def _rotation_weights(rotations, reference) -> np.ndarray:
    """Pair weights that give ``rotations`` the bin shares of ``reference`` (0 in bins the reference lacks)."""
    bins = np.array([_bin(r) for r in rotations])
    ref = np.bincount([_bin(r) for r in reference], minlength=len(ROTATION_BINS_DEG) - 1) / max(len(reference), 1)
    own = np.bincount(bins, minlength=len(ROTATION_BINS_DEG) - 1)
    return np.where(own[bins] > 0, ref[bins] / np.maximum(own[bins], 1), 0.0) * len(rotations)


def _measure(pairs: list[LabelledPair], tolerance_px: float, progress: bool):
    from tqdm import tqdm

    from planegeom.synth.realism import plane_sift_counts

    cache = FeatureCache(max_images=8)
    records, counts = [], []
    for p in tqdm(pairs, desc="count SIFT matches", unit="pair", disable=not progress, leave=False):
        c = plane_sift_counts(p.problem, p.pose, tolerance_px=tolerance_px, cache=cache)
        counts.append(c)
        records.append({"source": p.source, "name": p.name, "rotation_deg": round(p.rotation_deg, 3),
                        "translation_m": round(p.translation_m, 4), "planes": len(c),
                        "correct": c.correct.tolist(), "putative": c.putative.tolist(),
                        "keypoints1": c.keypoints1.tolist(), "keypoints2": c.keypoints2.tolist(),
                        **refiner_counts(p.problem, cache)})
    return records, counts


def _weighted_median(values, weights) -> float:
    return float(np.quantile(np.asarray(values, float), 0.5, weights=weights, method="inverted_cdf"))


def _summaries(records, counts, weights=None) -> dict:
    """Summary over all pairs and per rotation bin, with the refiners' success shares."""
    from planegeom.synth.realism import sift_count_summary

    w = np.ones(len(records)) if weights is None else np.asarray(weights, float)

    def block(idx):
        idx = [i for i in idx if w[i] > 0]
        if not idx:
            return None
        ww = w[idx]
        share = lambda key: 100.0 * float(np.sum(ww * np.array([records[i][key] > 0 for i in idx])) / ww.sum())
        s = sift_count_summary([counts[i] for i in idx], ww)
        return {**dataclasses.asdict(s), "homo_ref_ok_pct": share("homography_planes"),
                "nume_ref_1_keypoints_pct": share("nume_inliers"), "sift_5pt_ok_pct": share("essential_inliers"),
                **{f"{key}_median": _weighted_median([records[i][key] for i in idx], ww)
                   for key in ("rotation_deg", "translation_m", "image_keypoints")}}

    bins = [_bin(r["rotation_deg"]) for r in records]
    out = {"all": block(range(len(records)))}
    for k in range(len(ROTATION_BINS_DEG) - 1):
        out[_bin_label(k)] = block([i for i, b in enumerate(bins) if b == k])
    return out


@dataclass(frozen=True)
class SiftRealismConfig:
    """What ``run_sift_realism`` measures: the real pairs of ``sources`` under ``data_root`` (None: the
    default) and ``pairs`` pairs of ``preset`` (a name or a ``SyntheticPreset``) from ``seed`` (``pairs``
    = 0: the real pairs only); ``tolerance_px`` None: ``SIFT_TOLERANCE_PX``; ``workers``: processes
    generating the synthetic set; ``textured_share`` (None: the preset's) replaces the rooms' share of
    textured surfaces, the texture knob this report calibrates (the rooms' geometry does not depend on
    it). The default preset is a training one, mp3d-train (one pair per
    room: 100 pairs see 100 rooms): texture knobs are calibrated on it, never on the test sets."""

    preset: object = "mp3d-train"
    pairs: int = 100
    seed: int = 1
    data_root: str | None = None
    sources: tuple[str, ...] = REAL_SOURCES
    tolerance_px: float | None = None
    textured_share: float | None = None
    workers: int = 1

    def __post_init__(self):
        from planegeom import validate

        validate.integer(self.pairs, "pairs", minimum=0)
        validate.integer(self.seed, "seed", minimum=0)
        validate.integer(self.workers, "workers", minimum=1)
        if self.tolerance_px is not None:
            validate.finite_scalar(self.tolerance_px, "tolerance_px", positive_only=True)
        if self.pairs:
            _preset(self)      # an unknown preset or a textured_share outside [0, 1] fails before any work


def _preset(config: SiftRealismConfig):
    from planegeom.synth import get_preset

    preset = get_preset(config.preset) if isinstance(config.preset, str) else config.preset
    if config.textured_share is None:
        return preset
    return dataclasses.replace(preset, room=dataclasses.replace(preset.room, textured_share=config.textured_share))


def _textured_share(config: SiftRealismConfig) -> float:
    return float(_preset(config).room.textured_share)


def run_sift_realism(config: SiftRealismConfig = SiftRealismConfig(), *, progress: bool = False) -> dict:
    """The report (JSON-serialisable): per-pair records and summaries of the real and synthetic pairs."""
    from planegeom.synth.realism import SIFT_TOLERANCE_PX, sift_count_distance

    tol = SIFT_TOLERANCE_PX if config.tolerance_px is None else config.tolerance_px
    start = time.perf_counter()
    real = real_pairs(config.data_root, config.sources)
    real_records, real_counts = _measure(real, tol, progress)
    real_seconds = time.perf_counter() - start
    preset_name = config.preset if isinstance(config.preset, str) else config.preset.name
    report = {"tolerance_px": tol, "rotation_bins_deg": list(ROTATION_BINS_DEG),
              "real": {"seconds": real_seconds, "pairs": real_records,
                       "summary": _summaries(real_records, real_counts),
                       "by_source": {s: _summaries([r for r in real_records if r["source"] == s],
                                                   [c for r, c in zip(real_records, real_counts) if r["source"] == s])["all"]
                                     for s in sorted({r["source"] for r in real_records})}}}
    if config.pairs:
        start = time.perf_counter()
        synth = synthetic_pairs(_preset(config), config.pairs, config.seed, workers=config.workers)
        generated = time.perf_counter() - start
        records, counts = _measure(synth, tol, progress)
        weights = _rotation_weights([r["rotation_deg"] for r in records], [r["rotation_deg"] for r in real_records])
        report["synthetic"] = {"preset": preset_name, "seed": config.seed, "textured_share": _textured_share(config),
                               "generation_seconds": generated, "seconds_per_pair": generated / config.pairs,
                               "pairs": records, "summary": _summaries(records, counts),
                               "rotation_matched": _summaries(records, counts, weights)["all"],
                               "distance_to_real": sift_count_distance(counts, real_counts),
                               "rotation_matched_distance_to_real": sift_count_distance(counts, real_counts, weights)}
    return report


_COLUMNS = ("pairs", "planes", "rot", "q25", "q50", "q75", "q90", "mean", "zero%", ">=12%", "pair q50", "pairs>=12%",
            "homo-ref ok%", "nume-ref-1 kp%", "sift-5pt ok%", "kp/image")


def _row(label: str, s: dict | None) -> list[str]:
    if s is None:
        return [label] + ["-"] * len(_COLUMNS)
    q = s["plane_quantiles"]
    return [label, f"{s['pairs']}", f"{s['planes']}", f"{s['rotation_deg_median']:.0f}", *(f"{v:g}" for v in q),
            f"{s['plane_mean']:.1f}", f"{s['zero_pct']:.0f}", f"{s['enough_pct']:.0f}", f"{s['pair_quantiles'][1]:g}",
            f"{s['pairs_enough_pct']:.0f}", f"{s['homo_ref_ok_pct']:.0f}", f"{s['nume_ref_1_keypoints_pct']:.0f}",
            f"{s['sift_5pt_ok_pct']:.0f}", f"{s['image_keypoints_median']:.0f}"]


def format_sift_realism(report: dict) -> str:
    """The report as a table: correct SIFT matches per matched plane (quantiles, mean, shares) and the
    refiners' shares of pairs that get keypoints, real beside synthetic, overall and per rotation bin."""
    rows = []
    real = report["real"]
    for source, s in real["by_source"].items():
        rows.append(_row(f"real {source}", s))
    for key, s in real["summary"].items():
        rows.append(_row(f"real, {key}", s))
    synth = report.get("synthetic")
    if synth:
        name = f"{synth['preset']} (seed {synth['seed']})"
        for key, s in synth["summary"].items():
            rows.append(_row(f"{name}, {key}", s))
        rows.append(_row(f"{name}, rotations as the real pairs", synth["rotation_matched"]))
        name += f", textured_share {synth['textured_share']:g}"
    header = ["set"] + list(_COLUMNS)
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
    out = [f"Correct SIFT matches per matched plane (within {report['tolerance_px']:g} px of the ground-truth plane "
           "homography; q = per-plane quantiles; rot = median relative rotation, deg), and the shares of pairs on "
           "which each pixel refiner gets keypoints", line(header), line(["-" * w for w in widths])]
    out += [line(r) for r in rows]
    if synth:
        out.append(f"{name}: Kolmogorov-Smirnov distance of the per-plane counts to the real ones "
                   f"{synth['distance_to_real']:.3f}, {synth['rotation_matched_distance_to_real']:.3f} with the real "
                   f"pairs' rotations; {synth['seconds_per_pair']:.2f} s per pair with images (generation)")
    return "\n".join(out)


def sift_realism_headline(report: dict) -> dict[str, str]:
    """The results-record headline: the per-plane quantiles and zero share, real and synthetic."""
    def line(s: dict) -> str:
        q = s["plane_quantiles"]
        return (f"{s['pairs']} pairs, {s['planes']} planes: q50 / q75 / q90 {q[1]:g} / {q[2]:g} / {q[3]:g}, "
                f"zero {s['zero_pct']:.0f} %, >= 12 {s['enough_pct']:.0f} %")

    out = {"real": line(report["real"]["summary"]["all"])}
    synth = report.get("synthetic")
    if synth:
        out[f"{synth['preset']}, rotations as the real pairs"] = (
            line(synth["rotation_matched"]) + f", KS distance {synth['rotation_matched_distance_to_real']:.3f}")
    return out
