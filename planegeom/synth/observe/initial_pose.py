"""Seeded initial-pose models: what a refiner starts from, given the ground-truth pose.

Every model has ``sample(gt, rng) -> InitialPose`` for a ``Pose`` ``cam2_from_cam1`` of any batch
shape (one generator draws the whole batch, vectorised):

* ``RegressionInit``: the paper's regressive initialiser (RIM, paper Sec. 3.1) as heavy-tailed
  noise. The rotation error is a rotation E by a lognormal angle (median ``rotation_median_deg``,
  log-std ``rotation_log_sigma``, capped at 180 degrees) about a uniformly random axis, or about
  +-``upright_axis`` (random sign) when given; it acts in camera 2's frame, ``R0 = E R_gt``, so the
  geodesic error ``angle(R0 R_gt^T)`` is that angle. The translation error is a lognormal distance
  (median ``translation_median_m``, log-std ``translation_log_sigma``) in a uniformly random direction,
  ``t0 = t_gt + delta``. Presets "mp3d" and "scannet" fit every threshold column of the paper's
  "Initial Pose" rows (tab:plane_noise_ab; DESIGN.md) within 2 points; the lognormal mean is
  ``median * exp(sigma^2 / 2)``: 21.5 deg / 1.08 m (MP3D) and 26.8 deg / 0.72 m (ScanNet).
* ``TemplateInit``: SparsePlanes' pose classifier over the 32 + 32 k-means templates
  (``planegeom.templates``; research/baselines.md section 1.1), simulated. For rotation and
  translation separately: the GT's class is the nearest template (``PoseTemplates.classify``); the
  top-1 class is the GT's with probability ``*_accuracy``, otherwise another class drawn with weight
  ``exp(-distance to the GT's class centre / *_confusion)`` (geodesic degrees between rotation
  centres, metres between translation centres: near classes are confused more often). The logits are
  ``logit_noise * N(0, 1)`` per class plus ``gt_logit_bonus`` on the GT's class, and the top-1
  class's logit is then set to the largest other logit plus ``logit_noise * |N(0, 1)|``; the
  probabilities are their softmax (so the top-1 class is exactly the drawn one and the GT's class
  keeps a high probability when it is not top-1). The initial pose is the top-1 template pair. The
  presets "mp3d" and "scannet" are calibrated so that on GT poses drawn around the templates (each
  centre chosen by cluster size, jittered by its cluster's k-means spread) the errors approach the
  paper's "Cls. Top-1" rows (tab:cam_pose_detail); see ``TEMPLATE_PRESETS``.
* ``IdentityInit``: the identity pose.

Convention: OpenCV camera frames, ``X2 = R X1 + t``, metres and degrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import softmax

from ... import validate
from ...pose import Pose
from ...templates import TEMPLATE_SETS, load_templates
from . import _knobs

__all__ = [
    "REGRESSION_PRESETS",
    "TEMPLATE_PRESETS",
    "IdentityInit",
    "InitialPose",
    "RegressionInit",
    "TemplateInit",
]


@dataclass(frozen=True, eq=False)
class InitialPose:
    """An initial pose and, for the template model, the classifier's output.

    pose: ``cam2_from_cam1`` of the GT's batch shape (...); template_probs: (rotation (..., 32),
    translation (..., 32)) probabilities, each summing to 1 (``PairProblem.template_probs`` for one
    pair), or None; template_indices: the top-1 (rotation, translation) classes, int arrays (...), or None.
    """

    pose: Pose
    template_probs: tuple[np.ndarray, np.ndarray] | None = None
    template_indices: tuple[np.ndarray, np.ndarray] | None = None


def _gt_pose(gt) -> Pose:
    if not isinstance(gt, Pose):
        raise ValueError(f"gt: expected a Pose, got {type(gt).__name__}")
    return gt


def _random_directions(rng, shape) -> np.ndarray:
    v = rng.standard_normal(tuple(shape) + (3,))
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(norm > 0, norm, 1.0)


@dataclass(frozen=True)
class RegressionInit:
    """Lognormal rotation-angle and translation-distance errors (see the module docstring).

    rotation_median_deg, translation_median_m: the medians (> 0); rotation_log_sigma,
    translation_log_sigma: the std of their logarithms (>= 0); upright_axis: optional unit (3,) axis in
    camera 2's OpenCV frame about which the rotation error turns (e.g. gravity for upright pairs).
    """

    rotation_median_deg: float = 11.16
    rotation_log_sigma: float = 1.145
    translation_median_m: float = 0.69
    translation_log_sigma: float = 0.947
    upright_axis: tuple[float, float, float] | None = None

    def __post_init__(self):
        _knobs.positive(self.rotation_median_deg, "rotation_median_deg")
        _knobs.positive(self.translation_median_m, "translation_median_m")
        _knobs.nonneg(self.rotation_log_sigma, "rotation_log_sigma")
        _knobs.nonneg(self.translation_log_sigma, "translation_log_sigma")
        if self.upright_axis is not None:
            a = validate.unit_vectors(self.upright_axis, "upright_axis")
            if a.shape != (3,):
                raise ValueError(f"upright_axis: expected a unit (3,) vector, got shape {a.shape}")
            object.__setattr__(self, "upright_axis", tuple(float(x) for x in a))

    @classmethod
    def preset(cls, name: str) -> RegressionInit:
        """The paper's regressive initialiser on "mp3d" or "scannet" (``REGRESSION_PRESETS``)."""
        if name not in REGRESSION_PRESETS:
            raise ValueError(f"name: expected one of {sorted(REGRESSION_PRESETS)}, got {name!r}")
        return REGRESSION_PRESETS[name]

    def sample(self, gt: Pose, rng) -> InitialPose:
        """Initial poses for the GT poses ``gt`` (batch shape (...)); draws angles, axes, distances, directions."""
        gt = _gt_pose(gt)
        _knobs.generator(rng)
        shape = gt.shape
        angle = np.minimum(rng.lognormal(np.log(self.rotation_median_deg), self.rotation_log_sigma, shape), 180.0)
        if self.upright_axis is None:
            axis = _random_directions(rng, shape)
        else:
            sign = np.where(rng.random(shape) < 0.5, -1.0, 1.0)
            axis = sign[..., None] * np.asarray(self.upright_axis)
        dist = rng.lognormal(np.log(self.translation_median_m), self.translation_log_sigma, shape)
        direction = _random_directions(rng, shape)
        E = Rotation.from_rotvec((axis * np.radians(angle)[..., None]).reshape(-1, 3)).as_matrix()
        R0 = E.reshape(shape + (3, 3)) @ gt.R
        # E and gt.R are rotations, so is their product: no second check (it is on the generator's hot path).
        return InitialPose(Pose.trusted(R0, gt.t + dist[..., None] * direction))


@cache
def _template_tables(template_set: str) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV rotations (32, 3, 3) and translations (32, 3) of the templates (``PoseTemplates.pose``)."""
    k = np.arange(32)
    poses = load_templates(template_set).pose(k, k)
    return poses.R, poses.t


@cache
def _confusion_cdfs(template_set: str, rotation_confusion_deg: float, translation_confusion_m: float):
    """Per GT class, the cumulative distribution (32, 32) of the wrong class a classifier confuses it with."""
    T = load_templates(template_set)
    q = T.quaternions_wxyz
    rot_dist = np.degrees(2.0 * np.arccos(np.clip(np.abs(q @ q.T), 0.0, 1.0)))
    t = T.translations_habitat
    trans_dist = np.linalg.norm(t[:, None, :] - t[None, :, :], axis=-1)
    out = []
    for dist, scale in ((rot_dist, rotation_confusion_deg), (trans_dist, translation_confusion_m)):
        w = np.exp(-dist / scale) if np.isfinite(scale) else np.ones_like(dist)
        np.fill_diagonal(w, 0.0)
        cdf = np.cumsum(w / w.sum(axis=1, keepdims=True), axis=1)
        cdf[:, -1] = 1.0
        cdf.flags.writeable = False
        out.append(cdf)
    return tuple(out)


@dataclass(frozen=True)
class TemplateInit:
    """A simulated SparsePlanes pose classifier (see the module docstring).

    template_set: "mp3d" or "scannet"; rotation_accuracy, translation_accuracy: top-1 accuracy in
    [0, 1] against the GT's nearest template; rotation_confusion_deg, translation_confusion_m: length
    scales (> 0, inf for uniform) of the wrong-class distribution; logit_noise (> 0) and
    gt_logit_bonus (>= 0) shape the probability vectors.
    """

    template_set: str = "mp3d"
    rotation_accuracy: float = 0.68
    translation_accuracy: float = 0.5
    rotation_confusion_deg: float = 150.0
    translation_confusion_m: float = 1.0
    logit_noise: float = 1.0
    gt_logit_bonus: float = 2.0

    def __post_init__(self):
        if self.template_set not in TEMPLATE_SETS:
            raise ValueError(f"template_set: expected one of {TEMPLATE_SETS}, got {self.template_set!r}")
        _knobs.probability(self.rotation_accuracy, "rotation_accuracy")
        _knobs.probability(self.translation_accuracy, "translation_accuracy")
        for name in ("rotation_confusion_deg", "translation_confusion_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and v > 0 and not np.isnan(v)):
                raise ValueError(f"{name}: expected a positive number or inf, got {v!r}")
        _knobs.positive(self.logit_noise, "logit_noise")
        _knobs.nonneg(self.gt_logit_bonus, "gt_logit_bonus")

    @classmethod
    def preset(cls, name: str) -> TemplateInit:
        """The classifier calibrated for "mp3d" or "scannet" (``TEMPLATE_PRESETS``)."""
        if name not in TEMPLATE_PRESETS:
            raise ValueError(f"name: expected one of {sorted(TEMPLATE_PRESETS)}, got {name!r}")
        return TEMPLATE_PRESETS[name]

    def sample(self, gt: Pose, rng) -> InitialPose:
        """Top-1 template pose and the (rotation, translation) probabilities for the GT poses ``gt`` (...)."""
        gt = _gt_pose(gt)
        _knobs.generator(rng)
        templates = load_templates(self.template_set)
        gt_rot, gt_trans = templates.classify(gt)
        cdfs = _confusion_cdfs(self.template_set, float(self.rotation_confusion_deg), float(self.translation_confusion_m))
        probs, top = [], []
        for gt_class, accuracy, cdf in ((gt_rot, self.rotation_accuracy, cdfs[0]),
                                        (gt_trans, self.translation_accuracy, cdfs[1])):
            p, k = self._classify(np.asarray(gt_class), accuracy, cdf, rng)
            probs.append(p)
            top.append(k)
        R_table, t_table = _template_tables(self.template_set)
        return InitialPose(Pose.trusted(R_table[top[0]], t_table[top[1]]), tuple(probs), tuple(top))  # template poses

    def _classify(self, gt_class: np.ndarray, accuracy: float, cdf: np.ndarray, rng):
        shape, K = gt_class.shape, cdf.shape[0]
        correct = rng.random(shape) < accuracy
        # The first class whose cumulative weight exceeds u; the GT's own class has weight 0.
        wrong = np.sum(cdf[gt_class] <= rng.random(shape)[..., None], axis=-1)
        winner = np.where(correct, gt_class, wrong)
        z = self.logit_noise * rng.standard_normal(shape + (K,))
        onehot_gt = np.arange(K) == gt_class[..., None]
        z = z + self.gt_logit_bonus * onehot_gt
        is_winner = np.arange(K) == winner[..., None]
        runner_up = np.max(np.where(is_winner, -np.inf, z), axis=-1)
        margin = self.logit_noise * np.abs(rng.standard_normal(shape))
        z = np.where(is_winner, (runner_up + margin)[..., None], z)
        return softmax(z, axis=-1), winner.astype(np.int64)


@dataclass(frozen=True)
class IdentityInit:
    """The identity initial pose (R = I, t = 0); draws nothing from the generator."""

    def sample(self, gt: Pose, rng) -> InitialPose:
        """Identity poses of ``gt``'s batch shape."""
        gt = _gt_pose(gt)
        _knobs.generator(rng)
        return InitialPose(Pose.identity(gt.shape))


#: The paper's regression initialiser (DESIGN.md realism targets): MP3D rotation median 11.16 deg,
#: log-sigma 1.145, translation median 0.69 m, log-sigma 0.947; ScanNet 14.68 deg, 1.095, 0.48 m, 0.900.
REGRESSION_PRESETS = {
    "mp3d": RegressionInit(11.16, 1.145, 0.69, 0.947),
    "scannet": RegressionInit(14.68, 1.095, 0.48, 0.900),
}

#: Calibrated classifiers; accuracies are top-1 against the GT's nearest template. On 20,000 GT poses
#: drawn around the templates (module docstring; MP3D jittered by yaw and horizontally) they give
#: translation median / mean / share <= 0.5 m and rotation median / mean / share <= 15 deg of
#: MP3D 0.98 m / 1.42 m / 21 % and 4.1 / 24.4 deg / 71 % (paper's Cls. Top-1: 0.90 / 1.40 / 21.1 %,
#: 7.65 / 24.57 / 71.7 %) and ScanNet 0.60 / 0.85 / 44 %, 14.7 / 34.0 / 50 % (paper: 0.56 / 0.83 /
#: 43.9 %, 15.21 / 33.16 / 49.5 %). The MP3D rotation median is lower than the paper's because that
#: jitter under-spreads the clusters; means and threshold shares are what the accuracies were fitted to.
TEMPLATE_PRESETS = {
    "mp3d": TemplateInit("mp3d", rotation_accuracy=0.68, translation_accuracy=0.5,
                         rotation_confusion_deg=150.0, translation_confusion_m=1.0),
    "scannet": TemplateInit("scannet", rotation_accuracy=0.53, translation_accuracy=0.38,
                            rotation_confusion_deg=150.0, translation_confusion_m=1.0),
}
