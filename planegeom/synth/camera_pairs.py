"""Camera pairs for the synthetic benchmark: relative poses drawn from the datasets' k-means templates.

A pair is sampled in two steps: camera 1 is placed in the room (free space, height about 1.5 m,
uniform yaw; MP3D-like cameras have pitch -11° and no roll, ScanNet-like cameras a random tilt), then
the relative pose ``cam2_from_cam1`` is a template drawn with probability proportional to its cluster
size, plus Gaussian jitter whose scale comes from the k-means inertia (the mean squared distance of
a training sample to its centre):

- MP3D rotations (spherical k-means, inertia = sum of 1 - q·c): 1 - cos(alpha) ~ alpha²/2 for the
  quaternion angle alpha, and the rotation angle is 2·alpha, so the RMS rotation jitter is
  2·sqrt(2·inertia / N) (7.1°), applied as a yaw about the gravity axis: MP3D templates and pairs
  are upright (the templates' rotations all share the axis of a camera pitched by 11°).
- MP3D translations (inertia = sum of squared distances, all horizontal): per-axis std
  sqrt(inertia / N / 2) (0.54 m) in the horizontal plane.
- ScanNet rotations (Euclidean k-means on quaternions): |q - c|² ~ alpha², RMS rotation jitter
  2·sqrt(inertia / N) (11.2°), split evenly over the three axes; translations per-axis std
  sqrt(inertia / N / 3) (0.20 m).

Template and jitter scale can be changed through ``CameraPairConfig``. Rotation and translation
templates are drawn independently (they were clustered independently).

Convention: world frame z up, metres; cameras OpenCV (x right, y down, z forward); ``world_from_cam``
maps camera coordinates to the world, ``cam2_from_cam1`` as everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from .. import validate
from ..pose import Pose
from ..templates import TEMPLATE_SETS, load_templates

__all__ = ["CameraPairConfig", "CAMERA_PRESETS", "upright_camera", "first_camera_candidates", "sample_first_cameras",
           "sample_relative_poses", "sample_relative_pose", "inertia_jitter"]

# Camera axes in the world for yaw = pitch = roll = 0: looking along +x, right = -y, down = -z (columns).
_LEVEL_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class CameraPairConfig:
    """How camera pairs are drawn (angles in degrees, lengths in metres).

    templates: "mp3d" (upright, 3-DoF relative poses) or "scannet" (6-DoF);
    height_m, height_std_m: camera-1 height above the floor (normal distribution);
    pitch_deg, pitch_std_deg, roll_std_deg: camera-1 tilt (negative pitch looks down);
    jitter_scale: multiplies the inertia-derived jitter of the templates;
    upright: keep both cameras at camera 1's pitch and roll and at the same height (MP3D).
    """

    templates: str = "mp3d"
    height_m: float = 1.5
    height_std_m: float = 0.0
    pitch_deg: float = -11.0
    pitch_std_deg: float = 0.0
    roll_std_deg: float = 0.0
    jitter_scale: float = 1.0
    upright: bool = True

    def __post_init__(self):
        if self.templates not in TEMPLATE_SETS:
            raise ValueError(f"templates: expected one of {TEMPLATE_SETS}, got {self.templates!r}")
        validate.finite_scalar(self.height_m, "height_m", positive_only=True)
        validate.finite_scalar(self.pitch_deg, "pitch_deg")
        for name in ("height_std_m", "pitch_std_deg", "roll_std_deg", "jitter_scale"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        if abs(self.pitch_deg) >= 90:
            raise ValueError(f"pitch_deg: expected a pitch inside (-90, 90), got {self.pitch_deg}")
        if self.upright and (self.pitch_std_deg or self.roll_std_deg or self.height_std_m):
            raise ValueError("upright: an upright pair keeps camera 1's pitch, roll and height fixed; "
                             "set pitch_std_deg, roll_std_deg and height_std_m to 0 or upright=False")


#: MP3D: pitch -11°, no roll, height 1.5 m (the Habitat sensor of the released pairs); ScanNet: hand-held.
CAMERA_PRESETS = {
    "mp3d": CameraPairConfig(),
    "scannet": CameraPairConfig(templates="scannet", height_m=1.45, height_std_m=0.2, pitch_deg=-15.0,
                                pitch_std_deg=10.0, roll_std_deg=3.0, upright=False),
}


def upright_camera(position, yaw_deg, pitch_deg=-11.0, roll_deg=0.0) -> Pose:
    """``world_from_cam`` of a camera at ``position`` (..., 3) with yaw about world z (0 looks along +x),
    pitch about its x axis (negative looks down) and roll about its optical axis; angles (...,) degrees."""
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, float) for a in (yaw_deg, pitch_deg, roll_deg)))
    Rz = Rotation.from_euler("z", yaw.reshape(-1, 1), degrees=True).as_matrix()
    # Intrinsic camera-frame rotations: pitch about camera x, then roll about camera z.
    Rc = Rotation.from_euler("XZ", np.stack([pitch.ravel(), roll.ravel()], -1), degrees=True).as_matrix()
    R = (Rz @ _LEVEL_CAMERA @ Rc).reshape(yaw.shape + (3, 3))
    t = validate.as_float(position, "position", trailing=(3,))
    return Pose.trusted(R, np.broadcast_to(t, yaw.shape + (3,)).copy())  # R is a product of rotations


@lru_cache(maxsize=None)
def _up_axis_in_camera(pitch_deg: float) -> np.ndarray:
    """World up (+z) in the OpenCV frame of a camera with the given pitch and no roll (read-only)."""
    up = upright_camera(np.zeros(3), 0.0, pitch_deg).R.T @ np.array([0.0, 0.0, 1.0])
    up.flags.writeable = False
    return up


def inertia_jitter(templates_name: str) -> tuple[float, float]:
    """(RMS rotation jitter in degrees, RMS translation jitter per free axis in metres) of a template set."""
    T = load_templates(templates_name)
    N = T.n_training_samples
    if T.spherical_rotations:
        rot = 2.0 * np.sqrt(2.0 * T.rotation_inertia / N)
        trans = np.sqrt(T.translation_inertia / N / 2.0)
    else:
        rot = 2.0 * np.sqrt(T.rotation_inertia / N)
        trans = np.sqrt(T.translation_inertia / N / 3.0)
    return float(np.degrees(rot)), float(trans)


def first_camera_candidates(rng: np.random.Generator, scene, config: CameraPairConfig, count: int, *,
                            margin: float = 0.4) -> tuple[Pose, np.ndarray]:
    """``count`` random camera-1 placements: ``world_from_cam`` (count,) at uniform positions over the
    room's bounding box at the configured height, each with a uniform yaw and the configured tilt, and
    (count,) bool, which of them lie in the free space of ``scene`` (``margin`` metres)."""
    lo = scene.footprint.min(axis=0)
    hi = scene.footprint.max(axis=0)
    xy = rng.uniform(lo, hi, size=(count, 2))
    z = config.height_m + config.height_std_m * rng.standard_normal(count)
    yaw = rng.uniform(-180.0, 180.0, count)
    pitch = config.pitch_deg + config.pitch_std_deg * rng.standard_normal(count)
    roll = config.roll_std_deg * rng.standard_normal(count)
    C = np.column_stack([xy, z])
    return upright_camera(C, yaw, pitch, roll), scene.free_space(C, margin=margin)


def sample_first_cameras(rng: np.random.Generator, scene, config: CameraPairConfig, count: int, *,
                         margin: float = 0.4) -> Pose:
    """``world_from_cam`` candidates for camera 1, batched (K,) with K <= ``count``: the
    ``first_camera_candidates`` that lie in the free space."""
    w, free = first_camera_candidates(rng, scene, config, count, margin=margin)
    return Pose.trusted(w.R[free], w.t[free])


@lru_cache(maxsize=None)
def _template_arrays(name: str):
    """(R (32, 3, 3), rotation vectors (32, 3), t (32, 3), rotation cdf, translation cdf, jitter) of a set."""
    T = load_templates(name)
    R = T.pose(np.arange(T.num_rotations), 0).R
    t = T.pose(0, np.arange(T.num_translations)).t
    return (R, Rotation.from_matrix(R).as_rotvec(), t, np.cumsum(T.rotation_probs), np.cumsum(T.translation_probs),
            inertia_jitter(name))


def sample_relative_poses(rng: np.random.Generator, config: CameraPairConfig,
                          count: int) -> tuple[Pose, np.ndarray, np.ndarray]:
    """``count`` relative poses ``cam2_from_cam1`` (OpenCV), batched (count,), drawn from the templates,
    with their (count,) rotation and translation template indices. For upright configs each rotation
    is a yaw about camera 1's up axis and each translation is orthogonal to it, exactly."""
    R_all, rv_all, t_all, cdf_r, cdf_t, (rot_rms, trans_rms) = _template_arrays(config.templates)
    u = rng.random((count, 2))
    ri = np.minimum(np.searchsorted(cdf_r, u[:, 0], side="right"), len(cdf_r) - 1)
    ti = np.minimum(np.searchsorted(cdf_t, u[:, 1], side="right"), len(cdf_t) - 1)
    rot_rms *= config.jitter_scale
    trans_rms *= config.jitter_scale
    if config.upright:
        up = _up_axis_in_camera(config.pitch_deg)
        # The template's signed yaw about `up` (its rotation axis is `up` to 1e-15), plus jitter.
        yaw = rv_all[ri] @ up + np.radians(rot_rms) * rng.standard_normal(count)
        R = Rotation.from_rotvec(yaw[:, None] * up).as_matrix()
        t = t_all[ti] + trans_rms * rng.standard_normal((count, 3))
        t = t - (t @ up)[:, None] * up
    else:
        jitter = Rotation.from_rotvec(np.radians(rot_rms / np.sqrt(3.0)) * rng.standard_normal((count, 3))).as_matrix()
        R = jitter @ R_all[ri]
        t = t_all[ti] + trans_rms * rng.standard_normal((count, 3))
    return Pose.trusted(R, t), ri, ti


def sample_relative_pose(rng: np.random.Generator, config: CameraPairConfig) -> tuple[Pose, int, int]:
    """One relative pose of ``sample_relative_poses``, with its (rotation, translation) template indices."""
    pose, ri, ti = sample_relative_poses(rng, config, 1)
    return Pose.trusted(pose.R[0], pose.t[0]), int(ri[0]), int(ti[0])
