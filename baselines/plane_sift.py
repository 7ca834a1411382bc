"""Keypoint matches inside matched planes from SIFT on plane-rectified images (SparsePlanes' local refinement).

For each plane (research/baselines.md section 1.3): back-project the corners of its mask's bounding box
onto the plane, lay an in-plane frame on them, warp the image and the mask to a fronto-parallel view
at a fixed resolution, erode the mask and run SIFT inside it. A matched plane pair then gets Lowe
ratio-test matches, filtered by an affine RANSAC between the two rectified views, and mapped back to
integer image pixels.

Convention: OpenCV camera frame, metres; planes ``n . X = d`` with n pointing from the camera to the
plane; pixels are (column, row) with integer coordinates at pixel centres (no +0.5 offset), so a pixel
u lifts to ``X = d / (n . K^-1 u~) K^-1 u~``. Images are uint8 (H, W) or (H, W, 3); a colour image is
given to OpenCV SIFT as it is (SIFT converts it to grey with BGR weights, as in SparsePlanes, which
passes RGB images).

Deliberate differences from the SparsePlanes code, none of which changes a result by more than
rounding: the plane normal is used as given (the original divides the plane vector by ``|p| + 1e-5``),
and the in-plane x axis is normalised without the original's ``+1e-5`` inside the norm. Where the
original raises and skips the plane (no descriptors, a box corner whose ray misses the plane, an empty
warp, RANSAC without a model), this module returns no keypoints for that plane, explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from planegeom import validate
from planegeom.problem import PairProblem

__all__ = [
    "PlaneSiftOptions",
    "PlaneFeatures",
    "lift_pixels",
    "mask_box_corners",
    "rectifying_homography",
    "plane_features",
    "match_plane_features",
    "plane_keypoint_matches",
    "problem_keypoint_matches",
]


@dataclass(frozen=True)
class PlaneSiftOptions:
    """Constants of SparsePlanes' rectified plane SIFT (research/baselines.md 1.3), original values as defaults.

    pixels_per_metre: rectified resolution; max_extent_px: the rectified image's larger side is
    shrunk to at most this (the original ties it to 10 m at 500 px/m); erode_kernel, erode_iterations:
    square erosion of the warped mask (no keypoints at the plane boundary); contrast_threshold,
    sigma: OpenCV SIFT parameters; ratio: Lowe's ratio test (strict <); min_affine_matches: fewer
    ratio-test matches than this give no keypoints, otherwise an affine RANSAC keeps the inliers;
    ransac_threshold_frac: its reprojection threshold as a fraction of the larger x / y extent of the
    first view's matched rectified keypoints.
    """

    pixels_per_metre: float = 500.0
    max_extent_px: float = 5000.0
    erode_kernel: int = 5
    erode_iterations: int = 5
    contrast_threshold: float = 0.01
    sigma: float = 0.8
    ratio: float = 0.7
    min_affine_matches: int = 3
    ransac_threshold_frac: float = 0.01

    def __post_init__(self):
        for name in ("pixels_per_metre", "max_extent_px", "contrast_threshold", "sigma"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        validate.finite_scalar(self.ransac_threshold_frac, "ransac_threshold_frac", nonneg=True)
        r = validate.finite_scalar(self.ratio, "ratio", positive_only=True)
        if r > 1:
            raise ValueError(f"ratio: expected a value in (0, 1], got {r}")
        for name, low in (("erode_kernel", 1), ("erode_iterations", 0), ("min_affine_matches", 3)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {v!r}")


@dataclass(frozen=True, eq=False)
class PlaneFeatures:
    """SIFT features of one plane in its rectified view.

    homography: (3, 3) image pixels -> rectified pixels, or None when the plane could not be
    rectified; keypoints: (K, 2) float rectified (x, y) positions; descriptors: (K, 128) float32.
    """

    homography: np.ndarray | None
    keypoints: np.ndarray
    descriptors: np.ndarray

    @classmethod
    def empty(cls, homography=None) -> PlaneFeatures:
        return cls(homography, np.zeros((0, 2)), np.zeros((0, 128), np.float32))


def _rays(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    uv1 = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    return uv1 @ np.linalg.inv(K).T


def lift_pixels(pixels, normal, offset, K) -> np.ndarray:
    """Points of the plane ``n . X = d`` seen at pixels: ``X = d / (n . K^-1 u~) K^-1 u~``.

    pixels: (N, 2) (column, row); normal: (3,) unit; offset: metres; K: (3, 3). Returns (N, 3) metres;
    rows whose ray does not meet the plane in front of the camera (n . K^-1 u~ <= 0) are NaN.
    """
    px = validate.as_float(pixels, "pixels", trailing=(2,))
    n = validate.unit_vectors(normal, "normal")
    d = validate.finite_scalar(offset, "offset")
    K = validate.as_float(K, "K", trailing=(3, 3))
    rays = _rays(px, K)
    den = rays @ n
    out = np.full(rays.shape, np.nan)
    ok = den > 0
    out[ok] = (d / den[ok])[:, None] * rays[ok]
    return out


def mask_box_corners(mask) -> np.ndarray:
    """The 4 corners of a mask's bounding box (x, y, w, h), x0 = first column, w = last - first + 1,
    in SparsePlanes' order (x, y), (x + w, y), (x, y + h), (x + w, y + h); (4, 2) float (column, row).

    mask: (H, W) bool with at least one pixel.
    """
    m = np.asarray(mask)
    if m.dtype != np.bool_ or m.ndim != 2:
        raise ValueError(f"mask: expected a bool (H, W) array, got {m.dtype} {m.shape}")
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask: empty (no pixel set)")
    x, y = float(cols[0]), float(rows[0])
    w, h = float(cols[-1] + 1) - x, float(rows[-1] + 1) - y
    return np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]])


def rectifying_homography(mask, normal, offset, K, options: PlaneSiftOptions = PlaneSiftOptions()):
    """The homography from image pixels to the plane's fronto-parallel view, and that view's size.

    The mask's box corners are lifted onto the plane; the in-plane frame has x along corner 0 -> 1,
    z along the normal and y = z x x; in-plane metres are scaled by ``pixels_per_metre`` and shifted
    to start at 0, and the whole view is shrunk uniformly if its larger side exceeds
    ``max_extent_px``. Returns (H (3, 3), (width, height) ints, truncated as in the original), or
    None when a corner's ray misses the plane in front of the camera.
    """
    corners = mask_box_corners(mask)
    P = lift_pixels(corners, normal, offset, K)
    if not np.all(np.isfinite(P)):
        return None
    x_hat = P[1] - P[0]
    x_hat /= np.linalg.norm(x_hat)
    y_hat = np.cross(np.asarray(normal, float), x_hat)
    rect = np.stack([(P - P[0]) @ x_hat, (P - P[0]) @ y_hat], axis=1) * options.pixels_per_metre
    rect -= rect.min(axis=0)
    largest = rect.max()
    if largest > options.max_extent_px:
        rect *= options.max_extent_px / largest
    H = cv2.getPerspectiveTransform(corners.astype(np.float32), rect.astype(np.float32))
    return H, (int(rect[:, 0].max()), int(rect[:, 1].max()))


def plane_features(image, mask, normal, offset, K, options: PlaneSiftOptions = PlaneSiftOptions()) -> PlaneFeatures:
    """SIFT keypoints and descriptors of one plane in its rectified view (see the module docstring).

    image: uint8 (H, W) or (H, W, 3); mask: bool (H, W), the plane's pixels; normal (3,), offset
    (metres) of the plane; K (3, 3).
    """
    if not np.asarray(mask).any():
        return PlaneFeatures.empty()
    rect = rectifying_homography(mask, normal, offset, K, options)
    if rect is None:
        return PlaneFeatures.empty()
    H, size = rect
    if min(size) < 1:
        return PlaneFeatures.empty(H)
    warped = cv2.warpPerspective(np.ascontiguousarray(image), H, size)
    warped_mask = cv2.warpPerspective(np.asarray(mask, np.uint8), H, size)
    kernel = np.ones((options.erode_kernel, options.erode_kernel), np.uint8)
    warped_mask = cv2.erode(warped_mask, kernel, iterations=options.erode_iterations)
    sift = cv2.SIFT_create(contrastThreshold=options.contrast_threshold, sigma=options.sigma)
    kps, des = sift.detectAndCompute(warped, warped_mask)
    if des is None or len(kps) == 0:
        return PlaneFeatures.empty(H)
    return PlaneFeatures(H, np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2), des)


def _to_image_pixels(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ np.linalg.inv(H).T
    return np.round(q[:, :2] / q[:, 2:]).astype(np.int64)


def match_plane_features(f1: PlaneFeatures, f2: PlaneFeatures, options: PlaneSiftOptions = PlaneSiftOptions()):
    """Keypoint matches between one plane's features in view 1 and its match's in view 2.

    Brute-force L2 2-nearest neighbours with Lowe's ratio test; with at least ``min_affine_matches``
    survivors an OpenCV affine RANSAC (on the rectified positions truncated to integers, as the
    original) keeps the inliers, with fewer none are kept. Matches map back to image pixels through
    the inverse homographies and are rounded. Returns (uv1 (k, 2), uv2 (k, 2)) int64 (column, row).
    """
    none = (np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64))
    if len(f1.descriptors) < 2 or len(f2.descriptors) < 2:  # the original's knn step fails or returns nothing
        return none
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(f1.descriptors, f2.descriptors, k=2)
    good = [(m.queryIdx, m.trainIdx) for m, n in knn if m.distance < options.ratio * n.distance]
    if len(good) < options.min_affine_matches:
        return none
    q, t = np.array(good).T
    src = f1.keypoints[q].astype(np.int32)
    dst = f2.keypoints[t].astype(np.int32)
    threshold = float(max(np.ptp(src[:, 0]), np.ptp(src[:, 1]))) * options.ransac_threshold_frac
    _, inliers = cv2.estimateAffine2D(src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), method=cv2.RANSAC,
                                      ransacReprojThreshold=threshold)
    if inliers is None:
        return none
    keep = inliers.ravel() == 1
    return _to_image_pixels(f1.homography, f1.keypoints[q[keep]]), _to_image_pixels(f2.homography, f2.keypoints[t[keep]])


def _check_view(image, planes, tag: str):
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"image{tag}: expected a uint8 image (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
    if planes.masks is None:
        raise ValueError(f"planes{tag}.masks: plane SIFT needs each plane's image mask, got None")
    if planes.masks.shape[1:] != img.shape[:2]:
        raise ValueError(f"planes{tag}.masks: expected masks of the image size {img.shape[:2]}, got {planes.masks.shape[1:]}")
    return img


def plane_keypoint_matches(image1, image2, planes1, planes2, matches, K, options: PlaneSiftOptions = PlaneSiftOptions()):
    """Pixel matches inside every matched plane pair.

    image1, image2: uint8 (H, W) or (H, W, 3); planes1, planes2: ``PlaneSet``s with masks (M_i, H, W);
    matches: (M, 2) int plane index pairs; K: (3, 3). Features are computed once per plane.
    Returns a tuple of M pairs (uv1 (k_i, 2), uv2 (k_i, 2)) of int64 pixels (column, row), in match order.
    """
    img1, img2 = _check_view(image1, planes1, "1"), _check_view(image2, planes2, "2")
    m = np.asarray(matches)
    if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2:
        raise ValueError(f"matches: expected an integer array (M, 2), got {m.dtype} {m.shape}")
    for col, ps, tag in ((0, planes1, "planes1"), (1, planes2, "planes2")):
        if m.size and (m[:, col].min() < 0 or m[:, col].max() >= len(ps)):
            raise ValueError(f"matches: column {col} indexes {tag} ({len(ps)} planes) out of range")
    K = validate.as_float(K, "K", trailing=(3, 3))
    cache: dict[tuple[int, int], PlaneFeatures] = {}

    def features(view: int, i: int) -> PlaneFeatures:
        if (view, i) not in cache:
            img, ps = (img1, planes1) if view == 0 else (img2, planes2)
            cache[view, i] = plane_features(img, ps.masks[i], ps.normals[i], ps.offsets[i], K, options)
        return cache[view, i]

    return tuple(match_plane_features(features(0, int(i)), features(1, int(j)), options) for i, j in m)


def problem_keypoint_matches(problem: PairProblem, matches, options: PlaneSiftOptions = PlaneSiftOptions()):
    """``plane_keypoint_matches`` on a problem's images, or None when it has no images.

    matches: (M, 2) plane index pairs (the problem's own candidates or an assignment chosen by a
    method). A problem with only one of its two images is an error.
    """
    if problem.image1 is None and problem.image2 is None:
        return None
    if problem.image1 is None or problem.image2 is None:
        raise ValueError("image1, image2: plane SIFT needs both images, got only one")
    return plane_keypoint_matches(problem.image1, problem.image2, problem.planes1, problem.planes2, matches,
                                  problem.K, options)
