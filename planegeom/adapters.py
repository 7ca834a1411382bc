"""Convention adapters: the official NOPE-SAC / SparsePlanes forms and this toolkit's (OpenCV) form.

The only module that knows about Habitat axes. In the official code and SparsePlanes data:

* relative poses are camera 1 expressed in camera 2 (``rel_pose = {position, rotation}``) in
  Habitat axes (x right, y up, z backward), with quaternions (w, x, y, z);
* planes are offset-scaled normals ``p = n * d`` in each view's OpenCV frame;
* an absolute camera (the dataset JSONs' ``camera = {position, rotation}``) is camera-to-world with
  Habitat camera axes: ``X_world = R_h X_cam_h + position``.

With ``F = diag(1, -1, -1)``: ``R_cv = F R_h F`` and ``t_cv = F t_h`` (research/nopesac_official.md
section 1.3). F is its own inverse, so the same formulas convert back.
"""

from __future__ import annotations

import numpy as np

from . import validate
from .pose import Pose
from .rotations import _quat_wxyz_to_matrix

__all__ = [
    "HABITAT_FLIP",
    "pose_from_habitat",
    "pose_to_habitat",
    "pose_from_official",
    "pose_to_official",
    "camera_from_habitat",
    "camera_to_habitat",
    "planes_from_nd",
    "planes_to_nd",
]

#: OpenCV <-> Habitat axis flip.
HABITAT_FLIP = np.diag([1.0, -1.0, -1.0])
_F = np.array([1.0, -1.0, -1.0])


def _flip_pose(R: np.ndarray, t: np.ndarray):
    return R * (_F[:, None] * _F[None, :]), t * _F


def pose_from_habitat(R, t):
    """OpenCV-axes pose (R_cv, t_cv) = (F R F, F t) from a Habitat-axes pose.

    R: (..., 3, 3) rotations, t: (..., 3) metres. Returns arrays of the same shapes.
    """
    return _flip_pose(validate.rotations(R, "R"), validate.as_float(t, "t", trailing=(3,)))


def pose_to_habitat(R, t):
    """Habitat-axes pose (F R F, F t) from an OpenCV-axes pose; the inverse of ``pose_from_habitat``."""
    return _flip_pose(validate.rotations(R, "R"), validate.as_float(t, "t", trailing=(3,)))


def pose_from_official(position, rotation_wxyz, *, normalize: bool = False) -> Pose:
    """``cam2_from_cam1`` in OpenCV axes from an official / SparsePlanes ``rel_pose``.

    position: (..., 3) metres, camera 1's centre in camera 2's Habitat frame;
    rotation_wxyz: (..., 4) unit quaternion (w, x, y, z), either sign (``normalize`` accepts any
    non-zero quaternion, e.g. a k-means centre).
    """
    t_h = validate.as_float(position, "position", trailing=(3,))
    R_h = _quat_wxyz_to_matrix(rotation_wxyz, normalize, "rotation_wxyz")
    validate.lead_shape(position=(t_h, 1), rotation_wxyz=(R_h, 2))
    R, t = _flip_pose(R_h, t_h)
    return Pose(R, t)


def pose_to_official(pose: Pose):
    """(position (..., 3), rotation_wxyz (..., 4) with w >= 0) in Habitat axes from an OpenCV pose."""
    if not isinstance(pose, Pose):
        raise ValueError(f"pose: expected a Pose, got {type(pose).__name__}")
    R_h, t_h = _flip_pose(pose.R, pose.t)
    return t_h, Pose(R_h, t_h).as_quat_wxyz(canonical=True)


def camera_from_habitat(position, rotation_wxyz, *, normalize: bool = False) -> Pose:
    """``world_from_cam`` with OpenCV camera axes from a Habitat camera-to-world pose.

    position: (..., 3) metres, the camera centre in the world; rotation_wxyz: (..., 4) unit quaternion
    (w, x, y, z) of the camera's Habitat axes in the world (``normalize`` accepts any non-zero one).
    The world frame is kept; only the camera axes flip: ``R = R_h F``, centre = position. Relative
    poses follow by composition, ``cam2_from_cam1 = world_from_cam2.inverse().compose(world_from_cam1)``.
    """
    C = validate.as_float(position, "position", trailing=(3,))
    R_h = _quat_wxyz_to_matrix(rotation_wxyz, normalize, "rotation_wxyz")
    validate.lead_shape(position=(C, 1), rotation_wxyz=(R_h, 2))
    R_h, C = np.broadcast_arrays(R_h, C[..., None, :])
    return Pose(R_h * _F[None, :], C[..., 0, :])


def camera_to_habitat(world_from_cam: Pose):
    """(position (..., 3), rotation_wxyz (..., 4) with w >= 0): the Habitat camera-to-world pose of a
    ``world_from_cam`` with OpenCV camera axes; the inverse of ``camera_from_habitat``."""
    if not isinstance(world_from_cam, Pose):
        raise ValueError(f"world_from_cam: expected a Pose, got {type(world_from_cam).__name__}")
    R_h = world_from_cam.R * _F[None, :]
    return world_from_cam.t.copy(), Pose(R_h, world_from_cam.t).as_quat_wxyz(canonical=True)


def planes_from_nd(p, name: str = "p", *, min_offset: float = 1e-9):
    """Split offset-scaled normals p = n * d (..., M, 3) into unit normals and offsets.

    Returns (normals (..., M, 3), offsets (..., M)) with offsets = |p| > 0. A vector shorter than
    ``min_offset`` metres has no direction and is rejected.
    """
    p = validate.as_float(p, name, trailing=(3,))
    d = np.linalg.norm(p, axis=-1)
    if np.any(d < min_offset):
        idx = tuple(int(i) for i in np.argwhere(d < min_offset)[0])
        raise ValueError(f"{name}: zero-length plane vector (no normal) at index {idx}")
    return p / d[..., None], d


def planes_to_nd(normals, offsets) -> np.ndarray:
    """Offset-scaled normals n * d (..., M, 3); a negative offset gives the same plane's vector."""
    n = validate.unit_vectors(normals, "normals")
    d = validate.as_float(offsets, "offsets")
    if d.shape != n.shape[:-1]:
        raise ValueError(f"offsets: expected shape {n.shape[:-1]}, got {d.shape}")
    return n * d[..., None]
