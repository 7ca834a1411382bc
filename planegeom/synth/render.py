"""Per-pixel plane ids, depth and textured RGB images of a ``Scene`` by ray casting.

Open3D's ``RaycastingScene`` (Embree) only finds which triangle, hence which plane instance, a ray
meets first; the depth is then recomputed in float64 from that plane, so every hit satisfies
``n . X = d`` of its plane to rounding. Faces are one-sided, so every returned hit is on the visible
side of its plane (``d_cam > 0`` in ``Scene.planes_in_camera``). A ray whose first hit is a face seen
from behind, or nothing, is recast tilted by 1e-5 rad in a few directions (it may pass exactly through
an edge or vertex, where float32 ray tests can tie or leak); if no tilted ray meets a visible face,
a ray that met a hidden face continues past it and a ray that met nothing is a miss.

Convention: ``world_from_cam = (R, C)`` with ``X_world = R X_cam + C``, OpenCV camera axes (x right,
y down, z forward), metres. Intrinsics K (3, 3) are those of a ``MP3D_IMAGE_SIZE`` = 640 x 480 image; pixel
coordinates follow OpenCV (integer coordinates are pixel centres, an image of width W spans
[-0.5, W - 0.5]). An image of another ``size`` = (W, H) covers the same field of view, so its
pixel (x, y) sees the K-image point ``((x + 0.5) W_K / W - 0.5, (y + 0.5) H_K / H - 0.5)``; equivalently
it uses ``scale_intrinsics(K, size)``. Depth is z-depth (along the camera's optical axis).

Reference: DESIGN.md, "Synthetic sparse-view data"; research/ecosystem.md (ray casting row).
"""

from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from .. import validate
from ..optional import import_optional
from ..camera import MP3D_IMAGE_SIZE
from ..pose import Pose
from .scene import Scene
from .textures import Texture, _shading, make_texture, plane_axes

__all__ = ["SceneRenderer", "pixel_centres"]

#: (width, height) of the image whose intrinsics every K argument describes.
_MAX_RAYS_PER_CAST = 1 << 22     # bounds the float32 ray buffer (about 100 MB)
_TIE_TILT = 1e-5                # radians a ray through an edge is tilted to break the tie
_TIE_DIRECTIONS = 6
_CULL_STEP = 1e-4               # how far past a hidden face (in z-depth units) a ray restarts
_MAX_CULLED_LAYERS = 8


#: Ray-casting threads of the renderers that ``planegeom.synth.generate`` makes in this process (None:
#: as many as its CPUs); 1 in the worker processes of a parallel run, one process per CPU.
ray_threads: int | None = None


def _open3d():
    return import_optional("open3d", "render", "rendering the synthetic scenes")


_intrinsics = validate.intrinsics


def _pose(world_from_cam) -> Pose:
    if not isinstance(world_from_cam, Pose):
        raise ValueError(f"world_from_cam: expected a Pose, got {type(world_from_cam).__name__}")
    return world_from_cam


def pixel_centres(size, k_size=MP3D_IMAGE_SIZE) -> np.ndarray:
    """(H, W, 2) coordinates (x, y), in the ``k_size`` image, of the pixel centres of an image of
    ``size`` = (W, H) covering the same field of view."""
    (W, H), (WK, HK) = validate.image_size(size), validate.image_size(k_size, "k_size")
    return _pixel_centres(W, H, WK, HK).copy()


@lru_cache(maxsize=16)
def _pixel_centres(W: int, H: int, WK: int, HK: int) -> np.ndarray:
    """``pixel_centres``, read-only and kept (every render of a size reuses them)."""
    x = (np.arange(W) + 0.5) * (WK / W) - 0.5
    y = (np.arange(H) + 0.5) * (HK / H) - 0.5
    out = np.stack(np.meshgrid(x, y), axis=-1)
    out.flags.writeable = False
    return out


class SceneRenderer:
    """Ray caster of one ``Scene`` (builds one Open3D ``RaycastingScene``, reused by every call).

    threads: ray-casting threads per call; None casts with as many as the CPUs this process may use
    (one per process suits processes that share the CPUs, as those of a parallel ``generate``). The
    hits do not depend on it. Textures for ``render_rgb`` are generated on first use of each surface
    and kept.
    """

    def __init__(self, scene: Scene, *, threads: int | None = None):
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
        o3d = _open3d()
        self.scene = scene
        # Open3D's automatic thread count ignores CPU affinity: a process pinned to one core would run
        # several ray-casting threads on it (about 25 % slower), so cast with as many as it may use.
        if threads is None:   # 0 where the affinity is unknown: Open3D's own count
            self._threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
        else:
            self._threads = validate.integer(threads, "threads", minimum=1)
        self._o3d = o3d
        self._caster = o3d.t.geometry.RaycastingScene()
        self._caster.add_triangles(o3d.core.Tensor(np.ascontiguousarray(scene.vertices, dtype=np.float32)),
                                   o3d.core.Tensor(np.ascontiguousarray(scene.triangles, dtype=np.uint32)))
        # Plane of each triangle, plus a trailing -1 onto which the miss id (2**32 - 1) is clipped.
        self._plane_of_primitive = np.append(scene.triangle_plane.astype(np.int64), -1)
        # One texture slot per distinct (pattern, seed, richness); the planes of one surface share it.
        keys = list(zip(scene.plane_pattern.tolist(), scene.plane_texture_seed.tolist(), scene.plane_richness.tolist()))
        self._texture_keys = sorted(set(keys))
        self._plane_texture = [self._texture_keys.index(k) for k in keys]
        self._textures: dict[int, Texture] = {}
        self._e1, self._e2 = plane_axes(scene.plane_normals)

    # ray casting ---------------------------------------------------------------------------------
    def _embree(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of float32 rays (R, 6): plane ids (R,) int64 (-1 for none) and Embree's ray
        parameters (R,) float32 (inf for none)."""
        out = self._caster.cast_rays(self._o3d.core.Tensor(rays), nthreads=self._threads)
        prim = out["primitive_ids"].numpy()
        return self._plane_of_primitive[np.minimum(prim, len(self._plane_of_primitive) - 1)], out["t_hit"].numpy()

    def _resolve(self, C: np.ndarray, D: np.ndarray, pid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which hits count: (valid (R,) bool, z-depths (R,) with inf where not valid) of rays C + t D
        (float64, (R, 3) each) whose first Embree hits are the planes pid (R,) (-1 for none).

        A hit counts when the ray origin is on the visible side of the plane and the ray heads into it.
        """
        n, o = self.scene.plane_normals, self.scene.plane_offsets
        q = np.maximum(pid, 0)
        height = np.einsum("ri,ri->r", C, n[q]) - o[q]   # origin's signed distance to the plane
        slope = np.einsum("ri,ri->r", D, n[q])
        valid = (pid >= 0) & (height > 0) & (slope < 0)
        t = np.full(len(C), np.inf)
        np.divide(-height, slope, out=t, where=valid)     # n . (C + t D) = o
        return valid, t

    def _recast(self, C: np.ndarray, D: np.ndarray, pid: np.ndarray, t_hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plane ids (R,) and z-depths (R,) of rays C + t D whose first Embree hit (plane pid, -1 for
        none, at ray parameter t_hit) does not count: a face seen from behind or edge-on, or nothing.

        Such a ray passes exactly through an edge or vertex (where a visible face meets a hidden one,
        or where two faces meet at a T-junction and Embree's float32 test can let the ray through), or
        it really sees a hidden face or nothing (a camera outside the free space, a door onto
        nothing). Ties are broken by recasting the ray tilted by ``_TIE_TILT`` radians in a few fixed
        directions around it: the first tilted ray that meets a visible face gives the plane (whose
        depth is still computed along the original ray). Rays left over that had met a hidden face
        continue past it (faces are one-sided); those that had met nothing stay misses.
        """
        out_pid = np.full(len(C), -1, dtype=np.int64)
        depth = np.full(len(C), np.inf)
        length = np.linalg.norm(D, axis=1, keepdims=True)
        helper = np.where(np.abs(D[:, 2:3]) < 0.9 * length, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = np.cross(D, helper)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(D / length, e1)
        pending = np.ones(len(C), dtype=bool)
        for k in range(_TIE_DIRECTIONS):
            # A crack that lets a ray through is closed on every side: misses try every other direction.
            todo = np.flatnonzero(pending if k % 2 == 0 else pending & (pid >= 0))
            if todo.size == 0:
                continue
            angle = 2 * np.pi * k / _TIE_DIRECTIONS
            tilt = (np.cos(angle) * e1[todo] + np.sin(angle) * e2[todo]) * (_TIE_TILT * length[todo])
            ids, _ = self._embree(np.concatenate([C[todo], D[todo] + tilt], axis=1).astype(np.float32))
            valid, t = self._resolve(C[todo], D[todo], ids)
            out_pid[todo[valid]], depth[todo[valid]] = ids[valid], t[valid]
            pending[todo[valid]] = False
        todo = np.flatnonzero(pending & (pid >= 0))
        start = np.zeros(len(C))
        t_hit = np.asarray(t_hit, dtype=np.float64).copy()
        for _ in range(_MAX_CULLED_LAYERS):
            if todo.size == 0:
                return out_pid, depth
            start[todo] += t_hit[todo] + _CULL_STEP
            rays = np.concatenate([C[todo] + start[todo, None] * D[todo], D[todo]], axis=1).astype(np.float32)
            ids, t_hit[todo] = self._embree(rays)
            valid, t = self._resolve(C[todo], D[todo], ids)
            out_pid[todo[valid]], depth[todo[valid]] = ids[valid], t[valid]
            todo = todo[~valid & (ids >= 0)]
        if todo.size:
            raise RuntimeError(f"rays met more than {_MAX_CULLED_LAYERS} faces seen from behind; is the camera "
                               "inside the scene's free space?")
        return out_pid, depth

    def _cast_views(self, pose: Pose, K: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plane ids (B, N) int64, z-depths (B, N) float64 and camera-frame rays (B or 1, N, 3) with
        z = 1, for pixels (N, 2) shared by all views or (B, N, 2), seen by the B cameras of ``pose``."""
        R, C = pose.R.reshape(-1, 3, 3), pose.t.reshape(-1, 3)
        B, P, N = len(C), self.scene.num_planes, pixels.shape[-2]
        if B == 0 or N == 0:
            return np.full((B, N), -1, dtype=np.int64), np.full((B, N), np.inf), np.zeros((max(B, 1), N, 3))
        fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        y = (pixels[..., 1] - cy) / fy
        cam = np.stack([(pixels[..., 0] - cx - skew * y) / fx, y, np.ones_like(y)], axis=-1)  # K^-1 [u, v, 1]
        cam = cam.reshape(-1, N, 3)
        cam32, Rt32, C32 = cam.astype(np.float32), np.swapaxes(R, -1, -2).astype(np.float32), C.astype(np.float32)
        pid = np.empty((B, N), dtype=np.int64)
        t_hit = np.empty((B, N), dtype=np.float32)
        chunk = max(1, _MAX_RAYS_PER_CAST // N)
        for lo in range(0, B, chunk):
            hi = min(B, lo + chunk)
            rays = np.empty((hi - lo, N, 6), dtype=np.float32)
            for i in range(3):  # one column at a time: a broadcast into the strided (..., :3) block is slow
                rays[..., i] = C32[lo:hi, i, None]
            np.matmul(cam32[0] if len(cam) == 1 else cam32[lo:hi], Rt32[lo:hi], out=rays[..., 3:])
            ids, th = self._embree(rays.reshape(-1, 6))
            pid[lo:hi], t_hit[lo:hi] = ids.reshape(hi - lo, N), th.reshape(hi - lo, N)
        # Per view and plane: the camera's signed distance to the plane (the camera-frame offset) and
        # m = R^T n (minus the camera-frame normal); a hit's z-depth is -height / (m . ray).
        height = (C @ self.scene.plane_normals.T - self.scene.plane_offsets).ravel()
        # m sums its three products in order, which gives the bytes of einsum("bji,pj->ibp", R, n) in a
        # seventh of the time at these sizes.
        Rt, n = np.swapaxes(R, -1, -2), self.scene.plane_normals
        m = (Rt[..., 0, None] * n[:, 0] + Rt[..., 1, None] * n[:, 1] + Rt[..., 2, None] * n[:, 2]).transpose(1, 0, 2)
        m = m.reshape(3, -1)
        from . import _compiled  # imports numba on first use
        depth, valid = np.empty((B, N)), np.empty((B, N), dtype=bool)
        if _compiled.hit_depths(pid, cam, height, np.ascontiguousarray(m), P, depth, valid):
            # Misses, and rare hits through an edge or vertex exactly (see ``_recast``).
            redo = np.flatnonzero(~valid)
            b, k = np.divmod(redo, N)
            D = np.einsum("rij,rj->ri", R[b], cam[b if len(cam) > 1 else 0, k])
            pid.flat[redo], depth.flat[redo] = self._recast(C[b], D, pid.flat[redo], t_hit.flat[redo])
        return pid, depth, cam

    def cast_pixels(self, world_from_cam: Pose, K, pixels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast the rays through pixels (N, 2) or (..., N, 2) of the K image (``MP3D_IMAGE_SIZE`` coordinates).

        world_from_cam: Pose of batch shape (...) (pixels (..., N, 2) must match it; (N, 2) is shared
        by every view). Returns plane_id (..., N) int32 (-1 for no hit), depth (..., N) float64 z-depth
        (inf for no hit) and points (..., N, 3) float64 world hit points (NaN for no hit).
        """
        pose, K = _pose(world_from_cam), _intrinsics(K)
        px = validate.as_float(pixels, "pixels", trailing=(2,), min_ndim=2)
        if px.ndim > 2 and px.shape[:-2] != pose.shape:
            raise ValueError(f"pixels: expected shape (N, 2) or {pose.shape} + (N, 2), got {px.shape}")
        pid, depth, cam = self._cast_views(pose, K, px)
        R, C = pose.R.reshape(-1, 3, 3), pose.t.reshape(-1, 3)
        scale = np.where(np.isfinite(depth), depth, np.nan)[..., None]
        points = np.empty(depth.shape + (3,))
        for b in range(len(C)):  # one 2-D product per view: numpy's stacked matmul of 3 x 3 blocks is slow
            np.matmul(cam[b if len(cam) > 1 else 0], R[b].T, out=points[b])
        points *= scale
        points += C[:, None, :]
        lead, N = pose.shape, px.shape[-2]
        return pid.astype(np.int32).reshape(lead + (N,)), depth.reshape(lead + (N,)), points.reshape(lead + (N, 3))

    def render(self, world_from_cam: Pose, K, size=(160, 120)) -> tuple[np.ndarray, np.ndarray]:
        """Plane ids and depth of every pixel of images of ``size`` = (W, H).

        world_from_cam: single or batched Pose (batch shape (...)); K (3, 3) intrinsics of the
        ``MP3D_IMAGE_SIZE`` image (scaled to ``size`` as in the module docstring). All views are cast together.
        Returns plane_id (..., H, W) int32 (-1 where no plane is hit) and depth (..., H, W) float64
        z-depth in metres (inf where nothing is hit).
        """
        pose, K = _pose(world_from_cam), _intrinsics(K)
        W, H = validate.image_size(size)
        pid, depth, _ = self._cast_views(pose, K, _pixel_centres(W, H, *MP3D_IMAGE_SIZE).reshape(-1, 2))
        return pid.astype(np.int32).reshape(pose.shape + (H, W)), depth.reshape(pose.shape + (H, W))

    # appearance ----------------------------------------------------------------------------------
    def texture(self, plane: int) -> Texture:
        """The texture of plane instance ``plane`` (generated on first use, then cached)."""
        if isinstance(plane, bool) or not isinstance(plane, (int, np.integer)) or not 0 <= plane < self.scene.num_planes:
            raise ValueError(f"plane: expected an index in [0, {self.scene.num_planes}), got {plane!r}")
        slot = self._plane_texture[plane]
        if slot not in self._textures:
            pattern, seed, richness = self._texture_keys[slot]
            self._textures[slot] = make_texture(pattern, seed, richness)
        return self._textures[slot]

    def colours(self, points, plane_id) -> np.ndarray:
        """(N, 3) uint8 RGB of world points (N, 3) lying on the planes plane_id (N,): texture times
        Lambertian shading, exactly as ``render_rgb`` paints them, independent of the viewer."""
        X = validate.as_float(points, "points", trailing=(3,))
        pid = np.asarray(plane_id)
        if X.ndim != 2 or pid.shape != X.shape[:1] or pid.dtype.kind not in "iu":
            raise ValueError(f"points, plane_id: expected (N, 3) floats and (N,) integers, got {X.shape} and "
                             f"{pid.dtype} {pid.shape}")
        P = self.scene.num_planes
        if pid.size and (pid.min() < 0 or pid.max() >= P):
            raise ValueError(f"plane_id: values must lie in [0, {P}), got [{pid.min()}, {pid.max()}]")
        return self._paint(X, pid)

    def _paint(self, X: np.ndarray, pid: np.ndarray) -> np.ndarray:
        """``colours`` without input checks, one plane at a time."""
        out = np.empty((len(pid), 3), dtype=np.uint8)
        counts = np.bincount(pid, minlength=self.scene.num_planes)
        order = np.argsort(pid, kind="stable")
        ends = np.cumsum(counts)
        normals, light = self.scene.plane_normals, self.scene.light_position
        for p in np.flatnonzero(counts):
            rows = order[ends[p] - counts[p]: ends[p]]
            Xp = X[rows]
            texels = self.texture(int(p)).texels(Xp @ self._e1[p], Xp @ self._e2[p])
            level = _shading(Xp, normals[p], light)[:, None] * texels + 0.5    # albedo * shade * 255
            out[rows] = np.minimum(level, 255.0)
        return out

    def render_rgb(self, world_from_cam: Pose, K, size=(640, 480)) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of one view (unbatched Pose) at ``size`` = (W, H); black where
        nothing is hit. Deterministic."""
        pose = _pose(world_from_cam)
        if pose.shape != ():
            raise ValueError(f"world_from_cam: render_rgb takes one view, got a batch of shape {pose.shape}")
        W, H = validate.image_size(size)
        pid, _, points = self.cast_pixels(pose, K, pixel_centres((W, H)).reshape(-1, 2))
        hit = pid >= 0
        if hit.all():
            return self._paint(points, pid).reshape(H, W, 3)
        image = np.zeros((W * H, 3), dtype=np.uint8)
        image[hit] = self._paint(points[hit], pid[hit])
        return image.reshape(H, W, 3)
