"""Depth-image geometry: lifting pixels, fitting planes to labelled points, and depth agreement of poses.

Convention: OpenCV camera frames, metres, z-depth; pixel (u, v) is the centre of column u, row v;
poses ``cam2_from_cam1`` (X2 = R X1 + t); planes ``n . X = d`` with d > 0 (n from the camera to the plane).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["lift_depth", "pixel_rays_grid", "fit_labelled_planes", "depth_agreement"]


@lru_cache(maxsize=16)
def _rays(K_bytes: bytes, H: int, W: int, stride: int) -> np.ndarray:
    K = np.frombuffer(K_bytes).reshape(3, 3)
    v, u = np.mgrid[0:H:stride, 0:W:stride].astype(np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    rays = np.stack([x, y, np.ones_like(x)], axis=-1)
    rays.flags.writeable = False
    return rays


def pixel_rays_grid(K: np.ndarray, H: int, W: int, stride: int = 1) -> np.ndarray:
    """Rays (h, w, 3) with z = 1 through every ``stride``-th pixel of an (H, W) image: K^-1 [u, v, 1] (cached)."""
    return _rays(np.ascontiguousarray(K, dtype=np.float64).tobytes(), int(H), int(W), int(stride))


def lift_depth(depth: np.ndarray, K: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Camera points (h, w, 3) of every ``stride``-th pixel (rows and columns from 0) and valid (h, w),
    True where the depth is positive: X = z K^-1 [u, v, 1]."""
    z = depth[::stride, ::stride]
    return pixel_rays_grid(K, *depth.shape, stride) * z[..., None], z > 0


def fit_labelled_planes(points: np.ndarray, labels: np.ndarray, count: int):
    """Least-squares planes of the points of each label 0 .. count - 1 (labels < 0 are ignored).

    points: (N, 3); labels: (N,) int. Returns (normals (count, 3), offsets (count,), sizes (count,),
    rms (count,) the root-mean-square distance of a label's points to its plane); the normal is the
    least eigenvector of the points' covariance, oriented so the offset is >= 0. Labels with fewer
    than three points get the normal (0, 0, 1), offset 0 and size as counted.
    """
    keep = labels >= 0
    L, P = labels[keep], points[keep]
    sizes = np.bincount(L, minlength=count).astype(np.float64)
    n = np.maximum(sizes, 1.0)
    mean = np.stack([np.bincount(L, P[:, i], minlength=count) for i in range(3)], axis=1) / n[:, None]
    Q = P - mean[L]
    cov = np.empty((count, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(L, Q[:, i] * Q[:, j], minlength=count) / n
    w, V = np.linalg.eigh(cov)
    normals = V[:, :, 0]
    offsets = np.einsum("mi,mi->m", normals, mean)
    flip = offsets < 0
    normals[flip] *= -1.0
    offsets[flip] *= -1.0
    few = sizes < 3
    normals[few], offsets[few] = (0.0, 0.0, 1.0), 0.0
    return normals, offsets, sizes, np.sqrt(np.clip(w[:, 0], 0.0, None))


def depth_agreement(R: np.ndarray, t: np.ndarray, points1: np.ndarray, depth2: np.ndarray, K: np.ndarray,
                    abs_tol: float, rel_tol: float, violation_weight: float = 1.0) -> np.ndarray:
    """Depth consistency of candidate poses: view-1 points put onto view 2's depth minus
    ``violation_weight`` times those put in front of it, (B,) float.

    R: (B, 3, 3), t: (B, 3) candidate poses ``cam2_from_cam1``; points1: (P, 3) camera-1 points;
    depth2: (H, W) metres (0 = none); K: (3, 3) intrinsics of view 2. A point lands when it is in front
    of camera 2, inside the image, on a pixel with depth D; it agrees when ``|z - D| < abs_tol +
    rel_tol * z`` and violates free space when it is nearer than D by more than that (camera 2 would
    not see what it sees there); a point behind D is hidden and counts for nothing. The score rewards
    overlap as well as accuracy, and a pose that slides structures into the open is penalised.
    """
    H, W = depth2.shape
    # float32 is ample for pixel positions and centimetre tolerances, and halves the memory traffic.
    KR = (K @ R).astype(np.float32)
    Kt = (K @ t[..., None])[..., 0].astype(np.float32)
    Y = np.matmul(points1.astype(np.float32)[None], np.swapaxes(KR, 1, 2)) + Kt[:, None, :]
    z = Y[..., 2]
    front = z > 1e-3
    zs = np.where(front, z, np.float32(1.0))
    u = np.rint(Y[..., 0] / zs)
    v = np.rint(Y[..., 1] / zs)
    inside = front & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    flat = np.where(inside, v * W + u, 0).astype(np.int64)
    D = depth2.astype(np.float32, copy=False).ravel()[flat]
    tol = abs_tol + rel_tol * z
    seen = inside & (D > 0)
    agree = seen & (np.abs(D - z) < tol)
    in_front = seen & (z < D - tol)  # it would hide what camera 2 sees there: free-space violation
    return agree.sum(axis=1) - violation_weight * in_front.sum(axis=1)
