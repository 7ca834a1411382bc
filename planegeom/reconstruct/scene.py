"""The merged two-view planar scene (``PlanarScene``) and ``reconstruct``, as SparsePlanes and the paper
build it for the plane AP (research/baselines.md section 2.3; research/nopesac_official.md 6.2).

Convention: the scene frame is **camera 2's** OpenCV frame (x right, y down, z forward, metres): the
official evaluation's reference camera (its view "1", whose pose is the identity) is this toolkit's
view 2, and view 1 enters through the pose ``cam2_from_cam1`` (``X2 = R X1 + t``). So
``world_from_cam2`` is the identity and ``world_from_cam1`` is the pose. Planes are ``n . X = d`` with
d >= 0 (a view-1 plane warped to a negative offset is flipped to (-n, -d), as the official ``|n d|``
split does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..camera import MP3D_IMAGE_SIZE, MP3D_K
from ..planes import PlaneSet, canonical_planes, warp_planes
from ..pose import Pose
from .lift import _lift, mask_intrinsics
from .merge import merge_plane_pairs, merged_layout, index_pairs

__all__ = ["PlanarScene", "PlaneExtent", "reconstruct", "ground_truth_scene", "MIN_OFFSET_M", "MAX_DEPTH_M"]

#: Offsets are clipped to at least this (the official ``max(|n d|, 1e-5)``): a plane through camera 2's centre.
MIN_OFFSET_M = 1e-5
#: Lifted points deeper than this are dropped from a plane's extent: 50 m holds every point of the
#: indoor rooms this toolkit targets (MP3D rooms up to 16 m across) and cuts rays that graze a plane.
MAX_DEPTH_M = 50.0


@dataclass(frozen=True, eq=False)
class PlaneExtent:
    """The 3D extent of one scene plane: its mask pixels lifted onto it.

    points: (N, 3) scene-frame points (metres) on the plane; views: (N,) 1 or 2, the camera each came
    from; pixels: (N, 2) their (u, v) in that view's mask (pixel centres), or for given 3D points their
    projection in the image K describes; colours: (N, 3) uint8 RGB sampled from that view's image at
    those pixels, or None where a view has no image; dropped: mask pixels whose ray does not
    meet the plane in front of the camera within ``MAX_DEPTH_M``; from_points: True when the extent is
    the caller's 3D points (a view without masks) projected onto the plane instead of lifted pixels.
    """

    points: np.ndarray
    views: np.ndarray
    pixels: np.ndarray
    colours: np.ndarray | None
    dropped: int
    from_points: bool = False


@dataclass(frozen=True, eq=False)
class PlanarScene:
    """A planar scene merged from two views, in camera 2's frame (module docstring).

    normals (P, 3) unit, offsets (P,) metres (>= 0; ``reconstruct`` clips them to ``MIN_OFFSET_M``),
    scores (P,): the scene's planes;
    sources (P, 2) int64: the view-1 and view-2 plane (indices into planes1 / planes2, -1 for none) of
    each, in the official order (view-1 planes in no match, view-2 planes in no match, then the merged
    matches row-major); planes1, planes2: the views' planes in their own camera frames (with masks
    when given), after any score filter; world_from_cam1, world_from_cam2: the cameras (the pose used,
    and the identity); K (3, 3) and image_size (W, H): the intrinsics of both views and the size of the
    image K describes (masks and images of other sizes cover its field of view); images: (image1,
    image2), uint8 (H, W) or (H, W, 3) RGB, each may be None; points1, points2: optional per-plane 3D
    points (N, 3) in each camera's frame (z > 0), the extent of planes that have no mask; max_depth_m: the
    depth beyond which lifted points are dropped.
    """

    normals: np.ndarray
    offsets: np.ndarray
    scores: np.ndarray
    sources: np.ndarray
    planes1: PlaneSet
    planes2: PlaneSet
    world_from_cam1: Pose
    world_from_cam2: Pose
    K: np.ndarray = field(default_factory=lambda: MP3D_K.copy())
    image_size: tuple[int, int] = MP3D_IMAGE_SIZE
    images: tuple = (None, None)
    points1: tuple | None = None
    points2: tuple | None = None
    max_depth_m: float = MAX_DEPTH_M
    _extents: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        n = validate.unit_vectors(self.normals, "normals")
        if n.ndim != 2:
            raise ValueError(f"normals: expected shape (P, 3), got {n.shape}")
        P = n.shape[0]
        d = validate.as_float(self.offsets, "offsets")
        s = validate.as_float(self.scores, "scores")
        if d.shape != (P,) or s.shape != (P,):
            raise ValueError(f"offsets, scores: expected shape ({P},) each, got {d.shape} and {s.shape}")
        if np.any(d < 0):
            raise ValueError("offsets: expected non-negative offsets (planes flipped to d >= 0)")
        for name in ("planes1", "planes2"):
            ps = getattr(self, name)
            if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
                raise ValueError(f"{name}: expected an unbatched PlaneSet, got {type(ps).__name__}")
        src = np.asarray(self.sources)
        if src.size == 0:
            src = np.zeros((0, 2), np.int64)
        if src.dtype.kind not in "iu" or src.shape != (P, 2):
            raise ValueError(f"sources: expected integers ({P}, 2), got {src.dtype} {src.shape}")
        for col, ps in ((0, self.planes1), (1, self.planes2)):
            if src.size and (src[:, col].min() < -1 or src[:, col].max() >= len(ps)):
                raise ValueError(f"sources: column {col} must index the {len(ps)} view-{col + 1} planes or be -1")
        if P and np.any((src == -1).all(axis=1)):
            raise ValueError("sources: every scene plane needs a source plane in at least one view")
        for name in ("world_from_cam1", "world_from_cam2"):
            c = getattr(self, name)
            if not isinstance(c, Pose) or c.shape != ():
                raise ValueError(f"{name}: expected an unbatched Pose")
        K = validate.intrinsics(self.K, "K")
        size = validate.image_size(self.image_size, "image_size")
        images = tuple(self.images) if self.images is not None else (None, None)
        if len(images) != 2:
            raise ValueError("images: expected a pair (image1, image2), either may be None")
        for v, img in enumerate(images, start=1):
            if img is not None:
                img = np.asarray(img)
                if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
                    raise ValueError(f"images: view {v} expected a uint8 image (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
        for v, (name, ps) in enumerate((("points1", self.planes1), ("points2", self.planes2)), start=1):
            pts = getattr(self, name)
            if pts is None:
                continue
            if len(pts) != len(ps):
                raise ValueError(f"{name}: expected one entry per view-{v} plane ({len(ps)}), got {len(pts)}")
            checked = tuple(None if p is None else _frozen(validate.as_float(p, f"{name}[{k}]", trailing=(3,)).reshape(-1, 3))
                            for k, p in enumerate(pts))
            for k, p in enumerate(checked):
                if p is not None and np.any(p[:, 2] <= 0):
                    raise ValueError(f"{name}[{k}]: points must lie in front of camera {v} (z > 0 in its frame)")
            object.__setattr__(self, name, checked)
        depth = validate.finite_scalar(self.max_depth_m, "max_depth_m", positive_only=True)
        for name, value in (("normals", n), ("offsets", d), ("scores", s), ("sources", src.astype(np.int64)), ("K", K)):
            object.__setattr__(self, name, _frozen(value))
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "images", tuple(None if i is None else _frozen(np.asarray(i)) for i in images))
        object.__setattr__(self, "max_depth_m", depth)

    def __len__(self) -> int:
        """Number of scene planes P."""
        return int(self.normals.shape[0])

    def __repr__(self) -> str:
        merged = int(np.sum((self.sources >= 0).all(axis=1)))
        return f"PlanarScene({len(self)} planes, {merged} merged from both views)"

    @property
    def cameras(self) -> tuple[Pose, Pose]:
        """(world_from_cam1, world_from_cam2)."""
        return self.world_from_cam1, self.world_from_cam2

    @property
    def merged(self) -> np.ndarray:
        """(P,) bool: the planes merged from a match (a source in both views)."""
        return (self.sources >= 0).all(axis=1)

    def plane_in_camera(self, k: int, view: int) -> tuple[np.ndarray, float]:
        """Scene plane k in camera ``view``'s frame (1 or 2): (normal (3,), signed offset)."""
        k = self._index(k)
        cam = self._camera(view).inverse()
        n, d = warp_planes(self.normals[k][None], self.offsets[k][None], cam.R, cam.t)
        return n[0], float(d[0])

    def extent(self, k: int) -> PlaneExtent:
        """The 3D extent of scene plane k (``PlaneExtent``), computed on first use and kept."""
        k = self._index(k)
        if k not in self._extents:
            self._extents[k] = self._lift_extent(k)
        return self._extents[k]

    def extents(self) -> list[PlaneExtent]:
        """``extent(k)`` of every plane, in scene order."""
        return [self.extent(k) for k in range(len(self))]

    def save(self, path, **options):
        """Write the scene to ``path`` by its extension: ``.ply``, ``.obj`` or ``.glb`` a coloured triangle
        mesh with camera frustums, ``.png`` a rendered image (``planegeom.reconstruct.export``); atomic.
        Returns the ``SaveSummary``."""
        from .export import save_scene

        return save_scene(self, path, **options)

    # internals ------------------------------------------------------------------------------------
    def _index(self, k) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= int(k) < len(self):
            raise ValueError(f"k: expected a plane index in [0, {len(self)}), got {k!r}")
        return int(k)

    def _camera(self, view) -> Pose:
        if view not in (1, 2) or isinstance(view, bool):
            raise ValueError(f"view: expected 1 or 2, got {view!r}")
        return self.world_from_cam1 if view == 1 else self.world_from_cam2

    def _lift_extent(self, k: int) -> PlaneExtent:
        parts, dropped, from_points = [], 0, False
        for view, (src, planes, pts) in enumerate(((self.sources[k, 0], self.planes1, self.points1),
                                                   (self.sources[k, 1], self.planes2, self.points2)), start=1):
            if src < 0:
                continue
            if planes.masks is not None:
                X, px, colours, lost = self._lift_mask(k, view, planes.masks[src])
                dropped += lost
                parts.append((X, np.full(len(X), view, np.int8), px, colours))
            elif pts is not None and pts[src] is not None:
                parts.append(self._project_points(k, view, pts[src]))
                from_points = True
        if not parts:
            return PlaneExtent(np.zeros((0, 3)), np.zeros(0, np.int8), np.zeros((0, 2)), None, 0)
        has_colour = all(c is not None for *_, c in parts)
        return PlaneExtent(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                           np.concatenate([p[2] for p in parts]),
                           np.concatenate([p[3] for p in parts]) if has_colour else None, dropped, from_points)

    def _project_points(self, k: int, view: int, points: np.ndarray):
        """Camera-frame points of a view projected orthogonally onto scene plane k (scene frame), with
        their pixels in the K image and, with an image, its colours there."""
        world = self._camera(view).apply(points) if len(points) else np.zeros((0, 3))
        n, d = self.normals[k], self.offsets[k]
        on_plane = world - (world @ n - d)[:, None] * n
        uvw = points @ self.K.T                      # z > 0 (checked)
        px = uvw[:, :2] / uvw[:, 2:]
        image = self.images[view - 1]
        colours = None if image is None else sample_image(image, px, self.image_size)
        return on_plane, np.full(len(world), view, np.int8), px, colours

    def _lift_mask(self, k: int, view: int, mask: np.ndarray):
        """Scene-frame points, mask pixels, colours (or None) and the count of pixels that do not lift."""
        H, W = mask.shape
        n, d = self.plane_in_camera(k, view)
        rows, cols = np.nonzero(mask)
        px = np.stack([cols, rows], axis=1).astype(np.float64)
        Km = mask_intrinsics(self.K, (W, H), self.image_size)
        rays = np.concatenate([px, np.ones((len(px), 1))], axis=1) @ np.linalg.inv(Km).T
        X, valid = _lift(rays, n, d)
        valid[valid] = X[valid, 2] <= self.max_depth_m
        colours = None
        image = self.images[view - 1]
        if image is not None:
            colours = sample_image(image, px[valid], (W, H))
        world = self._camera(view).apply(X[valid]) if valid.any() else np.zeros((0, 3))
        return world, px[valid], colours, int(np.sum(~valid))


def sample_image(image: np.ndarray, pixels: np.ndarray, mask_size) -> np.ndarray:
    """RGB (N, 3) uint8 of ``image`` (H_i, W_i) or (H_i, W_i, 3) at mask pixel coordinates (N, 2) (u, v)
    of a mask of ``mask_size`` = (W_m, H_m) covering the same field of view: bilinear, borders replicated."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    Wm, Hm = mask_size
    Hi, Wi = img.shape[:2]
    if len(pixels) == 0:
        return np.zeros((0, 3), np.uint8)
    u = ((pixels[:, 0] + 0.5) * (Wi / Wm) - 0.5).astype(np.float32)
    v = ((pixels[:, 1] + 0.5) * (Hi / Hm) - 0.5).astype(np.float32)
    out = cv2.remap(np.ascontiguousarray(img), u[None, :], v[None, :], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


def _plane_set(ps, name: str) -> PlaneSet:
    if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
        raise ValueError(f"{name}: expected an unbatched PlaneSet, got {type(ps).__name__}")
    return ps


def _scores(scores, M1: int, M2: int) -> tuple[np.ndarray, np.ndarray]:
    if scores is None:
        return np.ones(M1), np.ones(M2)
    if not isinstance(scores, (tuple, list)) or len(scores) != 2:
        raise ValueError("scores: expected a pair (scores1 (M1,), scores2 (M2,)) or None")
    out = []
    for v, (s, M) in enumerate(zip(scores, (M1, M2)), start=1):
        s = validate.as_float(s, "scores").reshape(-1) if s is not None else np.ones(M)
        if s.shape != (M,):
            raise ValueError(f"scores: view {v} expected {M} scores, got {s.shape[0]}")
        out.append(s)
    return out[0], out[1]


def _points(points):
    if points is None:
        return None, None
    if not isinstance(points, (tuple, list)) or len(points) != 2:
        raise ValueError("points: expected a pair (points1, points2) of per-plane (N, 3) arrays (or None)")
    return points[0], points[1]


def reconstruct(planes1: PlaneSet, planes2: PlaneSet, matches, pose: Pose, K=MP3D_K, *, images=None, scores=None,
                score_threshold: float | None = None, image_size=MP3D_IMAGE_SIZE, points=None,
                merge: str = "mean", max_depth_m: float = MAX_DEPTH_M) -> PlanarScene:
    """The merged planar scene of two views, in camera 2's frame (SparsePlanes' prediction side).

    planes1, planes2: unbatched ``PlaneSet``s (M1, M2 planes) in their cameras' frames, with masks
    (M, H, W) for the extents and the AP; matches (K, 2): correspondences (view-1 plane, view-2 plane),
    each pair at most once (e.g. a refiner's assignment; see ``pose_consistent_matches``); pose:
    ``cam2_from_cam1`` (estimated or given); K (3, 3): intrinsics of both views, describing an image of
    ``image_size`` = (W, H); images: optional (image1, image2) uint8 (H, W) or (H, W, 3) RGB, for the
    colours; scores: optional (scores1 (M1,), scores2 (M2,)) plane confidences (default 1);
    score_threshold: keep only planes scoring above it (SparsePlanes 0.7, NOPE-SAC 0.1; None keeps all),
    dropping the matches of the others; points: optional (points1, points2), per-plane (N, 3) camera-frame
    points (or None) giving the extent of planes without masks; merge: "mean" merges a match as
    SparsePlanes' prediction (principal eigenvector of the two normals, mean offset, max score), "view1"
    takes view 1's plane (its GT scene); max_depth_m: extents drop lifted points deeper than this.

    Order of the scene planes: view-1 planes in no match, view-2 planes in no match, then the matches
    row-major (``merged_layout``). View-1 planes enter camera 2's frame by ``n' = R n``, ``d' = d + n' . t``,
    flipped to d' >= 0 and clipped to ``MIN_OFFSET_M``.
    """
    p1, p2 = _plane_set(planes1, "planes1"), _plane_set(planes2, "planes2")
    if not isinstance(pose, Pose) or pose.shape != ():
        raise ValueError("pose: expected an unbatched Pose (cam2_from_cam1)")
    merge = validate.option(merge, "merge", ("mean", "view1"))
    s1, s2 = _scores(scores, len(p1), len(p2))
    m = index_pairs(matches, len(p1), len(p2))
    pts1, pts2 = _points(points)
    if score_threshold is not None:
        thr = validate.finite_scalar(score_threshold, "score_threshold")
        keep1, keep2 = np.flatnonzero(s1 > thr), np.flatnonzero(s2 > thr)
        new1, new2 = np.full(len(p1), -1), np.full(len(p2), -1)
        new1[keep1], new2[keep2] = np.arange(keep1.size), np.arange(keep2.size)
        m = np.stack([new1[m[:, 0]], new2[m[:, 1]]], axis=1) if m.size else m
        m = m[(m >= 0).all(axis=1)]
        p1, p2, s1, s2 = p1.take(keep1), p2.take(keep2), s1[keep1], s2[keep2]
        pts1 = None if pts1 is None else [pts1[i] for i in keep1]
        pts2 = None if pts2 is None else [pts2[i] for i in keep2]
    n1, d1 = view1_in_camera2(p1, pose)
    n2, d2 = p2.normals, p2.offsets
    sources = merged_layout(len(p1), len(p2), m)
    i, j = sources[:, 0], sources[:, 1]
    lone1, lone2, pair = (i >= 0) & (j < 0), (i < 0) & (j >= 0), (i >= 0) & (j >= 0)
    P = len(sources)
    normals, offsets, sc = np.zeros((P, 3)), np.zeros(P), np.zeros(P)
    normals[lone1], offsets[lone1], sc[lone1] = n1[i[lone1]], d1[i[lone1]], s1[i[lone1]]
    normals[lone2], offsets[lone2], sc[lone2] = n2[j[lone2]], d2[j[lone2]], s2[j[lone2]]
    if pair.any():
        a, b = i[pair], j[pair]
        if merge == "mean":
            normals[pair], offsets[pair] = merge_plane_pairs(n1[a], d1[a], n2[b], d2[b])
        else:
            normals[pair], offsets[pair] = n1[a], d1[a]
        sc[pair] = np.maximum(s1[a], s2[b])
    return PlanarScene(normals, np.maximum(offsets, MIN_OFFSET_M), sc, sources, p1, p2, pose, Pose.identity(),
                       K, image_size, (None, None) if images is None else tuple(images), pts1, pts2, max_depth_m)


def view1_in_camera2(planes1: PlaneSet, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """View-1 planes in camera 2's frame, flipped to offsets >= 0: (normals (M1, 3), offsets (M1,))."""
    if len(planes1) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    n, d = warp_planes(planes1.normals, planes1.offsets, pose.R, pose.t)
    return canonical_planes(n, d)


def ground_truth_scene(planes1: PlaneSet, planes2: PlaneSet, matches, pose: Pose, K=MP3D_K, *, tol: float = 1e-3,
                       images=None, image_size=MP3D_IMAGE_SIZE, max_depth_m: float = MAX_DEPTH_M) -> PlanarScene:
    """The GT scene of a pair: ``reconstruct`` with the GT planes (with masks), GT correspondences and GT
    pose, merged pairs taking view 1's plane after checking that the two views agree: the normals within
    ``tol`` (Euclidean) and the offsets within ``tol`` metres (the official assertion; SparsePlanes uses
    1e-5, NOPE-SAC 1e-3, the default here). A disagreement is a ValueError naming the pair."""
    tol = validate.finite_scalar(tol, "tol", positive_only=True)
    p1, p2 = _plane_set(planes1, "planes1"), _plane_set(planes2, "planes2")
    if not isinstance(pose, Pose) or pose.shape != ():
        raise ValueError("pose: expected an unbatched Pose (cam2_from_cam1)")
    m = index_pairs(matches, len(p1), len(p2))
    if m.size:
        n1, d1 = view1_in_camera2(p1, pose)
        dn = np.linalg.norm(n1[m[:, 0]] - p2.normals[m[:, 1]], axis=1)
        dd = np.abs(d1[m[:, 0]] - p2.offsets[m[:, 1]])
        bad = np.flatnonzero(~((dn < tol) & (dd < tol)))
        if bad.size:
            a, b = m[bad[0]]
            raise ValueError(f"matches: GT planes {a} (view 1) and {b} (view 2) disagree under the pose by "
                             f"{dn[bad[0]]:.3g} in normal and {dd[bad[0]]:.3g} m in offset (tol {tol:g})")
    return reconstruct(p1, p2, m, pose, K, images=images, image_size=image_size, merge="view1", max_depth_m=max_depth_m)
