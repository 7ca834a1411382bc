"""Plain numpy formulations of the compiled kernels (``planegeom.synth._compiled``), whole-array and
unoptimised, for the tests to check the kernels against element by element."""

import numpy as np

from planegeom.synth.scene import _box_frames
from planegeom.camera import pixel_rays


def inside_polygon(xy: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Crossing-number test of points (..., 2) against a polygon (K, 2) (boundary points: either side)."""
    x, y = xy[..., 0], xy[..., 1]
    inside = np.zeros(x.shape, dtype=bool)
    for (x0, y0), (x1, y1) in zip(ring, np.roll(ring, -1, axis=0)):
        straddles = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= straddles & (x < x_cross)
    return inside


def distance_to_boundary(xy: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Distance (...,) from points (..., 2) to the nearest edge of a polygon (K, 2)."""
    best = np.full(xy.shape[:-1], np.inf)
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        ab = b - a
        s = np.clip(((xy - a) @ ab) / (ab @ ab), 0.0, 1.0)
        np.minimum(best, np.linalg.norm(xy - (a + s[..., None] * ab), axis=-1), out=best)
    return best


def box_signed_distance(X: np.ndarray, corners: np.ndarray, heights) -> np.ndarray:
    """Signed distances (..., F) from points (..., 3) to solid boxes over rectangles corners (F, 4, 2)
    with heights (F,), z from 0 to the height (negative inside)."""
    centres, axes, half = _box_frames(np.asarray(corners, dtype=np.float64), np.atleast_1d(np.asarray(heights, float)))
    rel = X[..., None, :2] - centres                                        # (..., F, 2)
    local = np.concatenate([np.einsum("...fi,fki->...fk", rel, axes), (X[..., None, 2] - half[:, 2])[..., None]], -1)
    q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def free_space(scene, X: np.ndarray, margin: float) -> np.ndarray:
    """``Scene.free_space`` with every test on every point."""
    free = inside_polygon(X[:, :2], scene.footprint) & (distance_to_boundary(X[:, :2], scene.footprint) >= margin)
    free &= (X[:, 2] >= margin) & (X[:, 2] <= scene.ceiling_height - margin)
    if len(scene.furniture_heights):
        free &= np.all(box_signed_distance(X, scene.furniture_boxes, scene.furniture_heights) >= margin, axis=-1)
    return free


def seen_counts(depth_a, depth_b, R, t, K, W, H, rel_tol=0.03, abs_tol=0.02) -> np.ndarray:
    """(n,) pixels of images a (n, H * W) whose surface point image b sees (``image_overlap``'s test),
    with R, t (n, 3, 3), (n, 3) camera b from camera a."""
    rays = pixel_rays(K, (W, H)).reshape(-1, 3)
    ok = np.isfinite(depth_a)
    Y = (rays @ np.swapaxes(R, -1, -2)) * np.where(ok, depth_a, 0.0)[..., None] + t[:, None, :]
    z = Y[..., 2]
    front = ok & (z > 1e-6)
    z = np.where(front, z, 1.0)
    col = np.rint(K[0, 0] * Y[..., 0] / z + K[0, 2])
    row = np.rint(K[1, 1] * Y[..., 1] / z + K[1, 2])
    inside = front & (col >= 0) & (col < W) & (row >= 0) & (row < H)
    pixel = np.where(inside, row * W + col, 0.0).astype(np.int64)
    zb = np.take_along_axis(depth_b, pixel, axis=1)
    return np.count_nonzero(inside & (np.abs(zb - z) <= rel_tol * z + abs_tol), axis=1)


def hit_depths(pid, cam, height, m, P) -> tuple[np.ndarray, np.ndarray]:
    """(depth, valid) of ``_compiled.hit_depths`` for pid (B, N), cam (B or 1, N, 3), height (B * P,),
    m (3, B * P)."""
    B = pid.shape[0]
    flat = np.arange(B)[:, None] * P + np.maximum(pid, 0)
    h = height[flat]
    slope = m[0][flat] * cam[..., 0] + m[1][flat] * cam[..., 1] + m[2][flat]
    valid = (pid >= 0) & (h > 0) & (slope < 0)
    depth = np.full(pid.shape, np.inf)
    np.divide(-h, slope, out=depth, where=valid)
    return depth, valid


def plane_pixel_counts(pid: np.ndarray, Q: int) -> np.ndarray:
    """(n, Q) counts of plane ids 0 .. Q - 1 in each row of pid (n, N) (-1: no plane)."""
    return np.stack([np.bincount(row[row >= 0], minlength=Q)[:Q] for row in pid]).reshape(len(pid), Q)


def common_indices(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, 2) rows (i, j) with a[i] == b[j], ascending, for ascending distinct ids a, b."""
    common = np.intersect1d(a, b)
    return np.stack([np.searchsorted(a, common), np.searchsorted(b, common)], 1).astype(np.int64)


def fragment_mask(parent: np.ndarray, k: int, phi: float) -> np.ndarray:
    """``_compiled.fragment_mask`` with the line through the k-th set pixel at angle phi."""
    y, x = divmod(int(np.flatnonzero(parent)[k]), parent.shape[1])
    rows, cols = np.arange(parent.shape[0])[:, None], np.arange(parent.shape[1])[None, :]
    return parent & ((cols - x) * np.cos(phi) + (rows - y) * np.sin(phi) >= 0)


def cannot_overlap(R1, t1, R2, t2, K, W, H, box, margin_px=1.0, margin_m=0.01) -> np.ndarray:
    """(n,) ``views_cannot_overlap`` of cameras (n, 3, 3), (n, 3) each: both ways, camera a's pyramid
    (apex and its corner rays cut at the box's farthest z-depth) has all five corners outside one face
    plane of camera b's image pyramid."""
    corners = np.stack(np.meshgrid(*box.T, indexing="ij"), axis=-1).reshape(8, 3)
    px = np.array([[0.0, 0.0, 1.0], [W - 1.0, 0.0, 1.0], [0.0, H - 1.0, 1.0], [W - 1.0, H - 1.0, 1.0]])
    rays = px @ np.linalg.inv(K).T

    def outside(Ra, ta, Rb, tb):
        zmax = np.maximum(np.einsum("bk,ck->bc", Ra[:, :, 2], corners).max(axis=1)
                          - np.einsum("bk,bk->b", Ra[:, :, 2], ta) + margin_m, 0.0)
        ends = np.concatenate([np.zeros((len(ta), 1, 3)), rays[None] * zmax[:, None, None]], axis=1)
        world = np.einsum("bij,bvj->bvi", Ra, ends) + ta[:, None]
        p = np.einsum("ij,bvj->bvi", K, np.einsum("bji,bvj->bvi", Rb, world - tb[:, None]))
        u, v, z = p[..., 0], p[..., 1], p[..., 2]
        lo_u, hi_u, lo_v, hi_v = -0.5 - margin_px, W - 0.5 + margin_px, -0.5 - margin_px, H - 0.5 + margin_px
        return ((z < 0).all(1) | (u < lo_u * z).all(1) | (u > hi_u * z).all(1)
                | (v < lo_v * z).all(1) | (v > hi_v * z).all(1))

    return outside(R1, t1, R2, t2) & outside(R2, t2, R1, t1)
