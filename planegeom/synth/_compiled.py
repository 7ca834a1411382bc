"""Compiled per-pixel and per-point loops of the synthetic generator (numba).

numpy evaluates these tests as a dozen or more passes over small temporary arrays, which costs more
than the arithmetic; one loop per element computes the same formulas. ``plane_pixel_counts`` and
``common_indices`` are exact integer work; ``seen_counts``, ``free_points`` and ``cannot_overlap``
give counts and flags, which a last-bit difference from numpy's summation order in a 3 x 3 product
could change only for a point exactly on a threshold; ``hit_depths`` and ``fragment_mask`` follow
numpy's own sequence of operations. ``tests/planegeom/synth/test_compiled.py`` checks each kernel element
by element against a plain numpy formulation (``tests/planegeom/numpy_reference.py``).

Everything here is private and unvalidated: callers check their inputs and pass contiguous float64
(or int64) arrays. Compiled code is cached on disk (numba's ``cache=True``), so a process loads it
instead of compiling it, after the first run.
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def seen_counts(depth_a, depth_b, R, t, rays, fx, cx, fy, cy, W, H, rel_tol, abs_tol, out):
    """out[b] = how many pixels of image a (of pair b) see a surface point that image b sees too.

    depth_a, depth_b: (n, H * W) z-depths (inf: nothing hit); R, t: (n, 3, 3), (n, 3) camera b from
    camera a; rays: (H * W, 3) pixel rays with z = 1; fx, cx, fy, cy: the intrinsics (no skew);
    out: (n,) int64. A point counts when it lies in front of camera b (z > 1e-6), its rounded pixel is
    inside image b and image b's depth there agrees within rel_tol * z + abs_tol (not occluded).
    """
    n, N = depth_a.shape
    for b in range(n):
        r00, r01, r02 = R[b, 0, 0], R[b, 0, 1], R[b, 0, 2]
        r10, r11, r12 = R[b, 1, 0], R[b, 1, 1], R[b, 1, 2]
        r20, r21, r22 = R[b, 2, 0], R[b, 2, 1], R[b, 2, 2]
        t0, t1, t2 = t[b, 0], t[b, 1], t[b, 2]
        count = 0
        for i in range(N):
            d = depth_a[b, i]
            if not np.isfinite(d):
                continue
            x, y, w = rays[i, 0], rays[i, 1], rays[i, 2]
            z = (x * r20 + y * r21 + w * r22) * d + t2
            if not z > 1e-6:
                continue
            u = np.rint(fx * ((x * r00 + y * r01 + w * r02) * d + t0) / z + cx)
            v = np.rint(fy * ((x * r10 + y * r11 + w * r12) * d + t1) / z + cy)
            if 0 <= u < W and 0 <= v < H and abs(depth_b[b, int(v) * W + int(u)] - z) <= rel_tol * z + abs_tol:
                count += 1
        out[b] = count


@_jit
def free_points(X, ring, ceiling, margin, centres, axes, half, out):
    """out[p]: point X[p] (P, 3) lies inside the polygon ring (K, 2), at least ``margin`` from each of its
    edges, with margin <= z <= ceiling - margin, and at least ``margin`` from every solid box.

    Boxes f: footprint centre centres[f] (2,), unit footprint axes axes[f] (2, 2), half extents
    half[f] = (half length, half width, half height) (3,), z from 0 to 2 * half[f, 2]. The distance to a
    box is the signed distance to the solid (negative inside). Polygon test: crossing number (a point
    on the boundary may go either way, and then fails the edge distance for any margin > 0).
    """
    K, F = ring.shape[0], centres.shape[0]
    for p in range(X.shape[0]):
        x, y, z = X[p, 0], X[p, 1], X[p, 2]
        out[p] = False
        if not (margin <= z <= ceiling - margin):
            continue
        inside = False
        nearest = np.inf
        for k in range(K):
            x0, y0 = ring[k, 0], ring[k, 1]
            x1, y1 = ring[(k + 1) % K, 0], ring[(k + 1) % K, 1]
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
            ex, ey = x1 - x0, y1 - y0
            s = min(max(((x - x0) * ex + (y - y0) * ey) / (ex * ex + ey * ey), 0.0), 1.0)
            qx, qy = x - (x0 + s * ex), y - (y0 + s * ey)
            nearest = min(nearest, np.sqrt(qx * qx + qy * qy))
        if not (inside and nearest >= margin):
            continue
        free = True
        for f in range(F):
            rx, ry = x - centres[f, 0], y - centres[f, 1]
            q0 = abs(rx * axes[f, 0, 0] + ry * axes[f, 0, 1]) - half[f, 0]
            q1 = abs(rx * axes[f, 1, 0] + ry * axes[f, 1, 1]) - half[f, 1]
            q2 = abs(z - half[f, 2]) - half[f, 2]
            a0, a1, a2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
            if not np.sqrt(a0 * a0 + a1 * a1 + a2 * a2) + min(max(q0, max(q1, q2)), 0.0) >= margin:
                free = False
                break
        out[p] = free


@_jit
def hit_depths(pid, cam, height, m, P, depth, valid):
    """z-depths of first hits: depth[b, i] = -h / (m . ray) for the hit plane q = pid[b, i] of view b,
    with h = height[b * P + q] (the camera's signed distance to the plane) and m = m[:, b * P + q]
    (R^T n); the hit is valid when pid >= 0, h > 0 and m . ray < 0 (the visible side, heading into it).

    pid: (B, N) int64, -1 for no hit; cam: (B or 1, N, 3) camera-frame rays with z = 1; height: (B * P,);
    m: (3, B * P); outputs depth (B, N) float64 (inf where not valid) and valid (B, N) bool. Returns how
    many hits are not valid (misses included).
    """
    B, N = pid.shape
    shared = cam.shape[0] == 1
    rejected = 0
    for b in range(B):
        c = 0 if shared else b
        for i in range(N):
            q = pid[b, i]
            depth[b, i] = np.inf
            valid[b, i] = False
            if q < 0:
                rejected += 1
                continue
            f = b * P + q
            h = height[f]
            slope = m[0, f] * cam[c, i, 0] + m[1, f] * cam[c, i, 1] + m[2, f]
            if h > 0 and slope < 0:
                depth[b, i] = -h / slope
                valid[b, i] = True
            else:
                rejected += 1
    return rejected


@_jit
def plane_pixel_counts(pid, out):
    """out[r, q]: how many entries of row r of the label images pid (n, H * W) equal plane id q, for
    q < out.shape[1] (out: (n, Q) int64); -1 (no plane) is not counted."""
    out[:] = 0
    for r in range(pid.shape[0]):
        for i in range(pid.shape[1]):
            q = pid[r, i]
            if q >= 0:
                out[r, q] += 1


@_jit
def common_indices(a, b, out):
    """The pairs (i, j) with a[i] == b[j] of two ascending arrays of distinct ids a, b, in ascending order,
    written to out (at least min(len(a), len(b)), 2) int64; returns how many."""
    i = j = k = 0
    while i < a.shape[0] and j < b.shape[0]:
        if a[i] < b[j]:
            i += 1
        elif a[i] > b[j]:
            j += 1
        else:
            out[k, 0], out[k, 1] = i, j
            k += 1
            i += 1
            j += 1
    return k


@_jit
def fragment_mask(parent, k, cos_phi, sin_phi, out):
    """out (H, W) bool: the pixels of ``parent`` (H, W) bool with (c - x) cos_phi + (r - y) sin_phi >= 0,
    the side of a line through (row y, column x), the k-th set pixel of ``parent`` in row-major order."""
    H, W = parent.shape
    y = x = -1
    seen = 0
    for r in range(H):
        for c in range(W):
            if parent[r, c]:
                if seen == k:
                    y, x = r, c
                seen += 1
    for r in range(H):
        for c in range(W):
            out[r, c] = parent[r, c] and (c - x) * cos_phi + (r - y) * sin_phi >= 0


@_jit
def cannot_overlap(R1, t1, R2, t2, K, rays, corners, bounds_px, margin_m, out):
    """out[b]: camera 1's pyramid of pair b lies outside a face plane of camera 2's image pyramid, and
    camera 2's outside one of camera 1's (``views.views_cannot_overlap``).

    R1, t1, R2, t2: (n, 3, 3), (n, 3) world_from_cam; K: (3, 3); rays: (3, 4) corner pixel rays;
    corners: (8, 3) of the scene's box; bounds_px: (4,) lowest and highest u, then v, with the margin;
    margin_m: added to the box's farthest z-depth; out: (n,) bool.
    """
    for b in range(out.shape[0]):
        out[b] = (_outside_image(R1[b], t1[b], R2[b], t2[b], K, rays, corners, bounds_px, margin_m)
                  and _outside_image(R2[b], t2[b], R1[b], t1[b], K, rays, corners, bounds_px, margin_m))


@_jit
def _outside_image(Ra, ta, Rb, tb, K, rays, corners, bounds_px, margin_m):
    zmax = -np.inf
    for c in range(8):
        z = 0.0
        for k in range(3):
            z += Ra[k, 2] * (corners[c, k] - ta[k])
        zmax = max(zmax, z)
    zmax = max(zmax + margin_m, 0.0)
    # A = K Rb^T (camera b's pixels times depth, from world directions); apex = A (ta - tb); M = A Ra.
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A[i, j] = K[i, 0] * Rb[j, 0] + K[i, 1] * Rb[j, 1] + K[i, 2] * Rb[j, 2]
    apex = np.empty(3)
    for i in range(3):
        apex[i] = A[i, 0] * (ta[0] - tb[0]) + A[i, 1] * (ta[1] - tb[1]) + A[i, 2] * (ta[2] - tb[2])
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = A[i, 0] * Ra[0, j] + A[i, 1] * Ra[1, j] + A[i, 2] * Ra[2, j]
    lo_u, hi_u, lo_v, hi_v = bounds_px[0], bounds_px[1], bounds_px[2], bounds_px[3]
    behind = left = right = above = below = True
    for e in range(5):   # the apex, then the four far corners
        u, v, z = apex[0], apex[1], apex[2]
        if e > 0:
            r0, r1, r2 = rays[0, e - 1], rays[1, e - 1], rays[2, e - 1]
            u = zmax * (M[0, 0] * r0 + M[0, 1] * r1 + M[0, 2] * r2) + apex[0]
            v = zmax * (M[1, 0] * r0 + M[1, 1] * r1 + M[1, 2] * r2) + apex[1]
            z = zmax * (M[2, 0] * r0 + M[2, 1] * r1 + M[2, 2] * r2) + apex[2]
        behind = behind and z < 0
        left = left and u < lo_u * z
        right = right and u > hi_u * z
        above = above and v < lo_v * z
        below = below and v > hi_v * z
    return behind or left or right or above or below
