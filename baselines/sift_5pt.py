"""sift-5pt: relative pose from SIFT keypoints and the 5-point solver, a stand-in for the paper's
keypoint baselines (SuperGlue / LoFTR + "5-point solver + RANSAC", paper section on baselines).

SIFT over both whole images (``planegeom.keypoints``), Lowe's ratio test, ``cv2.findEssentialMat``
with USAC_MAGSAC, ``cv2.recoverPose`` (cheirality). The essential matrix fixes the translation only up
to scale, so the returned translation has the initial translation's length. When the estimate fails
(too few matches or inliers, no essential matrix), the rotation is the identity, as the paper does
for failed keypoint baselines (following SparsePlanes), the translation the initial one, and the
status "failed"; the failure rate is the share of such results.

Convention: OpenCV camera frames; ``recoverPose`` returns ``cam2_from_cam1`` (X2 = R X1 + t).
Registered through the ``planegeom.refiners`` entry point ``sift-5pt``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planegeom import validate
from planegeom.keypoints import FeatureCache, SiftOptions, check_matching_options, image_matches, require_images
from planegeom.pose import Pose
from planegeom.problem import RefineResult
from planegeom.refiners.image import ImageRefiner
from planegeom.rotations import project_to_so3

__all__ = ["Sift5ptOptions", "Sift5ptRefiner", "essential_pose"]


@dataclass(frozen=True)
class Sift5ptOptions:
    """sift: detection settings; ratio: Lowe's ratio; ransac_threshold_px: MAGSAC++'s maximum
    epipolar error (pixels); ransac_confidence, ransac_max_iters: its stopping rule; min_inliers:
    fewer essential-matrix inliers passing the cheirality check than this is a failure."""

    sift: SiftOptions = field(default_factory=SiftOptions)
    ratio: float = 0.8
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.999
    ransac_max_iters: int = 1000
    min_inliers: int = 15

    def __post_init__(self):
        check_matching_options(self, min_inliers=5, model="an essential matrix")


def essential_pose(points1, points2, K, options: Sift5ptOptions = Sift5ptOptions()):
    """Relative pose from matched pixels by MAGSAC++ on the essential matrix and the cheirality check.

    points1, points2: (N, 2) pixel positions (x, y) in views 1 and 2; K (3, 3) intrinsics of both.
    Returns (R (3, 3), unit t (3,), inliers (N,) bool) of ``cam2_from_cam1``, or None when fewer than
    ``min_inliers`` matches support a pose (or fewer than 5 matches are given).
    """
    import cv2

    p1 = validate.as_float(points1, "points1", trailing=(2,))
    p2 = validate.as_float(points2, "points2", trailing=(2,))
    if p1.ndim != 2 or p1.shape != p2.shape:
        raise ValueError(f"points1, points2: expected two arrays (N, 2) of the same shape, got {p1.shape} and {p2.shape}")
    K = validate.as_float(K, "K", trailing=(3, 3))
    if len(p1) < max(5, options.min_inliers):
        return None
    E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.USAC_MAGSAC, prob=options.ransac_confidence,
                                   threshold=options.ransac_threshold_px, maxIters=options.ransac_max_iters)
    if E is None or mask is None or E.shape[0] < 3 or not np.all(np.isfinite(E)):
        return None
    # Several stacked solutions can come back (3k x 3); the first is the one RANSAC scored best.
    count, R, t, pose_mask = cv2.recoverPose(np.ascontiguousarray(E[:3]), p1, p2, K, mask=mask.copy())
    if count < options.min_inliers or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    t = t.ravel()
    return project_to_so3(R), t / np.linalg.norm(t), pose_mask.ravel() > 0


class Sift5ptRefiner(ImageRefiner):
    """sift-5pt: whole-image SIFT matches, 5-point MAGSAC++, translation scaled to the initial length.

    Needs image1 and image2 (ValueError naming the missing one), not the planes. Status "ok", or
    "failed" with the identity rotation and the initial translation. ``cache`` (a ``FeatureCache``)
    may be shared with other pixel-based refiners; by default each ``refine_batch`` uses its own.
    """

    name = "sift-5pt"
    Options = Sift5ptOptions
    requires = frozenset({"images"})

    def _solve_one(self, p, cache: FeatureCache) -> RefineResult:
        image1, image2 = require_images(p, self.name)
        points1, points2 = image_matches(image1, image2, self.options.sift, self.options.ratio, cache)
        est = essential_pose(points1, points2, p.K, self.options)
        if est is None:
            return RefineResult(Pose.trusted(np.eye(3), p.initial.t), status="failed")
        R, t_unit, _ = est
        return RefineResult(Pose.trusted(R, t_unit * np.linalg.norm(p.initial.t)), status="ok")
