"""Planes of a depth image with Open3D: segmentation on a coarse grid, then full-resolution masks.

Two segmenters, both Open3D's, on the camera points of every ``stride``-th pixel:

* ``"patches"``: ``PointCloud.detect_planar_patches`` (Araújo and Oliveira's robust planar patch
  detector) on normals from 5 x 5 windows of the grid (``grid_normals``); a patch claims the points near its plane inside its oriented box widened
  by ``box_margin``, each point going to the nearest claiming patch;
* ``"ransac"``: ``PointCloud.segment_plane`` (RANSAC) run again on what is left, each plane's inliers
  split into 8-connected image regions (a plane's separate pieces become separate instances).

Then every pixel of a ``refine_stride`` grid goes to the nearest of the planes found in its grid cell
or the neighbouring cells, if it lies within ``distance_m + distance_rel * z`` of it; the planes are
refitted to their pixels (least squares) and the pixels assigned once more, now within three times
each plane's RMS distance (at least 5 mm) so that pixels of a neighbouring plane do not tilt it; planes with fewer
than ``min_area_fraction`` of the pixels are dropped, and the label image is enlarged to full
resolution for the masks (on a grid of half the refinement step a pixel off its plane, at a border,
loses its label first). The result is a ``PlaneSet`` with (M, H, W) masks, largest plane first.

Open3D is imported inside the functions. ``detect_planar_patches`` fails (a Qhull error) on patches
whose points are exactly coplanar, as clean synthetic depth gives; the points are therefore jittered
by ``jitter_m`` (10 µm, seeded) first. Open3D's RANSAC draws from its global generator, which is
seeded with ``seed`` before each call.

Convention: OpenCV camera frame, metres; planes ``n . X = d`` with d > 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate
from ..optional import import_optional
from ..planes import PlaneSet
from .frames import RGBDFrame
from .geometry import fit_labelled_planes, lift_depth

__all__ = ["PlaneExtractionOptions", "PlaneExtraction", "extract_planes", "grid_normals", "EXTRACTION_METHODS"]

EXTRACTION_METHODS = ("patches", "ransac")


@dataclass(frozen=True)
class PlaneExtractionOptions:
    """method: "patches" or "ransac" (module docstring); stride: segmentation grid step in pixels (8:
    80 x 60 points of a 640 x 480 frame, where both segmenters take 30 to 80 ms); refine_stride: the
    grid on which masks are tested and planes refitted (4); distance_m, distance_rel: a pixel belongs
    to its plane within 2 cm + 1 % of its depth (about a Kinect's depth noise at 2 to 3 m); min_area_fraction: smaller
    planes are dropped (0.4 % of the frame, 1,229 pixels at 640 x 480); max_planes: at most this many, the
    largest (20); knn, normal_variance_deg, coplanarity_deg, outlier_ratio: ``detect_planar_patches``
    (Open3D's defaults; its neighbour search takes the 20 nearest points); ransac_distance_m, ransac_iterations:
    ``segment_plane``'s inlier distance (2 cm) and iterations (200); jitter_m: the seeded jitter of the
    points before patch detection (10 µm); box_margin: a patch claims points up to this fraction of
    its box's size beyond it (0.1); seed: the seed of the jitter and of Open3D's generator."""

    method: str = "patches"
    stride: int = 8
    refine_stride: int = 4
    distance_m: float = 0.02
    distance_rel: float = 0.01
    min_area_fraction: float = 0.004
    max_planes: int = 20
    knn: int = 20
    normal_variance_deg: float = 60.0
    coplanarity_deg: float = 75.0
    outlier_ratio: float = 0.75
    ransac_distance_m: float = 0.02
    ransac_iterations: int = 200
    jitter_m: float = 1e-5
    box_margin: float = 0.1
    seed: int = 0

    def __post_init__(self):
        validate.option(self.method, "method", EXTRACTION_METHODS)
        for name in ("stride", "refine_stride", "max_planes", "knn", "ransac_iterations"):
            validate.integer(getattr(self, name), name, minimum=1)
        validate.integer(self.seed, "seed", minimum=0)
        for name in ("distance_m", "normal_variance_deg", "coplanarity_deg", "ransac_distance_m"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        for name in ("distance_rel", "jitter_m", "box_margin"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        for name in ("min_area_fraction", "outlier_ratio"):
            v = validate.finite_scalar(getattr(self, name), name, positive_only=True)
            if v >= 1:
                raise ValueError(f"{name}: expected a fraction in (0, 1), got {v}")


@dataclass(frozen=True, eq=False)
class PlaneExtraction:
    """planes: the ``PlaneSet`` with (M, H, W) masks, largest first; pixels: (M,) mask sizes; rms: (M,)
    root-mean-square distance (m) of each plane's refit pixels to it; grid_planes: planes the segmenter found
    on the grid (before the area test)."""

    planes: PlaneSet
    pixels: np.ndarray
    rms: np.ndarray
    grid_planes: int


def _open3d():
    return import_optional("open3d", "render", "planegeom.rgbd")


def grid_normals(X: np.ndarray, valid: np.ndarray, radius: int = 2) -> np.ndarray:
    """Unit normals (h, w, 3) of a grid of camera points (h, w, 3): the least eigenvector of the
    covariance of the valid points in each (2 radius + 1)^2 window (box-filtered moments), turned
    towards the camera; (0, 0, -1) where fewer than 3 points. Replaces a KD-tree KNN search (Open3D's
    ``estimate_normals``) by image filtering: the points of a depth image are already on a grid."""
    import cv2

    size = (2 * radius + 1, 2 * radius + 1)
    w = valid.astype(np.float64)
    P = np.where(valid[..., None], X, 0.0)
    box = lambda a: cv2.boxFilter(a, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    n = box(w)
    safe = np.maximum(n, 1.0)
    mean = np.stack([box(P[..., i]) for i in range(3)], axis=-1) / safe[..., None]
    cov = np.empty(X.shape[:2] + (3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[..., i, j] = cov[..., j, i] = box(P[..., i] * P[..., j]) / safe - mean[..., i] * mean[..., j]
    _, V = np.linalg.eigh(cov)
    normals = V[..., 0]
    normals *= np.where(np.einsum("hwi,hwi->hw", normals, X) > 0, -1.0, 1.0)[..., None]
    normals[n < 3] = (0.0, 0.0, -1.0)
    return normals


def _segment_patches(X: np.ndarray, valid: np.ndarray, min_points: int, o: PlaneExtractionOptions) -> np.ndarray:
    o3d = _open3d()
    pts = X[valid]
    where = np.flatnonzero(valid.ravel())
    jitter = np.random.default_rng(o.seed).normal(0.0, o.jitter_m, pts.shape)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts + jitter))
    search = o3d.geometry.KDTreeSearchParamKNN(knn=o.knn)
    pc.normals = o3d.utility.Vector3dVector(grid_normals(X, valid)[valid])
    patches = pc.detect_planar_patches(normal_variance_threshold_deg=o.normal_variance_deg,
                                       coplanarity_deg=o.coplanarity_deg, outlier_ratio=o.outlier_ratio,
                                       min_plane_edge_length=0.0, min_num_points=0, search_param=search)
    # Open3D's patch boxes fit the patch's inliers tightly (tilted by the robust fit, too thin for
    # the rest of the plane), so a patch claims the points within the inlier distance of its plane
    # whose projection falls in its box widened by ``box_margin``; each point goes to the nearest claim.
    tol = o.distance_m + o.distance_rel * pts[:, 2]
    best = np.full(len(pts), np.inf)
    owner = np.full(len(pts), -1, np.int64)
    for i, p in enumerate(patches):
        R, extent = np.asarray(p.R), np.asarray(p.extent, dtype=np.float64)
        thin = int(np.argmin(extent))
        local = (pts - np.asarray(p.center)) @ R
        dist = np.abs(local[:, thin])
        inside = np.ones(len(pts), bool)
        for a in range(3):
            if a != thin:
                inside &= np.abs(local[:, a]) <= extent[a] / 2 + o.box_margin * extent[a] + o.distance_m
        claim = inside & (dist < tol) & (dist < best)
        best[claim], owner[claim] = dist[claim], i
    counts = np.bincount(owner[owner >= 0], minlength=len(patches))
    order = [i for i in np.argsort(-counts, kind="stable") if counts[i] >= min_points]
    relabel = np.full(len(patches) + 1, -1, np.int32)
    relabel[order] = np.arange(len(order), dtype=np.int32)
    labels = np.full(valid.size, -1, np.int32)
    labels[where] = relabel[owner]
    return labels.reshape(valid.shape)


def _segment_ransac(X: np.ndarray, valid: np.ndarray, min_points: int, o: PlaneExtractionOptions) -> np.ndarray:
    import cv2

    o3d = _open3d()
    pts = X[valid]
    where = np.flatnonzero(valid.ravel())
    left = np.ones(len(pts), bool)
    labels = np.full(valid.size, -1, np.int32)
    k = 0
    for _ in range(2 * o.max_planes):
        rest = np.flatnonzero(left)
        if len(rest) < min_points or k >= o.max_planes:
            break
        o3d.utility.random.seed(o.seed)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[rest]))
        _, inliers = cloud.segment_plane(o.ransac_distance_m, 3, o.ransac_iterations)
        inliers = rest[np.asarray(inliers, dtype=np.int64)]
        if len(inliers) < min_points:
            break
        left[inliers] = False
        grid = np.zeros(valid.size, np.uint8)
        grid[where[inliers]] = 1
        n, comp, stats, _ = cv2.connectedComponentsWithStats(grid.reshape(valid.shape), connectivity=8)
        for c in range(1, n):
            if stats[c, cv2.CC_STAT_AREA] >= min_points:
                labels[(comp == c).ravel()] = k
                k += 1
    return labels.reshape(valid.shape)


def extract_planes(frame: RGBDFrame, options: PlaneExtractionOptions = PlaneExtractionOptions()) -> PlaneExtraction:
    """The planes of one RGB-D frame's depth (module docstring), as a ``PlaneSet`` with full-resolution masks."""
    import cv2

    if not isinstance(frame, RGBDFrame):
        raise ValueError(f"frame: expected an RGBDFrame, got {type(frame).__name__}")
    if not isinstance(options, PlaneExtractionOptions):
        raise ValueError(f"options: expected PlaneExtractionOptions, got {type(options).__name__}")
    o = options
    H, W = frame.depth.shape
    Xg, vg = lift_depth(frame.depth, frame.K, o.stride)
    min_grid = max(3, int(np.ceil(o.min_area_fraction * vg.size)))
    segment = _segment_patches if o.method == "patches" else _segment_ransac
    grid = segment(Xg, vg, min_grid, o) if vg.sum() >= min_grid else np.full(vg.shape, -1, np.int32)
    M = int(grid.max()) + 1
    empty = PlaneExtraction(PlaneSet(np.zeros((0, 3)), np.zeros(0), masks=np.zeros((0, H, W), bool)),
                            np.zeros(0, np.int64), np.zeros(0), M)
    if M == 0:
        return empty
    normals, offsets, _, _ = fit_labelled_planes(Xg.reshape(-1, 3), grid.ravel(), M)
    # Each plane may claim the pixels of its grid cells and of their neighbours (its borders); a pixel
    # goes to the claiming plane it is nearest to, within the tolerance.
    Xr, vr = lift_depth(frame.depth, frame.K, o.refine_stride)
    size = (vr.shape[1], vr.shape[0])
    kernel = np.ones((3, 3), np.uint8)
    claims = np.stack([cv2.resize(cv2.dilate((grid == k).astype(np.uint8), kernel), size,
                                  interpolation=cv2.INTER_NEAREST) for k in range(M)]).astype(bool)
    tol = np.broadcast_to(o.distance_m + o.distance_rel * Xr[..., 2], (M,) + vr.shape)
    rms = None   # the planes' fit residuals, from the first pass
    for it in range(2):
        dist = np.abs(np.einsum("hwi,mi->mhw", Xr, normals) - offsets[:, None, None])
        if it:  # the second pass keeps a plane's pixels within 3 sigma of it (at least 5 mm)
            tol = np.minimum(tol, np.maximum(3.0 * rms, 0.005)[:, None, None])
        dist = np.where(claims & vr & (dist < tol), dist, np.inf)
        nearest = np.argmin(dist, axis=0)
        label = np.where(np.isfinite(np.min(dist, axis=0)), nearest, -1).astype(np.int32)
        normals, offsets, sizes, rms = fit_labelled_planes(Xr.reshape(-1, 3), label.ravel(), M)
    keep = np.flatnonzero(sizes >= max(3, o.min_area_fraction * vr.size))
    keep = keep[np.argsort(-sizes[keep], kind="stable")][: o.max_planes]
    if len(keep) == 0:
        return empty
    # On a grid of half the refinement step a pixel keeps its label only when it lies on that plane
    # (plane borders); the masks are that label image enlarged to full resolution.
    step = max(1, o.refine_stride // 2)
    Xh, vh = lift_depth(frame.depth, frame.K, step)
    half = cv2.resize(label, (vh.shape[1], vh.shape[0]), interpolation=cv2.INTER_NEAREST)
    k = np.maximum(half, 0)
    on_plane = np.abs(np.einsum("hwi,hwi->hw", Xh, normals[k]) - offsets[k]) < o.distance_m + o.distance_rel * Xh[..., 2]
    half[~(vh & on_plane)] = -1
    full = cv2.resize(half, (W, H), interpolation=cv2.INTER_NEAREST)
    full[frame.depth <= 0] = -1
    masks = full[None] == keep[:, None, None]
    order = np.argsort(-masks.sum(axis=(1, 2)), kind="stable")
    keep, masks = keep[order], masks[order]
    planes = PlaneSet(normals[keep], offsets[keep], masks=masks)
    return PlaneExtraction(planes, masks.sum(axis=(1, 2)), rms[keep], M)
