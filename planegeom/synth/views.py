"""Ground truth of a rendered view pair: visible planes, correspondences, camera-frame planes, overlap.

Convention: world frame z up; cameras OpenCV; ``world_from_cam`` maps camera to world coordinates;
planes in a camera frame as everywhere (unit n from the camera towards the plane, offset d > 0).
Pixel (u, v) is the centre of column u, row v (integer coordinates, as SparsePlanes lifts pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate
from ..planes import PlaneSet, normal_rank
from ..camera import pixel_rays
from ..pose import Pose

__all__ = ["visible_planes", "shared_planes", "image_overlap", "views_cannot_overlap", "PairGroundTruth",
           "pair_ground_truth"]


def _area_fractions(plane_id: np.ndarray, slots: int) -> np.ndarray:
    """(n, slots - 1) share of each image covered by plane ids 0 .. slots - 2, for label images
    (n, H * W) with -1 for no plane."""
    from . import _compiled  # imports numba on first use
    counts = np.empty((plane_id.shape[0], slots - 1), dtype=np.int64)
    _compiled.plane_pixel_counts(np.ascontiguousarray(plane_id), counts)
    return counts / plane_id.shape[1]


def visible_planes(plane_id: np.ndarray, min_area_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(ids, area fractions) of the plane ids covering at least ``min_area_fraction`` of the image,
    ids ascending; plane_id (H, W) int with -1 for no plane."""
    frac = _area_fractions(plane_id.reshape(1, -1), int(plane_id.max()) + 2)[0]
    ids = np.flatnonzero(frac >= min_area_fraction)
    return ids, frac[ids]


def shared_planes(plane_id1, plane_id2, min_area_fraction: float):
    """Number of plane ids visible (``visible_planes``) in both label images: an int for (H, W) images,
    (...,) ints for stacks (..., H, W) of image pairs."""
    a, b = np.asarray(plane_id1), np.asarray(plane_id2)
    lead = a.shape[:-2]
    n = int(np.prod(lead, dtype=np.int64))
    if n == 0:
        return np.zeros(lead, dtype=np.int64)
    slots = int(max(a.max(), b.max())) + 2     # id + 1, with 0 for no plane
    visible = [_area_fractions(x.reshape(n, -1), slots) >= min_area_fraction for x in (a, b)]
    shared = np.count_nonzero(visible[0] & visible[1], axis=1)
    return int(shared[0]) if lead == () else shared.reshape(lead)


def image_overlap(depth1, depth2, cam2_from_cam1: Pose, K, *, rel_tol: float = 0.03, abs_tol: float = 0.02):
    """Share of image 1's pixels whose surface point is seen in image 2, averaged with the reverse.

    depth1, depth2: (H, W) z-depths (inf where nothing was hit), or stacks (..., H, W) of pairs with
    ``cam2_from_cam1`` of batch shape (...); K: (3, 3) intrinsics of these images. Returns a float, or
    (...,) floats. A point is seen when it projects inside image 2 in front of the camera and its depth
    agrees with image 2's depth there within ``rel_tol``·z + ``abs_tol`` (not occluded).
    """
    depth1, depth2 = np.asarray(depth1, dtype=np.float64), np.asarray(depth2, dtype=np.float64)
    H, W = depth1.shape[-2:]
    lead = depth1.shape[:-2]
    n = int(np.prod(lead, dtype=np.int64))
    if n == 0:
        return np.zeros(lead)
    from . import _compiled  # imports numba on first use
    K = np.asarray(K, dtype=np.float64)
    rays = pixel_rays(K, (W, H)).reshape(-1, 3)
    R = np.ascontiguousarray(cam2_from_cam1.R.reshape(n, 3, 3))
    t = np.ascontiguousarray(cam2_from_cam1.t.reshape(n, 3))
    Rt = np.ascontiguousarray(np.swapaxes(R, -1, -2))
    back = -np.einsum("nij,nj->ni", Rt, t)
    a, b = np.ascontiguousarray(depth1.reshape(n, -1)), np.ascontiguousarray(depth2.reshape(n, -1))
    fwd, rev = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    camera = (rays, K[0, 0], K[0, 2], K[1, 1], K[1, 2], W, H, float(rel_tol), float(abs_tol))  # K has no skew
    _compiled.seen_counts(a, b, R, t, *camera, fwd)
    _compiled.seen_counts(b, a, Rt, back, *camera, rev)
    overlap = 0.5 * (fwd / a.shape[1] + rev / a.shape[1])
    return float(overlap[0]) if lead == () else overlap.reshape(lead)


def views_cannot_overlap(world_from_cam1: Pose, world_from_cam2: Pose, K, size, bounds) -> np.ndarray:
    """(...) True where ``image_overlap`` of the two views is 0 for any scene inside ``bounds``.

    world_from_cam1, world_from_cam2: cameras of one batch shape (...); K: (3, 3) intrinsics of the
    images, of ``size`` = (W, H) pixels; bounds: (2, 3) lowest and highest corner of a box holding the
    scene (metres, world frame). A camera sees only points of its pyramid: apex at the camera, edges
    along its corner pixels' rays, cut at the box's farthest z-depth. Where one face plane of the other
    camera's image pyramid (left, right, top, bottom, or image plane) has all five corners of that
    pyramid outside it, with a pixel and a centimetre to spare, no point of the first image can be
    counted as seen in the second; when that holds both ways the overlap is 0. False does not mean
    the views overlap. This lets screening skip rendering such pairs.
    """
    for name, pose in (("world_from_cam1", world_from_cam1), ("world_from_cam2", world_from_cam2)):
        if not isinstance(pose, Pose):
            raise ValueError(f"{name}: expected a Pose, got {type(pose).__name__}")
    if world_from_cam1.shape != world_from_cam2.shape:
        raise ValueError(f"world_from_cam1, world_from_cam2: expected one batch shape, got {world_from_cam1.shape} "
                         f"and {world_from_cam2.shape}")
    K, size = validate.intrinsics(K), validate.image_size(size)
    box = validate.as_float(bounds, "bounds", trailing=(2, 3))
    if box.shape != (2, 3) or np.any(box[0] > box[1]):
        raise ValueError(f"bounds: expected (2, 3) lowest and highest corners, lowest <= highest, got {box.tolist()}")
    lead = world_from_cam1.shape
    blind = _views_cannot_overlap(world_from_cam1.R.reshape(-1, 3, 3), world_from_cam1.t.reshape(-1, 3),
                                  world_from_cam2.R.reshape(-1, 3, 3), world_from_cam2.t.reshape(-1, 3),
                                  K, size, box)
    return blind.reshape(lead)


#: Corners (8, 3) of a box as indices into its (lowest, highest) rows, one per axis.
_BOX_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
#: Slack of ``views_cannot_overlap``: far more than the rounding of the overlap's own arithmetic.
_BLIND_MARGIN_PX, _BLIND_MARGIN_M = 1.0, 0.01


def _views_cannot_overlap(R1, t1, R2, t2, K, size, box) -> np.ndarray:
    """``views_cannot_overlap`` of cameras (B, 3, 3), (B, 3) each, unchecked."""
    from . import _compiled  # imports numba on first use
    W, H = size
    # (3, 4) rays of the corner pixels, those of ``image_overlap``'s points
    rays = np.ascontiguousarray(pixel_rays(K, (W, H))[[0, 0, -1, -1], [0, -1, 0, -1]].T)
    m = _BLIND_MARGIN_PX
    bounds_px = np.array([-0.5 - m, W - 0.5 + m, -0.5 - m, H - 0.5 + m])
    out = np.empty(len(t1), dtype=bool)
    _compiled.cannot_overlap(np.ascontiguousarray(R1), np.ascontiguousarray(t1), np.ascontiguousarray(R2),
                             np.ascontiguousarray(t2), np.ascontiguousarray(K), rays,
                             np.ascontiguousarray(box[_BOX_CORNERS, [0, 1, 2]]), bounds_px, _BLIND_MARGIN_M, out)
    return out


@dataclass(frozen=True, eq=False)
class PairGroundTruth:
    """Ground truth of one view pair.

    pose: ``cam2_from_cam1``; world_from_cam1, world_from_cam2: the cameras; ids1, ids2: (M1,), (M2,)
    scene plane instances visible in each view (ascending); planes1, planes2: their camera-frame
    planes with (M, H, W) masks at render resolution; matches: (K, 2) indices into (ids1, ids2) of the
    same instance; overlap: ``image_overlap``; rank: ``normal_rank`` of the matched view-1 normals.
    """

    pose: Pose
    world_from_cam1: Pose
    world_from_cam2: Pose
    ids1: np.ndarray
    ids2: np.ndarray
    planes1: PlaneSet
    planes2: PlaneSet
    matches: np.ndarray
    overlap: float
    rank: int


def pair_ground_truth(scene, world_from_cam1: Pose, world_from_cam2: Pose, plane_id1, depth1, plane_id2, depth2, K, *,
                      min_area_fraction: float, overlap: float | None = None) -> PairGroundTruth:
    """Assemble a ``PairGroundTruth`` from the two rendered views of ``scene`` (a ``planegeom.scenes.Scene``;
    plane ids and depths at one resolution, K the intrinsics of that resolution); ``overlap``: the
    ``image_overlap`` of these depths when the caller has already computed it."""
    pose = world_from_cam2.inverse().compose(world_from_cam1)
    views = []
    for w, pid in ((world_from_cam1, plane_id1), (world_from_cam2, plane_id2)):
        ids, _ = visible_planes(pid, min_area_fraction)
        n, d = scene.planes_in_camera(w)
        n, d = n[ids], d[ids]
        masks = pid[None] == ids[:, None, None]
        # Normals rotated from the scene's unit normals, and a plane seen from its visible side has d > 0:
        # no checks needed unless a plane without any pixel was kept (min_area_fraction 0), which the
        # checked constructor refuses when it is behind the camera.
        views.append((ids, PlaneSet.trusted(n, d, masks) if d.min(initial=np.inf) > 0 else PlaneSet(n, d, masks=masks)))
    (ids1, ps1), (ids2, ps2) = views
    from . import _compiled  # imports numba on first use
    matches = np.empty((min(len(ids1), len(ids2)), 2), dtype=np.int64)   # rows (i, j): ids1[i] == ids2[j]
    matches = matches[:_compiled.common_indices(ids1, ids2, matches)]
    shared = len(matches)
    rank = int(normal_rank(ps1.normals[matches[:, 0]])) if shared else 0
    overlap = image_overlap(depth1, depth2, pose, K) if overlap is None else float(overlap)
    return PairGroundTruth(pose, world_from_cam1, world_from_cam2, ids1, ids2, ps1, ps2, matches, overlap, rank)
