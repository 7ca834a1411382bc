"""Planes of a depth image with Open3D: segmentation on a coarse grid, then full-resolution masks.

Two segmenters, both Open3D's, on the camera points of every ``stride``-th pixel:

* ``"patches"``: ``PointCloud.detect_planar_patches`` (Araújo and Oliveira's robust planar patch
  detector on KNN normals); each patch's points are those inside its oriented box, largest patch first;
* ``"ransac"``: ``PointCloud.segment_plane`` (RANSAC) run again on what is left, each plane's inliers
  split into 8-connected image regions (a plane's separate pieces become separate instances).

Then every pixel of a ``refine_stride`` grid takes the label of its nearest grid cell (a cell with no
plane takes a neighbour's), keeps it when it lies within ``distance_m + distance_rel * z`` of that
plane, the planes are refitted to their pixels (least squares) and tested once more; planes with fewer
than ``min_area_fraction`` of the pixels are dropped, and the label image is enlarged to full
resolution for the masks. The result is a ``PlaneSet`` with (M, H, W) masks, largest plane first.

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
from ..planes import PlaneSet
from .frames import RGBDFrame
from .geometry import fit_labelled_planes, lift_depth

__all__ = ["PlaneExtractionOptions", "PlaneExtraction", "extract_planes", "EXTRACTION_METHODS"]

EXTRACTION_METHODS = ("patches", "ransac")


@dataclass(frozen=True)
class PlaneExtractionOptions:
    """method: "patches" or "ransac" (module docstring); stride: segmentation grid step in pixels (8:
    80 x 60 points of a 640 x 480 frame, where both segmenters take 30 to 80 ms); refine_stride: the
    grid on which masks are tested and planes refitted (4); distance_m, distance_rel: a pixel belongs
    to its plane within 2 cm + 1 % of its depth (about a Kinect's depth noise at 2 to 3 m); min_area_fraction: smaller
    planes are dropped (0.4 % of the frame, 1,229 pixels at 640 x 480); max_planes: at most this many, the
    largest (20); knn, normal_variance_deg, coplanarity_deg, outlier_ratio: ``detect_planar_patches``
    (Open3D's defaults, KNN 20 for the normals and the patches); ransac_distance_m, ransac_iterations:
    ``segment_plane``'s inlier distance (2 cm) and iterations (200); jitter_m: the seeded jitter of the
    points before patch detection (10 µm); seed: the seed of the jitter and of Open3D's generator."""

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
    seed: int = 0

    def __post_init__(self):
        validate.option(self.method, "method", EXTRACTION_METHODS)
        for name in ("stride", "refine_stride", "max_planes", "knn", "ransac_iterations"):
            validate.integer(getattr(self, name), name, minimum=1)
        validate.integer(self.seed, "seed", minimum=0)
        for name in ("distance_m", "normal_variance_deg", "coplanarity_deg", "ransac_distance_m"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        for name in ("distance_rel", "jitter_m"):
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
    try:
        import open3d
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("planegeom.rgbd needs Open3D: pip install open3d-cpu") from exc
    return open3d


def _segment_patches(X: np.ndarray, valid: np.ndarray, min_points: int, o: PlaneExtractionOptions) -> np.ndarray:
    o3d = _open3d()
    pts = X[valid]
    where = np.flatnonzero(valid.ravel())
    jitter = np.random.default_rng(o.seed).normal(0.0, o.jitter_m, pts.shape)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts + jitter))
    search = o3d.geometry.KDTreeSearchParamKNN(knn=o.knn)
    pc.estimate_normals(search)
    patches = pc.detect_planar_patches(normal_variance_threshold_deg=o.normal_variance_deg,
                                       coplanarity_deg=o.coplanarity_deg, outlier_ratio=o.outlier_ratio,
                                       min_plane_edge_length=0.0, min_num_points=0, search_param=search)
    labels = np.full(valid.size, -1, np.int32)
    area = [float(np.prod(np.sort(np.asarray(p.extent))[1:])) for p in patches]
    k = 0
    for i in np.argsort(-np.array(area), kind="stable"):
        inside = np.asarray(patches[i].get_point_indices_within_bounding_box(pc.points), dtype=np.int64)
        inside = inside[labels[where[inside]] < 0]
        if len(inside) >= min_points:
            labels[where[inside]] = k
            k += 1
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
    # A grid cell without a plane takes a neighbour's label (plane borders), then the finer grid is
    # labelled by its nearest cell.
    nearby = cv2.dilate(grid.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    grid = np.where(grid < 0, nearby, grid)
    Xr, vr = lift_depth(frame.depth, frame.K, o.refine_stride)
    nearest = cv2.resize(grid, (vr.shape[1], vr.shape[0]), interpolation=cv2.INTER_NEAREST)
    k = np.maximum(nearest, 0)
    tol = o.distance_m + o.distance_rel * Xr[..., 2]
    for _ in range(2):
        dist = np.abs(np.einsum("hwi,hwi->hw", Xr, normals[k]) - offsets[k])
        label = np.where((nearest >= 0) & vr & (dist < tol), nearest, -1).astype(np.int32)
        normals, offsets, sizes, rms = fit_labelled_planes(Xr.reshape(-1, 3), label.ravel(), M)
    keep = np.flatnonzero(sizes >= max(3, o.min_area_fraction * vr.size))
    keep = keep[np.argsort(-sizes[keep], kind="stable")][: o.max_planes]
    if len(keep) == 0:
        return empty
    full = cv2.resize(label, (W, H), interpolation=cv2.INTER_NEAREST)
    full[frame.depth <= 0] = -1
    masks = full[None] == keep[:, None, None]
    order = np.argsort(-masks.sum(axis=(1, 2)), kind="stable")
    keep, masks = keep[order], masks[order]
    planes = PlaneSet(normals[keep], offsets[keep], masks=masks)
    return PlaneExtraction(planes, masks.sum(axis=(1, 2)), rms[keep], M)
