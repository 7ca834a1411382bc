"""A hand-made two-view scene whose planes and masks are known exactly: the six walls of a box room.

Every pixel ray of a camera inside a convex box leaves it through exactly one wall, the one with the
smallest positive exit distance, so the masks follow from the geometry alone (no renderer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from planegeom import MP3D_K, PlaneSet, Pose
from planegeom.camera import scale_intrinsics

#: Box [-2.5, 2.5] x [-1.4, 1.4] x [-3, 4] m: world walls n . X = d with outward normals.
WALL_NORMALS = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
WALL_OFFSETS = np.array([2.5, 2.5, 1.4, 1.4, 4.0, 3.0])


@dataclass(frozen=True)
class RoomPair:
    planes1: PlaneSet          # walls seen by camera 1, in its frame, with masks
    planes2: PlaneSet
    walls1: np.ndarray         # wall id of each plane of view 1
    walls2: np.ndarray
    matches: np.ndarray        # (C, 2) walls seen in both views
    pose: Pose                 # cam2_from_cam1
    world_from_cam1: Pose
    world_from_cam2: Pose
    K: np.ndarray
    mask_size: tuple[int, int]


def _view(world_from_cam: Pose, K: np.ndarray, size) -> tuple[np.ndarray, np.ndarray]:
    """Wall id (H, W) of every pixel, and the walls in camera coordinates (normals (6, 3), offsets (6,))."""
    W, H = size
    Km = scale_intrinsics(K, size)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(Km).T @ world_from_cam.R.T
    C = world_from_cam.t
    slope = rays @ WALL_NORMALS.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(slope > 0, (WALL_OFFSETS - WALL_NORMALS @ C) / slope, np.inf)
    ids = np.argmin(t, axis=-1)
    n_cam = WALL_NORMALS @ world_from_cam.R
    d_cam = WALL_OFFSETS - WALL_NORMALS @ C
    return ids, (n_cam, d_cam)


def room_pair(yaw_deg: float = 35.0, baseline=(1.0, 0.1, 0.6), mask_size=(160, 120), seed: int | None = None) -> RoomPair:
    """Two cameras inside the box: camera 1 at (-0.6, 0.3, -0.5) looking along +z, camera 2 moved by
    ``baseline`` and turned by ``yaw_deg`` about the vertical; a ``seed`` jitters both (for property tests)."""
    rng = np.random.default_rng(seed)
    jitter = (lambda s: rng.normal(0, s, 3)) if seed is not None else (lambda s: np.zeros(3))
    R1 = Rotation.from_rotvec(jitter(0.1)).as_matrix()
    C1 = np.array([-0.6, 0.3, -0.5]) + jitter(0.2)
    R2 = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix() @ Rotation.from_rotvec(jitter(0.1)).as_matrix()
    C2 = C1 + np.asarray(baseline, float) + jitter(0.2)
    w1, w2 = Pose(R1, C1), Pose(R2, C2)
    sets, walls = [], []
    for w in (w1, w2):
        ids, (n, d) = _view(w, MP3D_K, mask_size)
        seen = np.array([k for k in range(6) if np.any(ids == k)])
        sets.append(PlaneSet(n[seen], d[seen], masks=np.stack([ids == k for k in seen])))
        walls.append(seen)
    common = np.intersect1d(walls[0], walls[1])
    matches = np.array([[np.flatnonzero(walls[0] == k)[0], np.flatnonzero(walls[1] == k)[0]] for k in common], np.int64)
    pose = w2.inverse().compose(w1)
    return RoomPair(sets[0], sets[1], walls[0], walls[1], matches.reshape(-1, 2), pose, w1, w2, MP3D_K.copy(), mask_size)


def points_on(planes: PlaneSet, count: int) -> list[np.ndarray]:
    """The first ``count`` mask pixels of each plane lifted onto it (camera frame, z > 0): stand-ins for
    depth points of planes given without masks."""
    out = []
    for n, d, mask in zip(planes.normals, planes.offsets, planes.masks):
        H, W = mask.shape
        rows, cols = np.nonzero(mask)
        px = np.stack([cols[:count], rows[:count], np.ones(min(count, len(rows)))], 1).astype(float)
        rays = px @ np.linalg.inv(scale_intrinsics(MP3D_K, (W, H))).T
        out.append(rays * (d / (rays @ n))[:, None])
    return out
