"""The rigid-transform type ``Pose``: ``X_b = R @ X_a + t`` (a pose named ``b_from_a``).

Convention: OpenCV camera axes (x right, y down, z forward), metres. The relative pose of a view
pair is ``cam2_from_cam1``: a point of camera 1 expressed in camera 2 (the paper's "relative
camera pose of the first image"). Quaternions are (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import validate
from .rotations import matrix_to_quat_wxyz, quat_wxyz_to_matrix

__all__ = ["Pose"]


@dataclass(frozen=True, eq=False)
class Pose:
    """A batch of rigid transforms ``X_b = R @ X_a + t``.

    R: (..., 3, 3) rotations (orthonormal, det +1); t: (..., 3) translations in metres. The leading
    shapes must agree. Arrays are stored as read-only float64 copies.
    """

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = validate.rotations(self.R, "R").copy()
        t = validate.as_float(self.t, "t", trailing=(3,)).copy()
        if R.shape[:-2] != t.shape[:-1]:
            raise ValueError(f"R and t: batch shapes differ, {R.shape[:-2]} vs {t.shape[:-1]}")
        R.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    # construction -----------------------------------------------------------------------------
    @classmethod
    def trusted(cls, R: np.ndarray, t: np.ndarray) -> "Pose":
        """A Pose from float64 arrays the caller guarantees valid (outputs of the core's own solvers)."""
        self = object.__new__(cls)
        R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
        R.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        return self

    @classmethod
    def identity(cls, shape: tuple[int, ...] = ()) -> "Pose":
        """Identity transforms of batch shape ``shape``."""
        return cls(np.broadcast_to(np.eye(3), tuple(shape) + (3, 3)), np.zeros(tuple(shape) + (3,)))

    @classmethod
    def from_quat_wxyz(cls, q, t, *, normalize: bool = False) -> "Pose":
        """Pose from quaternions q (..., 4) in (w, x, y, z) order and translations t (..., 3)."""
        return cls(quat_wxyz_to_matrix(q, normalize=normalize), t)

    @classmethod
    def from_matrix(cls, T) -> "Pose":
        """Pose from homogeneous matrices T (..., 4, 4) whose last row is (0, 0, 0, 1)."""
        T = validate.as_float(T, "T", trailing=(4, 4))
        if np.any(np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) > 1e-9):
            raise ValueError("T: last row must be (0, 0, 0, 1)")
        return cls(T[..., :3, :3], T[..., :3, 3])

    # views --------------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape."""
        return self.t.shape[:-1]

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("len() of an unbatched Pose")
        return self.shape[0]

    def __getitem__(self, index) -> "Pose":
        if not self.shape:
            raise IndexError("an unbatched Pose cannot be indexed")
        index = index if isinstance(index, tuple) else (index,)
        # Entries of a validated batch are valid: no second check (it is on hot paths).
        return Pose.trusted(self.R[index + (slice(None), slice(None))], self.t[index + (slice(None),)])

    def __repr__(self) -> str:
        if not self.shape:
            return f"Pose(R={self.R.tolist()}, t={self.t.tolist()})"
        return f"Pose(shape={self.shape})"

    def as_quat_wxyz(self, *, canonical: bool = True) -> np.ndarray:
        """Quaternions (..., 4) in (w, x, y, z) order; ``canonical`` makes w >= 0."""
        return matrix_to_quat_wxyz(self.R, canonical=canonical)

    def as_matrix(self) -> np.ndarray:
        """Homogeneous matrices (..., 4, 4)."""
        T = np.zeros(self.shape + (4, 4))
        T[..., :3, :3] = self.R
        T[..., :3, 3] = self.t
        T[..., 3, 3] = 1.0
        return T

    # algebra ------------------------------------------------------------------------------------
    def inverse(self) -> "Pose":
        """``a_from_b`` for ``b_from_a``: R^T and -R^T t."""
        Rt = np.swapaxes(self.R, -1, -2)
        # The transpose of a validated rotation is one; no second check (it is on hot paths).
        return Pose.trusted(Rt, -np.einsum("...ij,...j->...i", Rt, self.t))

    def compose(self, other: "Pose") -> "Pose":
        """``c_from_a = c_from_b.compose(b_from_a)``: apply ``other`` first, then ``self``."""
        if not isinstance(other, Pose):
            raise ValueError(f"other: expected a Pose, got {type(other).__name__}")
        # Products of validated rotations are rotations to rounding; only the batch shapes need checking.
        R = self.R @ other.R
        return Pose.trusted(R, np.broadcast_to(np.einsum("...ij,...j->...i", self.R, other.t) + self.t, R.shape[:-1]))

    def apply(self, points) -> np.ndarray:
        """Transform points (..., N, 3) -> (..., N, 3); the pose's batch shape broadcasts with (...)."""
        X = validate.as_float(points, "points", trailing=(3,))
        if X.ndim < 2:
            raise ValueError(f"points: expected shape (..., N, 3), got {X.shape}")
        validate.lead_shape(points=(X, 2), pose=(self.t, 1))
        return X @ np.swapaxes(self.R, -1, -2) + self.t[..., None, :]
