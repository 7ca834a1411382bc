"""Random plane-correspondence problems with controlled noise and outliers (no rendering).

A quick, fully controlled test bed for solvers, refiners and micro-benchmarks. The indoor scenes of
the synthetic benchmark live elsewhere; here planes are random and independent.

Model, per pair: a ground-truth pose ``cam2_from_cam1`` with a uniform random rotation axis, an angle
uniform in [0, max_rotation_deg] and a translation with i.i.d. normal components (std
translation_std_m); M view-1 planes with uniform random normals and offsets uniform in
``offset_range_m``, transferred exactly into view 2 (planes seen from behind in view 2 are redrawn);
then each correspondence is an outlier with probability ``outlier_ratio`` (its view-2 plane replaced
by an unrelated random plane); every observed normal is rotated by a random angle ~ |N(0,
normal_noise_deg)| about a random axis orthogonal to it and every offset gets N(0, offset_noise_m)
noise (kept above ``min_offset_m``). The initial pose is the ground truth rotated by |N(0,
init_rot_noise_deg)| about a random axis and translated by N(0, init_trans_noise_m) per component.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .. import validate
from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem

__all__ = ["RandomPairsConfig", "RandomPairs", "random_pairs"]


@dataclass(frozen=True)
class RandomPairsConfig:
    """Knobs of ``random_pairs`` (see the module docstring). Angles in degrees, lengths in metres."""

    num_planes: int = 8
    max_rotation_deg: float = 60.0
    translation_std_m: float = 1.5
    offset_range_m: tuple[float, float] = (0.5, 5.0)
    normal_noise_deg: float = 0.0
    offset_noise_m: float = 0.0
    outlier_ratio: float = 0.0
    init_rot_noise_deg: float = 10.0
    init_trans_noise_m: float = 0.5
    min_offset_m: float = 0.05

    def __post_init__(self):
        validate.integer(self.num_planes, "num_planes", minimum=0)
        for name in ("max_rotation_deg", "translation_std_m", "normal_noise_deg", "offset_noise_m",
                     "init_rot_noise_deg", "init_trans_noise_m"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        lo, hi = (validate.finite_scalar(x, "offset_range_m", positive_only=True) for x in self.offset_range_m)
        if lo >= hi:
            raise ValueError(f"offset_range_m: expected (low, high) with low < high, got {self.offset_range_m}")
        r = validate.finite_scalar(self.outlier_ratio, "outlier_ratio", nonneg=True)
        if r > 1:
            raise ValueError(f"outlier_ratio: expected a value in [0, 1], got {r}")
        validate.finite_scalar(self.min_offset_m, "min_offset_m", positive_only=True)


@dataclass(frozen=True, eq=False)
class RandomPairs:
    """A batch of B problems with M correspondences each.

    R_gt (B, 3, 3), t_gt (B, 3): true ``cam2_from_cam1``; n1, n2 (B, M, 3), d1, d2 (B, M): observed
    correspondences; outlier (B, M) bool; R0 (B, 3, 3), t0 (B, 3): initial pose.
    """

    R_gt: np.ndarray
    t_gt: np.ndarray
    n1: np.ndarray
    d1: np.ndarray
    n2: np.ndarray
    d2: np.ndarray
    outlier: np.ndarray
    R0: np.ndarray
    t0: np.ndarray

    def __len__(self) -> int:
        return self.t_gt.shape[0]

    def problems(self) -> list[PairProblem]:
        """The pairs as ``PairProblem``s (match i pairs plane i of view 1 with plane i of view 2)."""
        M = self.n1.shape[1]
        matches = np.stack([np.arange(M), np.arange(M)], axis=1)
        return [PairProblem(PlaneSet(self.n1[b], self.d1[b]), PlaneSet(self.n2[b], self.d2[b]), matches,
                            Pose(self.R0[b], self.t0[b])) for b in range(len(self))]


def _unit(rng, shape) -> np.ndarray:
    v = rng.standard_normal(shape + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotations(rng, n: int, max_angle_deg: float) -> np.ndarray:
    axis = _unit(rng, (n,))
    angle = np.radians(rng.uniform(0.0, max_angle_deg, n))
    return Rotation.from_rotvec(axis * angle[:, None]).as_matrix()


def _perturb_rotation(rng, R: np.ndarray, sigma_deg: float) -> np.ndarray:
    n = R.shape[0]
    angle = np.radians(np.abs(rng.normal(0.0, sigma_deg, n)))
    return Rotation.from_rotvec(_unit(rng, (n,)) * angle[:, None]).as_matrix() @ R


def _perturb_normals(rng, n: np.ndarray, sigma_deg: float) -> np.ndarray:
    if sigma_deg == 0:
        return n
    axis = np.cross(n, _unit(rng, n.shape[:-1]))
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    while np.any(norm < 1e-6):  # a draw (almost) parallel to n: draw again for those
        redo = norm[..., 0] < 1e-6
        axis[redo] = np.cross(n[redo], _unit(rng, (int(redo.sum()),)))
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis /= norm
    angle = np.radians(np.abs(rng.normal(0.0, sigma_deg, n.shape[:-1])))
    out = Rotation.from_rotvec((axis * angle[..., None]).reshape(-1, 3)).apply(n.reshape(-1, 3)).reshape(n.shape)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def random_pairs(num_pairs: int, config: RandomPairsConfig = RandomPairsConfig(), *, seed: int = 0) -> RandomPairs:
    """Draw ``num_pairs`` random problems; the same (num_pairs, config, seed) always gives the same bytes."""
    if isinstance(num_pairs, bool) or not isinstance(num_pairs, (int, np.integer)) or num_pairs < 1:
        raise ValueError(f"num_pairs: expected a positive integer, got {num_pairs!r}")
    if not isinstance(config, RandomPairsConfig):
        raise ValueError(f"config: expected RandomPairsConfig, got {type(config).__name__}")
    rng = np.random.default_rng(validate.integer(seed, "seed"))
    B, M, c = int(num_pairs), int(config.num_planes), config
    lo, hi = c.offset_range_m
    R = _rotations(rng, B, c.max_rotation_deg)
    t = rng.normal(0.0, c.translation_std_m, (B, 3))

    n1 = _unit(rng, (B, M))
    d1 = rng.uniform(lo, hi, (B, M))
    for _ in range(1000):
        n2 = n1 @ np.swapaxes(R, -1, -2)
        d2 = d1 + np.einsum("bmi,bi->bm", n2, t)
        bad = d2 < lo
        if not bad.any():
            break
        n1[bad] = _unit(rng, (int(bad.sum()),))
        d1[bad] = rng.uniform(lo, hi, int(bad.sum()))
    else:  # pragma: no cover - only with absurd translations
        raise ValueError("config: could not draw planes visible from both cameras; reduce translation_std_m")

    outlier = rng.random((B, M)) < c.outlier_ratio
    n2 = np.where(outlier[..., None], _unit(rng, (B, M)), n2)
    d2 = np.where(outlier, rng.uniform(lo, hi, (B, M)), d2)

    n1o = _perturb_normals(rng, n1, c.normal_noise_deg)
    n2o = _perturb_normals(rng, n2, c.normal_noise_deg)
    d1o = np.maximum(d1 + rng.normal(0.0, c.offset_noise_m, (B, M)), c.min_offset_m)
    d2o = np.maximum(d2 + rng.normal(0.0, c.offset_noise_m, (B, M)), c.min_offset_m)

    R0 = _perturb_rotation(rng, R, c.init_rot_noise_deg)
    t0 = t + rng.normal(0.0, c.init_trans_noise_m, (B, 3))
    return RandomPairs(R, t, n1o, d1o, n2o, d2o, outlier, R0, t0)
