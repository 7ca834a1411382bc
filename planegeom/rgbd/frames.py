"""RGB-D frames: a depth image in metres, an optional colour image and the intrinsics.

Convention: OpenCV camera frame (x right, y down, z forward), metres; depth is z-depth along the
optical axis, 0 where there is none; pixel (u, v) is the centre of column u, row v, so a pixel lifts
to ``z K^-1 [u, v, 1]``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .. import validate

__all__ = ["RGBDFrame", "read_depth_png", "read_colour", "read_frame"]


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """depth: (H, W) float64 metres, 0 = no depth; image: (H, W, 3) uint8 RGB or None; K: (3, 3)
    intrinsics of both images (the colour image registered to the depth); name: a label."""

    depth: np.ndarray
    K: np.ndarray
    image: np.ndarray | None = None
    name: str = ""

    def __post_init__(self):
        d = validate.as_float(self.depth, "depth")
        if d.ndim != 2 or d.size == 0:
            raise ValueError(f"depth: expected a non-empty (H, W) array, got shape {d.shape}")
        if np.any(d < 0):
            raise ValueError("depth: negative values (0 marks pixels without depth)")
        d = np.array(d)
        d.flags.writeable = False
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "K", validate.intrinsics(self.K))
        if self.image is not None:
            img = np.asarray(self.image)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[:2] != d.shape:
                raise ValueError(f"image: expected uint8 (H, W, 3) RGB with (H, W) = {d.shape}, got {img.dtype} {img.shape}")

    @property
    def size(self) -> tuple[int, int]:
        """(W, H)."""
        return self.depth.shape[1], self.depth.shape[0]


def read_depth_png(path, scale: float) -> np.ndarray:
    """(H, W) float64 metres from a 16-bit depth PNG storing ``metres * scale`` (1000 for millimetres, TUM's 5000)."""
    import cv2

    scale = validate.finite_scalar(scale, "scale", positive_only=True)
    raw = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"path: {os.fspath(path)!r} is not a readable image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f"path: {os.fspath(path)!r} is not a 16-bit one-channel depth PNG ({raw.dtype}, shape {raw.shape})")
    return raw.astype(np.float64) / scale


def read_colour(path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour image file."""
    import cv2

    img = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"path: {os.fspath(path)!r} is not a readable image")
    return np.ascontiguousarray(img[..., ::-1])


def read_frame(depth_path, image_path, K, depth_scale: float, name: str = "") -> RGBDFrame:
    """An ``RGBDFrame`` from a depth PNG (``read_depth_png``) and a colour image (or None)."""
    image = None if image_path is None else read_colour(image_path)
    return RGBDFrame(read_depth_png(depth_path, depth_scale), K, image, name)
