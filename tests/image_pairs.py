"""Test support: an exact, textured two-view image pair of a box room, without Open3D.

The room is an axis-aligned box; a camera inside a convex box sees, at every pixel, the nearest
plane hit in front of it, so a per-pixel minimum over the six planes is an exact renderer. Each wall
carries a random high-contrast texture in its own 2D coordinates (so SIFT finds repeatable
keypoints) and walls listed in ``plain`` are uniform (no keypoints). Used by the tests of pixel-based
refiners (SIFT, homographies, Nume-Ref-I, SparsePlanes) before or beside the full scene renderer.

Convention: world frame z up; cameras OpenCV; returned pose ``cam2_from_cam1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from planegeom import PairProblem, PlaneSet, Pose
from planegeom.camera import MP3D_K
from planegeom.camera import scale_intrinsics

# Box [-2.5, 2.5] x [-2, 2] x [0, 2.8]; normals point into the room, plane = {X : n·X = o}.
_BOX_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_BOX_OFFSETS = np.array([-2.5, -2.5, -2.0, -2.0, 0.0, -2.8])


@dataclass(frozen=True, eq=False)
class ImagePair:
    problem: PairProblem        # planes with full-resolution masks, GT matches, images, initial pose
    gt: Pose                    # ground-truth cam2_from_cam1
    plane_id1: np.ndarray       # (H, W) int box-plane index per pixel of view 1
    plane_id2: np.ndarray
    depth1: np.ndarray          # (H, W) z-depth
    depth2: np.ndarray


def _texture(rng, size=512):
    noise = rng.random((size // 8, size // 8)).astype(np.float32)
    tex = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    tex += 0.5 * cv2.resize(rng.random((size // 2, size // 2)).astype(np.float32), (size, size))
    return np.clip((tex - tex.min()) / (np.ptp(tex) + 1e-9) * 255, 0, 255).astype(np.uint8)


def _plane_axes(n):
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def world_from_camera(position, yaw_deg, pitch_deg=-11.0):
    """world_from_cam of an upright OpenCV camera at ``position`` looking along yaw, pitched by pitch."""
    # Camera axes in world for yaw = 0, pitch = 0: x -> world -y... choose: forward = +x, right = -y, down = -z.
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: cam x, y, z in world
    R = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix() @ base
    R = R @ Rotation.from_euler("x", pitch_deg, degrees=True).as_matrix()
    return Pose(R, np.asarray(position, float))


def _render(world_from_cam: Pose, K, size, textures, plain):
    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1 rays
    rays = rays_cam @ world_from_cam.R.T
    C = world_from_cam.t
    denom = rays @ _BOX_NORMALS.T                                # (H, W, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth_all = (_BOX_OFFSETS - _BOX_NORMALS @ C) / denom    # z-depth since rays have z = 1
    depth_all = np.where((denom < 0) & (depth_all > 0), depth_all, np.inf)
    pid = np.argmin(depth_all, -1)
    depth = np.take_along_axis(depth_all, pid[..., None], -1)[..., 0]
    X = C + rays * depth[..., None]
    img = np.zeros((H, W), np.uint8)
    for k in range(6):
        sel = pid == k
        if k in plain:
            img[sel] = 90 + 20 * k
            continue
        if not sel.any():
            continue
        e1, e2 = _plane_axes(_BOX_NORMALS[k])
        Xk = np.where(sel[..., None], X, 0.0)
        s = ((Xk @ e1) * 100.0 % textures[k].shape[1]).astype(np.float32)   # 100 texels per metre
        t = ((Xk @ e2) * 100.0 % textures[k].shape[0]).astype(np.float32)
        img[sel] = cv2.remap(textures[k], s, t, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)[sel]
    return pid, depth, img


def _camera_planes(world_from_cam: Pose):
    cam_from_world = world_from_cam.inverse()
    n = _BOX_NORMALS @ cam_from_world.R.T
    d = _BOX_OFFSETS + n @ cam_from_world.t
    # In the camera frame n must point from the camera to the plane (d > 0): flip.
    return -n, -d


def box_room_pair(seed: int = 0, *, yaw2_deg: float = -20.0, baseline=(0.6, 0.4, 0.0), plain=(), size=(640, 480),
                  min_area: float = 0.01, init_noise_deg: float = 5.0, init_noise_m: float = 0.2) -> ImagePair:
    """A textured image pair of the box room: camera 1 at (-1.2, -1.0, 1.5) looking at the corner
    (2.5, 2, *) (yaw 40°), camera 2 moved by ``baseline`` (world, metres) and yawed ``yaw2_deg`` more; planes with at least ``min_area``
    of the image in both views are matched. The initial pose is the GT perturbed by the given noise."""
    rng = np.random.default_rng(seed)
    textures = [_texture(rng) for _ in range(6)]
    K = MP3D_K.copy()
    p1 = np.array([-1.2, -1.0, 1.5])
    w1 = world_from_camera(p1, 40.0)
    w2 = world_from_camera(p1 + np.asarray(baseline, float), 40.0 + yaw2_deg)
    gt = w2.inverse().compose(w1)
    views = []
    for w in (w1, w2):
        pid, depth, img = _render(w, scale_intrinsics(K, size), size, textures, set(plain))
        n, d = _camera_planes(w)
        area = np.bincount(pid.ravel(), minlength=6) / pid.size
        keep = np.flatnonzero(area >= min_area)
        masks = pid[None] == keep[:, None, None]
        views.append((keep, PlaneSet(n[keep], d[keep], masks=masks), pid, depth, img))
    (k1, ps1, id1, dep1, im1), (k2, ps2, id2, dep2, im2) = views
    common = np.intersect1d(k1, k2)
    matches = np.stack([np.searchsorted(k1, common), np.searchsorted(k2, common)], 1)
    dR = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(init_noise_deg)).as_matrix()
    initial = Pose(dR @ gt.R, gt.t + rng.normal(size=3) * init_noise_m / np.sqrt(3))
    problem = PairProblem(ps1, ps2, matches, initial, K, image1=im1, image2=im2)
    return ImagePair(problem, gt, id1, id2, dep1, dep2)
