"""Lifting pixels onto planes through the intrinsics, and the pixel-cell grid of a mask.

Convention: OpenCV camera frame (x right, y down, z forward), metres. Pixel coordinates are those of
the image K describes, integer coordinates at pixel centres (SparsePlanes lifts integer pixels with no
half-pixel offset, research/baselines.md section 0): the ray of pixel (u, v) is ``r = K^-1 [u, v, 1]``
and it meets the plane ``n . X = d`` at ``X = d / (n . r) r``, in front of the camera when that
depth ``d / (n . r)`` is positive. A mask of another size (W_m, H_m) covers the field of view of the
K image (of ``image_size``): its pixels are lifted with ``planegeom.camera.scale_intrinsics``.
"""

from __future__ import annotations

import numpy as np

from .. import validate
from ..camera import scale_intrinsics

__all__ = ["lift_pixels", "mask_pixels", "mask_intrinsics", "mask_cells", "cell_corners"]


def lift_pixels(pixels, normal, offset, K) -> tuple[np.ndarray, np.ndarray]:
    """3D points (N, 3) where the rays of pixels (N, 2) (u, v) meet the plane ``n . X = d``.

    normal: (3,) unit or (N, 3); offset: scalar or (N,), metres, either sign; K: (3, 3). Returns
    (points (N, 3), valid (N,) bool): valid where the ray meets the plane in front of the camera at a
    finite depth; the other rows are NaN. Every valid point satisfies ``n . X = d`` and projects back
    to its pixel (``K X ~ [u, v, 1]``).
    """
    px = validate.as_float(pixels, "pixels", trailing=(2,))
    if px.ndim != 2:
        raise ValueError(f"pixels: expected shape (N, 2), got {px.shape}")
    n = validate.unit_vectors(normal, "normal")
    d = validate.as_float(offset, "offset")
    if n.ndim not in (1, 2) or (n.ndim == 2 and n.shape[0] != px.shape[0]):
        raise ValueError(f"normal: expected shape (3,) or ({px.shape[0]}, 3), got {n.shape}")
    if d.ndim > 1 or (d.ndim == 1 and d.shape[0] != px.shape[0]):
        raise ValueError(f"offset: expected a scalar or shape ({px.shape[0]},), got {d.shape}")
    K = validate.intrinsics(K)
    rays = np.concatenate([px, np.ones((len(px), 1))], axis=1) @ np.linalg.inv(K).T
    return _lift(rays, n, d)


def _lift(rays: np.ndarray, n: np.ndarray, d) -> tuple[np.ndarray, np.ndarray]:
    """Points and validity of rays (N, 3) (z = 1) on the plane n (3,) or (N, 3), d scalar or (N,)."""
    slope = rays @ n if n.ndim == 1 else np.einsum("ki,ki->k", rays, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.asarray(d) / slope
    valid = np.isfinite(depth) & (depth > 0)
    points = np.where(valid[:, None], rays * np.where(valid, depth, 0.0)[:, None], np.nan)
    return points, valid


def mask_pixels(mask) -> np.ndarray:
    """(N, 2) float coordinates (u, v) = (column, row) of the True pixels of a bool mask (H, W), row-major."""
    m = np.asarray(mask)
    if m.dtype != np.bool_ or m.ndim != 2:
        raise ValueError(f"mask: expected a bool mask (H, W), got {m.dtype} {m.shape}")
    rows, cols = np.nonzero(m)
    return np.stack([cols, rows], axis=1).astype(np.float64)


def mask_intrinsics(K, mask_size, image_size) -> np.ndarray:
    """Intrinsics (3, 3) of a mask of ``mask_size`` = (W_m, H_m) covering the field of view of the image
    of ``image_size`` = (W, H) that K describes."""
    return scale_intrinsics(K, mask_size, k_size=image_size)


def mask_cells(mask, cell: int) -> np.ndarray:
    """The cells of ``cell`` x ``cell`` pixels (the last row and column of cells may be smaller) that a
    bool mask (H, W) covers at least half of: (ceil(H / cell), ceil(W / cell)) bool. cell = 1 is the mask."""
    m = np.asarray(mask)
    if m.dtype != np.bool_ or m.ndim != 2:
        raise ValueError(f"mask: expected a bool mask (H, W), got {m.dtype} {m.shape}")
    c = validate.integer(cell, "cell", minimum=1)
    if c == 1:
        return m.copy()
    H, W = m.shape
    Hc, Wc = -(-H // c), -(-W // c)
    padded = np.zeros((Hc * c, Wc * c), bool)
    padded[:H, :W] = m
    real = np.zeros_like(padded)
    real[:H, :W] = True
    covered = padded.reshape(Hc, c, Wc, c).sum(axis=(1, 3))
    area = real.reshape(Hc, c, Wc, c).sum(axis=(1, 3))
    return 2 * covered >= area


def cell_corners(shape, cell: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates of the corners of the cells of a mask of ``shape`` = (H, W): (x (Wc + 1,),
    y (Hc + 1,)), at pixel edges (half-integers), the last clipped to the image border."""
    H, W = (validate.integer(s, "shape", minimum=1) for s in shape)
    c = validate.integer(cell, "cell", minimum=1)
    x = np.minimum(np.arange(-(-W // c) + 1) * c, W) - 0.5
    y = np.minimum(np.arange(-(-H // c) + 1) * c, H) - 0.5
    return x.astype(np.float64), y.astype(np.float64)
