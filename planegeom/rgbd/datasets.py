"""Pairs of RGB-D frames with ground-truth poses from common dataset layouts.

Two layouts, as the real frames in the project's shared folder (``shared/data/external``) hold them:

* Redwood / ICL-NUIM as Open3D ships them: ``depth/*.png`` (millimetres), ``image/*.jpg`` or
  ``color/*.jpg``, ``trajectory.log`` (per frame a line ``i i i+1`` then its 4 x 4 camera-to-world
  matrix), ``pairs.csv`` with columns ``frame_a,frame_b,...``; intrinsics from a
  ``camera_primesense.json`` (Open3D's PinholeCameraIntrinsic, column-major) in the folder or its parent;
* TUM RGB-D: ``rgb/<t>.png``, ``depth/<t>.png`` (scale 5000), ``groundtruth.txt`` (``t tx ty tz qx qy qz qw``,
  camera-to-world, Hamilton quaternion), ``pairs.csv`` with ``image_a,image_b,...``; the fr3 intrinsics
  (fx 535.4, fy 539.2, cx 320.1, cy 247.6). A pose at an image time interpolates the two nearest
  samples (linear position, spherical rotation).

``load_rgbd_pairs(folder)`` returns ``RGBDPair``s; a pair whose frames lack depth or ground truth keeps
the reason in ``missing`` instead of its frames, so benchmarks can list what they could not run.

Convention: OpenCV camera frames, metres; ``gt_pose`` is ``cam2_from_cam1`` =
``inv(world_from_cam2) @ world_from_cam1``.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass

import numpy as np

from ..pose import Pose
from .frames import RGBDFrame, read_frame

__all__ = ["RGBDPair", "load_rgbd_pairs", "read_trajectory_log", "read_tum_trajectory", "TUM_FR3_K", "read_open3d_intrinsics"]

#: TUM RGB-D fr3 colour camera intrinsics (the dataset's documentation; no distortion).
TUM_FR3_K = np.array([[535.4, 0.0, 320.1], [0.0, 539.2, 247.6], [0.0, 0.0, 1.0]])
TUM_DEPTH_SCALE = 5000.0
REDWOOD_DEPTH_SCALE = 1000.0


@dataclass(frozen=True, eq=False)
class RGBDPair:
    """frame1, frame2: the two ``RGBDFrame``s (None when ``missing``); gt_pose: ``cam2_from_cam1`` or None;
    dataset, name: labels; missing: why the pair cannot be run (no depth, no ground truth), or ""."""

    frame1: RGBDFrame | None
    frame2: RGBDFrame | None
    gt_pose: Pose | None
    dataset: str
    name: str
    missing: str = ""


def read_trajectory_log(path) -> dict[int, Pose]:
    """Frame index -> ``world_from_cam`` of a Redwood / Open3D ``.log`` trajectory."""
    lines = [ln.split() for ln in open(path, encoding="utf-8") if ln.strip()]
    if len(lines) % 5:
        raise ValueError(f"path: {os.fspath(path)!r}: expected blocks of 5 lines (a header and 4 matrix rows)")
    out = {}
    for b in range(0, len(lines), 5):
        try:
            index = int(lines[b][0])
            T = np.array([[float(v) for v in row] for row in lines[b + 1:b + 5]])
        except ValueError:
            raise ValueError(f"path: {os.fspath(path)!r}: block at line {b + 1} is not a frame header and a 4 x 4 matrix") from None
        out[index] = Pose.from_matrix(T)
    return out


def read_tum_trajectory(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (N,), positions (N, 3), quaternions (N, 4) in (x, y, z, w) order) of a TUM ``groundtruth.txt``."""
    rows = [ln.split() for ln in open(path, encoding="utf-8") if ln.strip() and not ln.startswith("#")]
    a = np.array(rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 8:
        raise ValueError(f"path: {os.fspath(path)!r}: expected rows 'timestamp tx ty tz qx qy qz qw'")
    order = np.argsort(a[:, 0], kind="stable")
    return a[order, 0], a[order, 1:4], a[order, 4:8]


def _tum_pose(times, positions, quats_xyzw, t: float) -> Pose | None:
    from scipy.spatial.transform import Rotation, Slerp

    if not times[0] <= t <= times[-1]:
        return None
    k = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
    t0, t1 = times[k - 1], times[k]
    s = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    R = Slerp([t0, t1], Rotation.from_quat(quats_xyzw[k - 1:k + 1]))([t]).as_matrix()[0]
    return Pose(R, (1 - s) * positions[k - 1] + s * positions[k])


def read_open3d_intrinsics(path) -> np.ndarray:
    """K (3, 3) of an Open3D ``PinholeCameraIntrinsic`` JSON (``intrinsic_matrix`` column-major)."""
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    try:
        return np.array(doc["intrinsic_matrix"], dtype=np.float64).reshape(3, 3, order="F")
    except (KeyError, ValueError):
        raise ValueError(f"path: {os.fspath(path)!r} has no 9-value 'intrinsic_matrix'") from None


def _pairs_csv(path) -> list[list[str]]:
    with open(path, encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    if not rows:
        raise ValueError(f"path: {os.fspath(path)!r} has no header")
    return rows


def _first(folder: str, names) -> str | None:
    return next((os.path.join(folder, n) for n in names if os.path.exists(os.path.join(folder, n))), None)


def _redwood_pairs(folder: str, dataset: str) -> list[RGBDPair]:
    cam = _first(folder, ["camera_primesense.json", os.path.join("..", "camera_primesense.json")])
    if cam is None:
        raise ValueError(f"folder: {folder!r} has no camera_primesense.json (here or in its parent)")
    K = read_open3d_intrinsics(cam)
    traj = read_trajectory_log(os.path.join(folder, "trajectory.log"))
    colour = _first(folder, ["image", "color"])
    rows = _pairs_csv(os.path.join(folder, "pairs.csv"))
    frames: dict[int, RGBDFrame] = {}
    out = []
    for row in rows[1:]:
        a, b = int(row[0]), int(row[1])
        name = f"{a}-{b}"
        missing = [f"frame {k} has no ground-truth pose" for k in (a, b) if k not in traj]
        for k in (a, b):
            if k not in frames and not missing:
                depth = os.path.join(folder, "depth", f"{k:05d}.png")
                image = _first(colour or folder, [f"{k:05d}.jpg", f"{k:05d}.png"]) if colour else None
                if not os.path.exists(depth):
                    missing.append(f"frame {k} has no depth image")
                    continue
                frames[k] = read_frame(depth, image, K, REDWOOD_DEPTH_SCALE, f"{dataset}/{k:05d}")
        if missing:
            out.append(RGBDPair(None, None, None, dataset, name, "; ".join(missing)))
            continue
        gt = traj[b].inverse().compose(traj[a])
        out.append(RGBDPair(frames[a], frames[b], gt, dataset, name))
    return out


def _tum_pairs(folder: str, dataset: str) -> list[RGBDPair]:
    times, pos, quat = read_tum_trajectory(os.path.join(folder, "groundtruth.txt"))
    rows = _pairs_csv(os.path.join(folder, "pairs.csv"))
    out = []
    for row in rows[1:]:
        a, b = row[0], row[1]
        name = f"{a}-{b}"
        missing = []
        poses = {}
        for t in (a, b):
            poses[t] = _tum_pose(times, pos, quat, float(t))
            if poses[t] is None:
                missing.append(f"frame {t} is outside the ground-truth trajectory")
            if not os.path.exists(os.path.join(folder, "depth", f"{t}.png")):
                missing.append(f"frame {t} has no depth image")
        if missing:
            out.append(RGBDPair(None, None, None, dataset, name, "; ".join(missing)))
            continue
        f1, f2 = (read_frame(os.path.join(folder, "depth", f"{t}.png"), os.path.join(folder, "rgb", f"{t}.png"),
                             TUM_FR3_K, TUM_DEPTH_SCALE, f"{dataset}/{t}") for t in (a, b))
        out.append(RGBDPair(f1, f2, poses[b].inverse().compose(poses[a]), dataset, name))
    return out


def load_rgbd_pairs(folder, dataset: str | None = None) -> list[RGBDPair]:
    """The pairs listed in ``folder/pairs.csv`` of a Redwood / ICL-NUIM or TUM folder (layouts above),
    or of every such folder below ``folder`` (sorted by path). ``dataset`` labels them (default: the
    folder's path below the given one)."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ValueError(f"folder: no such directory {folder!r}")
    if os.path.exists(os.path.join(folder, "pairs.csv")):
        label = dataset or os.path.basename(os.path.normpath(folder))
        if os.path.exists(os.path.join(folder, "groundtruth.txt")):
            return _tum_pairs(folder, label)
        if os.path.exists(os.path.join(folder, "trajectory.log")):
            return _redwood_pairs(folder, label)
        raise ValueError(f"folder: {folder!r} has pairs.csv but neither trajectory.log nor groundtruth.txt")
    found = sorted(os.path.dirname(os.path.join(root, "pairs.csv")) for root, _, files in os.walk(folder)
                   if "pairs.csv" in files)
    if not found:
        raise ValueError(f"folder: no pairs.csv in or below {folder!r}")
    out = []
    for sub in found:
        out.extend(load_rgbd_pairs(sub, os.path.relpath(sub, folder)))
    return out
