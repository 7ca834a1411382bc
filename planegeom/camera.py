"""Camera constants and pixel geometry: the Matterport3D-like intrinsics, the MP3D up axis, rescaled
intrinsics and the rays of pixel centres.

Convention: OpenCV camera frame (x right, y down, z forward), metres; pixel (u, v) is the centre of
column u, row v (integer coordinates, as SparsePlanes lifts pixels); K maps camera points to pixels,
``[u, v, 1] ~ K X``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import validate

__all__ = ["MP3D_K", "MP3D_IMAGE_SIZE", "MP3D_UP_AXIS", "scale_intrinsics", "pixel_rays"]

#: Matterport3D-like intrinsics: 640 x 480, f = 517.97, principal point (320, 240).
MP3D_K = np.array([[517.97, 0.0, 320.0], [0.0, 517.97, 240.0], [0.0, 0.0, 1.0]])
MP3D_K.flags.writeable = False

#: (W, H) of the images ``MP3D_K`` describes.
MP3D_IMAGE_SIZE = (640, 480)

#: World up in the OpenCV frame of an MP3D camera (pitch -11°, no roll): every MP3D relative rotation
#: is a yaw about this axis (research/baselines.md, "MP3D camera geometry").
MP3D_UP_AXIS = (0.0, -float(np.cos(np.radians(11.0))), -float(np.sin(np.radians(11.0))))


def scale_intrinsics(K, size, k_size=MP3D_IMAGE_SIZE) -> np.ndarray:
    """Intrinsics (3, 3) of an image of ``size`` = (W, H) covering the field of view of the
    ``k_size`` image described by K: ``K' = S K`` with ``S = [[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2],
    [0, 0, 1]]``, sx = W / W_K, sy = H / H_K (pixel centres at integer coordinates in both)."""
    K = validate.intrinsics(K)
    (W, H), (WK, HK) = validate.image_size(size), validate.image_size(k_size, "k_size")
    sx, sy = W / WK, H / HK
    S = np.array([[sx, 0.0, (sx - 1) / 2], [0.0, sy, (sy - 1) / 2], [0.0, 0.0, 1.0]])
    return S @ K


def pixel_rays(K, size) -> np.ndarray:
    """(H, W, 3) rays K⁻¹ [u, v, 1] of every pixel centre of an image of ``size`` = (W, H) (z = 1, so a
    depth scales them to points). Read-only: the rays of the last 16 (K, size) are kept and shared."""
    K = validate.intrinsics(K)
    W, H = validate.image_size(size)
    return _pixel_rays(K.tobytes(), W, H)


@lru_cache(maxsize=16)
def _pixel_rays(K_bytes: bytes, W: int, H: int) -> np.ndarray:
    K = np.frombuffer(K_bytes).reshape(3, 3)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    rays.flags.writeable = False
    return rays
