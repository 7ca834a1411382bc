"""The k-means relative-pose templates of Matterport3D and ScanNet (32 rotations x 32 translations).

The centres, cluster sizes and inertias ship with the package (``planegeom/data/pose_templates.json``,
MIT-licensed values of the official NOPE-SAC repository, unchanged). They drive the synthetic camera
pairs, the template-snapped initial pose and the SparsePlanes discrete optimiser.

Convention: the stored centres are Habitat-axes ``rel_pose`` values (quaternion w, x, y, z); this
module hands out OpenCV-axes ``cam2_from_cam1`` poses and classifies OpenCV poses, converting at the
edge. ``classify`` snaps a pose to its nearest centres: the rotation centre at the smallest geodesic
angle (largest |q·c|, since a rotation matrix has no quaternion sign; the original k-means ``predict``
saw signed quaternions, so q and -q could fall into different classes there) and the translation
centre at the smallest Euclidean distance, as ``predict``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .adapters import _flip_pose, pose_from_official
from .pose import Pose
from .rotations import _quat_wxyz_of

__all__ = ["PoseTemplates", "load_templates", "top1_poses", "TEMPLATE_SETS"]

TEMPLATE_SETS = ("mp3d", "scannet")
_FILE = Path(__file__).with_name("data") / "pose_templates.json"


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PoseTemplates:
    """One dataset's rotation and translation templates.

    quaternions_wxyz: (32, 4) rotation centres as stored (Habitat axes, unit norm, either sign);
    translations_habitat: (32, 3) translation centres as stored (Habitat axes, metres);
    rotation_sizes, translation_sizes: (32,) training samples per cluster;
    rotation_inertia, translation_inertia: the k-means inertia (sum over the training samples of the
    squared distance to their centre; for the spherical MP3D rotations, of the cosine distance
    1 - q·c); n_training_samples: the number of samples the clusterings were fitted on;
    spherical_rotations: True when the rotation clustering was spherical k-means.
    """

    name: str
    quaternions_wxyz: np.ndarray
    translations_habitat: np.ndarray
    rotation_sizes: np.ndarray
    translation_sizes: np.ndarray
    rotation_inertia: float
    translation_inertia: float
    n_training_samples: int
    spherical_rotations: bool

    @property
    def num_rotations(self) -> int:
        return self.quaternions_wxyz.shape[0]

    @property
    def num_translations(self) -> int:
        return self.translations_habitat.shape[0]

    @property
    def rotation_probs(self) -> np.ndarray:
        """(32,) cluster sizes as frequencies."""
        return self.rotation_sizes / self.rotation_sizes.sum()

    @property
    def translation_probs(self) -> np.ndarray:
        """(32,) cluster sizes as frequencies."""
        return self.translation_sizes / self.translation_sizes.sum()

    def pose(self, rotation_index, translation_index) -> Pose:
        """The OpenCV ``cam2_from_cam1`` of template (rotation_index, translation_index); indices broadcast."""
        ri = self._index(rotation_index, self.num_rotations, "rotation_index")
        ti = self._index(translation_index, self.num_translations, "translation_index")
        ri, ti = np.broadcast_arrays(ri, ti)
        return pose_from_official(self.translations_habitat[ti], self.quaternions_wxyz[ri], normalize=True)

    def all_poses(self) -> Pose:
        """All (num_translations x num_rotations) template poses, shape (T, R): SparsePlanes' loop order
        (translation outer, rotation inner) when flattened."""
        ti, ri = np.meshgrid(np.arange(self.num_translations), np.arange(self.num_rotations), indexing="ij")
        return self.pose(ri, ti)

    def classify(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(rotation_index, translation_index), int arrays of the pose's batch shape: the nearest centres."""
        if not isinstance(pose, Pose):
            raise ValueError(f"pose: expected a Pose, got {type(pose).__name__}")
        R_h, t_h = _flip_pose(pose.R, pose.t)     # to Habitat axes; a Pose's rotations are already checked
        q = _quat_wxyz_of(R_h)
        ri = np.argmax(np.abs(q @ self.quaternions_wxyz.T), axis=-1)
        ti = np.argmin(((t_h[..., None, :] - self.translations_habitat) ** 2).sum(-1), axis=-1)
        return ri, ti

    @staticmethod
    def _index(i, n: int, name: str) -> np.ndarray:
        a = np.asarray(i)
        if a.dtype.kind not in "iu" or (a.size and (a.min() < 0 or a.max() >= n)):
            raise ValueError(f"{name}: expected integers in [0, {n}), got {i!r}")
        return a


@lru_cache(maxsize=None)
def _load_file() -> dict:
    try:
        with open(_FILE, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:  # a broken installation, not a user error
        raise RuntimeError(f"the packaged pose templates {_FILE} are unreadable: {e}") from e


@lru_cache(maxsize=None)
def load_templates(name: str) -> PoseTemplates:
    """The packaged templates of ``name`` ("mp3d" or "scannet")."""
    if name not in TEMPLATE_SETS:
        raise ValueError(f"name: expected one of {TEMPLATE_SETS}, got {name!r}")
    s = _load_file()["sets"][name]
    rot, tr = s["rotations"], s["translations"]
    q = _frozen(rot["centers"])
    if q.shape != (32, 4) or np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) > 1e-9:
        raise RuntimeError(f"the packaged {name} rotation templates are not 32 unit quaternions")
    return PoseTemplates(
        name=name,
        quaternions_wxyz=q,
        translations_habitat=_frozen(tr["centers"]),
        rotation_sizes=_frozen(rot["cluster_sizes"]),
        translation_sizes=_frozen(tr["cluster_sizes"]),
        rotation_inertia=float(rot["inertia"]),
        translation_inertia=float(tr["inertia"]),
        n_training_samples=int(rot["n_training_samples"]),
        spherical_rotations=rot["estimator"].startswith("SphericalKMeans"),
    )


def top1_poses(problems) -> Pose:
    """(B,) the pose of each problem's top-1 templates: the rotation and the translation centres with the
    largest probabilities of its classifier (``PairProblem.template_probs``, chosen independently, as
    SparsePlanes' classification head does), from ``load_templates(problem.template_set)``."""
    problems = list(problems)
    R, t = np.zeros((len(problems), 3, 3)), np.zeros((len(problems), 3))
    for i, p in enumerate(problems):
        if p.template_probs is None:
            raise ValueError(f"problems: item {i} has no template_probs to take the top-1 template from")
        rot, trans = p.template_probs
        pose = load_templates(p.template_set).pose(int(np.argmax(rot)), int(np.argmax(trans)))
        R[i], t[i] = pose.R, pose.t
    return Pose.trusted(R, t)
