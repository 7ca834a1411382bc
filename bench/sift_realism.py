"""SIFT matches per matched plane on the real frames of ``shared/data/external/`` beside a synthetic preset.

The texture target of DESIGN.md ("SIFT matches inside matched planes at the rates measured on the
real frames"), measured the same way on both sides with ``planegeom.synth.realism.plane_sift_counts``
(SIFT settings, ratio and mask erosion of ``planegeom.keypoints``; a match is correct within
``SIFT_TOLERANCE_PX`` of the ground-truth plane homography), plus per pair what the pixel refiners
get: planes with a MAGSAC++ homography (Homo-Ref's options), keypoint inliers (Nume-Ref-I's options,
SIFT on the halved image), and whether the whole-image 5-point estimate succeeds (sift-5pt).

Real pairs: ICL-NUIM living room 1 (``clean_micro``: 15 frames with clean depth, the 105 pairs of its
``pairs.csv``, Open3D-estimated poses within 0.07 deg / 2 mm of the ground truth where both exist)
and TUM fr3 long office household (its one frame with depth, 1341847980.72, against the other 8
frames; that frame precedes the motion-capture trajectory, so its pose is extrapolated from the first
10 samples as in the folder's README). Planes come from depth: a seeded RANSAC plane fit
again and again on the points not yet taken, each plane's pixels (within a depth-dependent distance
and with a matching local normal) cleaned morphologically and split into connected components of at
least 0.3 % of the image (the MP3D presets' ``min_area_fraction``), each refitted by least squares.
Planes of the two views correspond when the ground-truth warp of one agrees with the other (normals
within 10 deg, offsets within 10 cm) and the depth-checked projection of its pixels lands on it
(Hungarian assignment on those shared pixels). A view without depth (TUM) gets its masks by
projecting the other view's planes with a depth buffer.

Synthetic pairs: the true planes of a preset with images (``rgb=True``), their true correspondences
and the ground-truth pose. The comparison is also made with the synthetic pairs weighted so that their
relative rotations follow the real pairs' histogram (``ROTATION_BINS_DEG``): match counts fall fast with
the viewpoint change, and the real pairs are narrower than the MP3D-like ones.

Convention: OpenCV camera frames, metres, planes ``n . X = d`` with d > 0, poses ``cam2_from_cam1``;
the real trajectories are camera-to-world, so ``cam2_from_cam1 = inv(T_world_from_2) @ T_world_from_1``.
"""

from __future__ import annotations

import csv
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

__all__ = ["ROTATION_BINS_DEG", "LabelledPair", "planes_from_depth", "match_planes_by_pose", "project_plane_masks",
           "real_pairs", "synthetic_pairs", "refiner_counts", "run_sift_realism", "format_sift_realism",
           "default_data_root", "SiftRealismConfig", "write_json", "REAL_SOURCES"]

#: Relative-rotation bins (degrees) of the comparison and of the rotation weighting.
ROTATION_BINS_DEG = (0.0, 20.0, 45.0, 70.0, 180.0)
_MIN_AREA_FRACTION = 0.003
_STRIDE = 3            # RANSAC runs on every third pixel's point in each direction
_BARREN_ROUNDS = 5     # planes_from_depth stops after this many RANSAC planes in a row without a region
_ICL_K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
#: TUM fr3 intrinsics (TUM's documentation; no distortion).
_TUM_K = np.array([[535.4, 0.0, 320.1], [0.0, 539.2, 247.6], [0.0, 0.0, 1.0]])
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


# Planes from depth ----------------------------------------------------------------------------------

def _camera_points(depth_m: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) camera-frame points of a z-depth image (metres; 0 = none) and (H, W) validity."""
    H, W = depth_m.shape
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    X = np.stack([(u - K[0, 2]) * depth_m / K[0, 0], (v - K[1, 2]) * depth_m / K[1, 1], depth_m], axis=-1)
    return X, depth_m > 0


def _pixel_normals(X: np.ndarray, valid: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (H, W, 3) of an organised point image from central differences ``step`` pixels
    wide, and where they exist (H, W)."""
    dx, dy = np.zeros_like(X), np.zeros_like(X)
    dx[:, step:-step] = X[:, 2 * step:] - X[:, :-2 * step]
    dy[step:-step] = X[2 * step:] - X[:-2 * step]
    ok = np.zeros_like(valid)
    ok[step:-step, step:-step] = (valid[step:-step, 2 * step:] & valid[step:-step, :-2 * step]
                                  & valid[2 * step:, step:-step] & valid[:-2 * step, step:-step])
    n = np.cross(dx, dy)
    length = np.linalg.norm(n, axis=-1)
    ok &= length > 0
    return n / np.maximum(length, 1e-12)[..., None], ok


def _fit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (unit n, d > 0) with n . X = d through points (N, 3)."""
    centroid = points.mean(axis=0)
    n = np.linalg.svd(points - centroid, full_matrices=False)[2][2]
    d = float(n @ centroid)
    return (-n, -d) if d < 0 else (n, d)


def _ransac_plane(points: np.ndarray, threshold: float, rng: np.random.Generator, iterations: int = 1000):
    """The plane (unit n, d) with ``n . X = d`` through three of ``points`` (N, 3) that has the most points
    within ``threshold``, and that count. Hand-written because Open3D's ``segment_plane`` runs its
    iterations on several threads and gives other planes from run to run (14 or 16 on one ICL frame)."""
    best, best_count = (np.array([0.0, 0.0, 1.0]), 0.0), -1
    for start in range(0, iterations, 250):
        triples = points[rng.integers(0, len(points), (min(250, iterations - start), 3))]
        n = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
        length = np.linalg.norm(n, axis=1)
        ok = length > 1e-12
        n = n[ok] / length[ok, None]
        d = np.einsum("bi,bi->b", n, triples[ok, 0])
        counts = np.count_nonzero(np.abs(points @ n.T - d) < threshold, axis=0)
        if counts.size and counts.max() > best_count:
            k = int(np.argmax(counts))
            best, best_count = (n[k], float(d[k])), int(counts[k])
    return best, max(best_count, 0)


def planes_from_depth(depth_m, K, *, ransac_threshold_m: float = 0.03, min_area_fraction: float = _MIN_AREA_FRACTION,
                      max_planes: int = 20, normal_tolerance_deg: float = 30.0, seed: int = 0):
    """Planar regions of a depth image: (normals (P, 3), offsets (P,), masks (P, H, W) bool).

    depth_m: (H, W) z-depth in metres (0 where missing); K: (3, 3) intrinsics. A seeded
    RANSAC (1000 three-point samples, ``ransac_threshold_m``, on every third pixel's point in each
    direction) finds the largest plane among the points not yet taken; its pixels are those within
    ``0.015 + 0.005 z^2`` metres (depth noise grows with z^2) whose local normal is within
    ``normal_tolerance_deg``; a 5 x 5 closing and opening clean them and each connected component of
    at least ``min_area_fraction`` of the image becomes a plane, refitted by least squares. Repeats
    until ``max_planes`` are found, RANSAC's plane has fewer points than such a region, or five
    RANSAC planes in a row gave no region. Planes are ``n . X = d`` with d > 0 in the camera frame
    (n from the camera towards the plane). Deterministic: the same depth and ``seed``, the same planes.
    """
    import cv2

    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or not np.all(np.isfinite(depth)) or np.any(depth < 0):
        raise ValueError(f"depth_m: expected an (H, W) array of finite non-negative depths, got shape {depth.shape}")
    rng = np.random.default_rng(seed)
    H, W = depth.shape
    X, valid = _camera_points(depth, np.asarray(K, dtype=np.float64))
    normals_px, has_normal = _pixel_normals(X, valid, step=4)
    tolerance = 0.015 + 0.005 * depth**2
    cos_tol = np.cos(np.radians(normal_tolerance_deg))
    min_pixels = int(np.ceil(min_area_fraction * H * W))
    kernel = np.ones((5, 5), np.uint8)
    free = valid & has_normal
    normals, offsets, masks = [], [], []
    barren = 0       # rounds in a row whose RANSAC plane gave no region large enough
    while len(masks) < max_planes and barren < _BARREN_ROUNDS:
        sample = X[::_STRIDE, ::_STRIDE][free[::_STRIDE, ::_STRIDE]]
        if len(sample) < min_pixels // _STRIDE**2:
            break
        (n, d), inliers = _ransac_plane(sample, ransac_threshold_m, rng)
        if inliers < min_pixels // _STRIDE**2:
            break
        near = free & (np.abs(X @ n - d) < tolerance) & (np.abs(normals_px @ n) > cos_tol)
        region = cv2.morphologyEx(cv2.morphologyEx(near.astype(np.uint8), cv2.MORPH_CLOSE, kernel), cv2.MORPH_OPEN, kernel)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(region & free.astype(np.uint8), connectivity=4)
        found = [c for c in np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_pixels) if c > 0]
        for c in found[: max_planes - len(masks)]:
            mask = labels == c
            n_c, d_c = _fit(X[mask])
            normals.append(n_c)
            offsets.append(d_c)
            masks.append(mask)
        barren = 0 if found else barren + 1
        free &= ~(near | region.astype(bool))
    if not masks:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, H, W), dtype=bool)
    return np.array(normals), np.array(offsets), np.array(masks)


def _project(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray, shape) -> tuple:
    """Pixels (row, col) of camera-1 points (N, 3) in camera 2, their view-2 depths, and which land in the image."""
    Y = points @ R.T + t
    z = Y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.rint(K[0, 0] * Y[:, 0] / z + K[0, 2])
        row = np.rint(K[1, 1] * Y[:, 1] / z + K[1, 2])
    inside = (z > 1e-6) & (col >= 0) & (col < shape[1]) & (row >= 0) & (row < shape[0])
    return row[inside].astype(np.int64), col[inside].astype(np.int64), z[inside], inside


def match_planes_by_pose(planes1, masks1, depth1, planes2, masks2, depth2, pose: Pose, K, *, angle_deg: float = 10.0,
                         offset_m: float = 0.10, min_shared_pixels: int = 200) -> np.ndarray:
    """True correspondences (K, 2) between the depth planes of two views with the ground-truth pose.

    planes1, planes2: (normals (P, 3), offsets (P,)); masks (P, H, W); depths (H, W) metres. Plane a
    and b may correspond when a warped into view 2 agrees with b (normals within ``angle_deg``,
    offsets within ``offset_m``); their score is the number of a's pixels whose projection into view 2
    is confirmed by view 2's depth (within max(5 cm, 5 %)) and lands in b's mask (every fourth pixel
    counted four times); the Hungarian assignment keeps pairs that share at least
    ``min_shared_pixels``.
    """
    from scipy.optimize import linear_sum_assignment

    (n1, d1), (n2, d2) = planes1, planes2
    if len(n1) == 0 or len(n2) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    R, t = pose.R, pose.t
    X1, _ = _camera_points(depth1, K)
    wn, wd = warp_planes(n1, d1, R, t)
    agree = (np.degrees(np.arccos(np.clip(wn @ n2.T, -1.0, 1.0))) <= angle_deg) & (np.abs(wd[:, None] - d2[None]) <= offset_m)
    score = np.zeros((len(n1), len(n2)))
    for a in np.flatnonzero(agree.any(axis=1)):
        row, col, z, _ = _project(X1[masks1[a]][::4], R, t, K, depth2.shape)
        seen = depth2[row, col]
        confirmed = (seen > 0) & (np.abs(seen - z) < np.maximum(0.05, 0.05 * z))
        for b in np.flatnonzero(agree[a]):
            score[a, b] = 4 * np.count_nonzero(masks2[b][row[confirmed], col[confirmed]])
    rows, cols = linear_sum_assignment(-score)
    keep = score[rows, cols] >= min_shared_pixels
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def project_plane_masks(masks1, depth1, pose: Pose, K, shape) -> np.ndarray:
    """View-2 masks (P, H, W) of view-1 planes for a view without depth: view 1's points projected with a
    depth buffer (the nearest point of each pixel wins), each plane's pixels closed by a 5 x 5 kernel."""
    import cv2

    X1, valid = _camera_points(depth1, K)
    label = np.full(depth1.shape, -1, dtype=np.int64)
    for a, m in enumerate(masks1):
        label[m] = a
    row, col, z, inside = _project(X1[valid], pose.R, pose.t, K, shape)
    lab = label[valid][inside]
    order = np.argsort(-z, kind="stable")              # far first, so the nearest point is written last
    nearest = np.full(shape, -1, dtype=np.int64)
    nearest[row[order], col[order]] = lab[order]
    kernel = np.ones((5, 5), np.uint8)
    out = [cv2.morphologyEx((nearest == a).astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) for a in range(len(masks1))]
    return np.array(out, dtype=bool).reshape((len(masks1),) + tuple(shape))


# The real frames --------------------------------------------------------------------------------------

def _read_log(path: Path) -> list[np.ndarray]:
    """Camera-to-world 4 x 4 poses of a Redwood / Open3D ``.log`` trajectory (a header line, then 4 rows)."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    return [np.array(rows[i + 1: i + 5], dtype=float) for i in range(0, len(rows) - 4, 5)]


def _rgb(path: Path) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"data_root: cannot read the image {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _depth(path: Path, scale: float) -> np.ndarray:
    import cv2

    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise ValueError(f"data_root: cannot read the depth image {path}")
    return depth.astype(np.float64) / scale


def _relative(world_from_1: np.ndarray, world_from_2: np.ndarray) -> Pose:
    T = np.linalg.inv(world_from_2) @ world_from_1
    return Pose(T[:3, :3], T[:3, 3])


def _tum_world_from_camera(times, groundtruth: np.ndarray) -> list[np.ndarray]:
    """Camera-to-world poses at image times from TUM's trajectory (time, t, quaternion x y z w): linear
    position and slerp rotation between samples; before the first sample, position extrapolated along
    a line fitted to the first 10 samples and rotation at the first-to-tenth sample's rate."""
    from scipy.spatial.transform import Rotation, Slerp

    ts, pos, rot = groundtruth[:, 0], groundtruth[:, 1:4], Rotation.from_quat(groundtruth[:, 4:8])
    out = []
    for t in times:
        if t < ts[0]:
            A = np.c_[ts[:10] - ts[0], np.ones(10)]
            slope, start = np.linalg.lstsq(A, pos[:10], rcond=None)[0]
            p = start + slope * (t - ts[0])
            rate = (rot[9] * rot[0].inv()).as_rotvec() / (ts[9] - ts[0])
            R = (Rotation.from_rotvec(rate * (t - ts[0])) * rot[0]).as_matrix()
        else:
            p = np.array([np.interp(t, ts, pos[:, k]) for k in range(3)])
            R = Slerp(ts, rot)([t])[0].as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        out.append(T)
    return out


def _labelled(source, name, image1, image2, planes1, masks1, planes2, masks2, matches, pose, K) -> LabelledPair:
    a, b = matches[:, 0], matches[:, 1]
    problem = PairProblem(PlaneSet(planes1[0][a], planes1[1][a], masks=masks1[a]),
                          PlaneSet(planes2[0][b], planes2[1][b], masks=masks2[b]),
                          np.stack([np.arange(len(a))] * 2, axis=1), pose, K, image1, image2)
    return LabelledPair(problem, pose, source, name)


def _icl_pairs(root: Path, frames_cache: dict) -> list[LabelledPair]:
    folder = root / "icl_nuim_livingroom1_open3d" / "clean_micro"
    poses = _read_log(folder / "trajectory.log")
    with open(folder / "pairs.csv") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))

    def frame(k: int):
        if k not in frames_cache:
            depth = _depth(folder / "depth" / f"{k:05d}.png", 1000.0)
            n, d, m = planes_from_depth(depth, _ICL_K)
            frames_cache[k] = (_rgb(folder / "image" / f"{k:05d}.jpg"), depth, (n, d), m)
        return frames_cache[k]

    out = []
    for r in rows:
        a, b = int(r["frame_a"]), int(r["frame_b"])
        (im1, dep1, pl1, m1), (im2, dep2, pl2, m2) = frame(a), frame(b)
        pose = _relative(poses[a], poses[b])
        matches = match_planes_by_pose(pl1, m1, dep1, pl2, m2, dep2, pose, _ICL_K)
        out.append(_labelled("icl-nuim", f"{a}-{b}", im1, im2, pl1, m1, pl2, m2, matches, pose, _ICL_K))
    return out


def _tum_pairs(root: Path) -> list[LabelledPair]:
    folder = root / "tum_fr3_long_office_household"
    names = sorted(p.stem for p in (folder / "rgb").glob("*.png"))
    if _TUM_DEPTH_FRAME not in names:
        raise ValueError(f"data_root: {folder} lacks the frame {_TUM_DEPTH_FRAME} that has depth")
    world = dict(zip(names, _tum_world_from_camera([float(n) for n in names], np.loadtxt(folder / "groundtruth.txt"))))
    depth = _depth(folder / "depth" / f"{_TUM_DEPTH_FRAME}.png", 5000.0)
    image1 = _rgb(folder / "rgb" / f"{_TUM_DEPTH_FRAME}.png")
    n1, d1, m1 = planes_from_depth(depth, _TUM_K)
    out = []
    for name in names:
        if name == _TUM_DEPTH_FRAME:
            continue
        pose = _relative(world[_TUM_DEPTH_FRAME], world[name])
        m2 = project_plane_masks(m1, depth, pose, _TUM_K, depth.shape)
        n2, d2 = warp_planes(n1, d1, pose.R, pose.t)
        seen = np.flatnonzero((m2.reshape(len(m2), -1).sum(axis=1) >= _MIN_AREA_FRACTION * depth.size) & (d2 > 0))
        matches = np.stack([seen, seen], axis=1)
        out.append(_labelled("tum-fr3", f"{_TUM_DEPTH_FRAME[-9:]}-{name[-9:]}", image1, _rgb(folder / "rgb" / f"{name}.png"),
                             (n1, d1), m1, (n2, d2), m2, matches, pose, _TUM_K))
    return out


#: The real sources, in the order ``real_pairs`` gives them.
REAL_SOURCES = ("icl-nuim", "tum-fr3")


def real_pairs(data_root: Path | str | None = None, sources=REAL_SOURCES) -> list[LabelledPair]:
    """The labelled real pairs of ``sources`` (of ``REAL_SOURCES``: ICL-NUIM's 105, TUM's 8) under
    ``data_root`` (default ``default_data_root()``); ValueError naming data_root when it lacks them."""
    root = Path(data_root) if data_root is not None else default_data_root()
    sources = tuple(sources)
    if not sources or any(s not in REAL_SOURCES for s in sources):
        raise ValueError(f"sources: expected some of {REAL_SOURCES}, got {sources!r}")
    needs = {"icl-nuim": "icl_nuim_livingroom1_open3d/clean_micro/pairs.csv",
             "tum-fr3": "tum_fr3_long_office_household/groundtruth.txt"}
    for source in sources:
        if not (root / needs[source]).is_file():
            raise ValueError(f"data_root: {root} has no {needs[source]} (set PLANEGEOM_SHARED or pass --data-root)")
    return ((_icl_pairs(root, {}) if "icl-nuim" in sources else [])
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


def write_json(report: dict, path) -> None:
    """Write the report to ``path`` atomically (a temporary file beside it, then a rename)."""
    import json
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(report, f, indent=1)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)      # mkstemp makes it private; the report is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
