"""Planes in a camera frame: the ``PlaneSet`` container, warping between views, rank of a normal set.

Convention: a plane is a unit normal n (3,) and an offset d with ``{X : n . X = d}`` in the camera's
OpenCV frame (metres). Observed planes have d > 0, so n points from the camera towards the plane.
Warping view-1 planes into view 2 under ``cam2_from_cam1 = (R, t)`` gives ``n' = R n`` and
``d' = d + n' . t``; a warped offset is negative when view 2 sees the plane from the other side,
and stays signed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import validate
from . import _kernels as kern

__all__ = ["PlaneSet", "warp_planes", "canonical_planes", "normal_rank", "DEFAULT_RANK_TOL"]

#: Relative singular-value threshold of the normal rank: the rank statistic of real Matterport3D
#: pairs (6 % / 35 % / 59 % rank 1 / 2 / 3) is computed with it. Two unit normals at angle a have
#: singular values in ratio tan(a / 2), so 0.05 separates normals closer than about 5.7 degrees.
DEFAULT_RANK_TOL = 0.05


@dataclass(frozen=True, eq=False)
class PlaneSet:
    """Planes of one view (or a batch of views).

    normals: (..., M, 3) unit normals; offsets: (..., M) positive offsets in metres;
    masks: optional (..., M, H, W) bool, the image region of each plane;
    embeddings: optional (..., M, D) appearance embeddings.
    """

    normals: np.ndarray
    offsets: np.ndarray
    masks: np.ndarray | None = None
    embeddings: np.ndarray | None = None

    def __post_init__(self):
        n = validate.unit_vectors(self.normals, "normals")
        if n.ndim < 2:
            raise ValueError(f"normals: expected shape (..., M, 3), got {n.shape}")
        d = validate.positive(self.offsets, "offsets")
        if d.shape != n.shape[:-1]:
            raise ValueError(f"offsets: expected shape {n.shape[:-1]} to match normals, got {d.shape}")
        object.__setattr__(self, "normals", _frozen(n))
        object.__setattr__(self, "offsets", _frozen(d))
        if self.masks is not None:
            m = np.asarray(self.masks)
            if m.dtype != np.bool_ or m.ndim != n.ndim + 1 or m.shape[: n.ndim - 1] != n.shape[:-1]:
                raise ValueError(f"masks: expected bool (..., M, H, W) with (..., M) = {n.shape[:-1]}, got {m.dtype} {m.shape}")
            object.__setattr__(self, "masks", _frozen(m))
        if self.embeddings is not None:
            e = validate.as_float(self.embeddings, "embeddings", min_ndim=2)
            if e.shape[:-1] != n.shape[:-1]:
                raise ValueError(f"embeddings: expected shape {n.shape[:-1]} + (D,), got {e.shape}")
            object.__setattr__(self, "embeddings", _frozen(e))

    @classmethod
    def trusted(cls, normals: np.ndarray, offsets: np.ndarray, masks: np.ndarray | None = None,
                 embeddings: np.ndarray | None = None) -> "PlaneSet":
        """A PlaneSet of float64 arrays the library computed and owns (unit normals, positive offsets,
        matching shapes), made read-only in place: no checks, no copies (the synthetic pair loop)."""
        return validate.unchecked(cls, normals=normals, offsets=offsets, masks=masks, embeddings=embeddings)

    def __len__(self) -> int:
        """Number of planes M."""
        return self.normals.shape[-2]

    @classmethod
    def from_nd(cls, p, **extra) -> "PlaneSet":
        """Planes from offset-scaled normals p = n * d, (..., M, 3) (the official and SparsePlanes form)."""
        from .adapters import planes_from_nd

        n, d = planes_from_nd(p)
        return cls(n, d, **extra)

    def to_nd(self) -> np.ndarray:
        """Offset-scaled normals n * d, (..., M, 3)."""
        return self.normals * self.offsets[..., None]

    def take(self, index) -> "PlaneSet":
        """The planes at ``index`` along the plane axis (an index array or a boolean mask), unbatched sets only."""
        if self.normals.ndim != 2:
            raise ValueError("take: only defined for an unbatched PlaneSet (normals of shape (M, 3))")
        idx = np.asarray(index)
        return PlaneSet(
            self.normals[idx],
            self.offsets[idx],
            None if self.masks is None else self.masks[idx],
            None if self.embeddings is None else self.embeddings[idx],
        )


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


def warp_planes(normals, offsets, R, t):
    """Express view-1 planes in view 2: ``n' = R n``, ``d' = d + n' . t`` (signed).

    normals: (..., M, 3) unit; offsets: (..., M) metres, any sign (warping is exact for signed
    offsets, so a warp followed by the inverse warp returns the input); R: (..., 3, 3) and
    t: (..., 3) the pose ``cam2_from_cam1``. Leading shapes broadcast. Returns (normals, offsets),
    shapes (..., M, 3) and (..., M).
    """
    n = validate.unit_vectors(normals, "normals")
    if n.ndim < 2:
        raise ValueError(f"normals: expected shape (..., M, 3), got {n.shape}")
    d = validate.as_float(offsets, "offsets")
    if d.ndim < 1 or d.shape[-1] != n.shape[-2]:
        raise ValueError(f"offsets: expected shape (..., {n.shape[-2]}) to match normals {n.shape}, got {d.shape}")
    R = validate.rotations(R, "R")
    t = validate.as_float(t, "t", trailing=(3,))
    lead = validate.lead_shape(normals=(n, 2), offsets=(d, 1), R=(R, 2), t=(t, 1))
    M = n.shape[-2]
    Rk = kern.mat_in(kern.flat(R, lead, (3, 3)))[:, :, None, :]
    n2 = kern.matvec(Rk, kern.vec_in(kern.flat(n, lead, (M, 3))))
    d2 = kern.scal_in(kern.flat(d, lead, (M,))) + kern.dot(n2, kern.vec_in(kern.flat(t, lead, (3,)))[:, None, :])
    return kern.vec_out(n2).reshape(lead + (M, 3)), kern.scal_out(d2).reshape(lead + (M,))


def canonical_planes(normals, offsets):
    """Flip planes with negative offset to the equivalent (-n, -d), so that every offset is >= 0.

    normals: (..., M, 3); offsets: (..., M), signed. Returns (normals, offsets) of the same shapes.
    """
    n = validate.unit_vectors(normals, "normals")
    d = validate.as_float(offsets, "offsets")
    if d.shape != n.shape[:-1]:
        raise ValueError(f"offsets: expected shape {n.shape[:-1]}, got {d.shape}")
    s = np.where(d < 0, -1.0, 1.0)
    return n * s[..., None], d * s


def _observed(sv: np.ndarray, tol: float) -> np.ndarray:
    """Which of the descending singular values sv (..., k) count: above tol * sigma_max (and > 0)."""
    return (sv > tol * sv[..., :1]) & (sv[..., :1] > 0)


def _normal_rank(n: np.ndarray, w: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    G = kern.ordered_matsum(w, n, n)
    lam = np.linalg.eigvalsh(G)[..., ::-1]
    sv = np.sqrt(np.clip(lam, 0.0, None))
    return _observed(sv, tol).sum(axis=-1), sv


def normal_rank(normals, weights=None, valid=None, tol: float = DEFAULT_RANK_TOL) -> np.ndarray:
    """Numerical rank (0..3) of a set of plane normals.

    normals: (..., M, 3) unit; weights: (..., M) non-negative; valid: (..., M) bool.
    The rank counts singular values of the stacked, sqrt(weight)-scaled normals above
    ``tol * sigma_max``. Rank 3 fixes the translation from plane offsets, rank 2 leaves one
    direction free, rank 1 two directions (and the rotation about the normal).
    """
    n = validate.unit_vectors(normals, "normals")
    if n.ndim < 2:
        raise ValueError(f"normals: expected shape (..., M, 3), got {n.shape}")
    w = np.ones(n.shape[:-1]) if weights is None else validate.weights(weights, "weights", n.shape[:-1])
    if valid is not None:
        w = np.where(validate.mask(valid, "valid", n.shape[:-1]), w, 0.0)
    tol = validate.finite_scalar(tol, "tol", positive_only=True)
    return _normal_rank(n, w, tol)[0]
