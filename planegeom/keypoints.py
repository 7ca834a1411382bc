"""SIFT keypoints and their matches for the pixel-based refiners (Homo-Ref, Nume-Ref-I, sift-5pt).

Features are detected once per image (``sift_features``; an explicit ``FeatureCache`` reuses them
across the refiners and problems of a batch). Matches are nearest neighbours in descriptor space that
pass Lowe's ratio test. For a plane correspondence, only keypoints inside the (eroded) masks of the two
matched planes take part, and the putative matches are filtered by a plane homography fitted with
OpenCV's USAC (MAGSAC++) RANSAC (``plane_matches``); its inliers are the plane's keypoint matches.

Convention: pixel coordinates (x, y) = (column, row), OpenCV's: the centre of the top-left pixel is
(0, 0). Colour images are (H, W, 3) RGB and are converted to grey before detection. OpenCV is
imported inside the functions that use it, so importing this module (and ``planegeom``) stays cheap.
Reference: research/baselines.md section 1.3 (SparsePlanes' per-plane SIFT matching).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from . import validate
from .problem import PairProblem

__all__ = ["SiftOptions", "SiftFeatures", "FeatureCache", "sift_features", "ratio_matches", "points_in_mask",
           "PlaneMatchOptions", "PlaneMatch", "eroded_mask", "plane_matches", "image_matches", "require_images", "require_masks",
           "check_matching_options"]


def _positive_int(value, name: str, *, allow_zero: bool = False) -> int:
    return validate.integer(value, name, minimum=0 if allow_zero else 1)


@dataclass(frozen=True)
class SiftOptions:
    """OpenCV SIFT settings: max_features (0 keeps every keypoint, else the strongest ones),
    contrast_threshold, edge_threshold and sigma as in ``cv2.SIFT_create`` (OpenCV's defaults);
    image_scale in (0, 1]: detect on the image resized by this factor (area averaging), which makes
    detection about 1 / image_scale² faster; points are returned in full-image pixels."""

    max_features: int = 0
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    sigma: float = 1.6
    image_scale: float = 1.0

    def __post_init__(self):
        _positive_int(self.max_features, "max_features", allow_zero=True)
        for name in ("contrast_threshold", "edge_threshold", "sigma"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        s = validate.finite_scalar(self.image_scale, "image_scale", positive_only=True)
        if s > 1:
            raise ValueError(f"image_scale: expected a factor in (0, 1], got {s}")


@dataclass(frozen=True, eq=False)
class SiftFeatures:
    """Keypoints of one image: points (N, 2) float64 pixel positions (x, y); descriptors (N, 128) float32."""

    points: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def _grey(image, name: str) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3) or img.size == 0:
        raise ValueError(f"{name}: expected a non-empty uint8 image (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else np.ascontiguousarray(img)


def _detect(grey: np.ndarray, options: SiftOptions) -> SiftFeatures:
    import cv2

    sift = cv2.SIFT_create(nfeatures=options.max_features, contrastThreshold=options.contrast_threshold,
                           edgeThreshold=options.edge_threshold, sigma=options.sigma)
    s = options.image_scale
    if s != 1.0:
        H, W = grey.shape
        grey = cv2.resize(grey, (max(1, round(W * s)), max(1, round(H * s))), interpolation=cv2.INTER_AREA)
        sx, sy = grey.shape[1] / W, grey.shape[0] / H
    keypoints, descriptors = sift.detectAndCompute(grey, None)
    points = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)
    if s != 1.0:  # pixel centres: x_full + 0.5 = (x_small + 0.5) / scale
        points = (points + 0.5) / np.array([sx, sy]) - 0.5
    descriptors = np.zeros((0, 128), np.float32) if descriptors is None else descriptors.astype(np.float32, copy=False)
    points.flags.writeable = False
    descriptors.flags.writeable = False
    return SiftFeatures(points, descriptors)


class FeatureCache:
    """SIFT features of recently seen images, keyed by the image's bytes and the SIFT options.

    Pass one cache to several refiners (or keep one per refiner) so each image is detected once;
    at most ``max_images`` entries are kept (least recently used dropped first). Not thread-safe.
    """

    def __init__(self, max_images: int = 64):
        self.max_images = _positive_int(max_images, "max_images")
        self._entries: OrderedDict = OrderedDict()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def features(self, image, options: SiftOptions, name: str = "image") -> SiftFeatures:
        """The SIFT features of ``image`` (detected now or reused)."""
        grey = _grey(image, name)
        key = (grey.shape, hashlib.blake2b(grey.data, digest_size=16).digest(), options)
        hit = self._entries.get(key)
        if hit is not None:
            self._entries.move_to_end(key)
            self.hits += 1
            return hit
        self.misses += 1
        feats = _detect(grey, options)
        self._entries[key] = feats
        if len(self._entries) > self.max_images:
            self._entries.popitem(last=False)
        return feats


def sift_features(image, options: SiftOptions = SiftOptions(), cache: FeatureCache | None = None,
                  name: str = "image") -> SiftFeatures:
    """SIFT keypoints and descriptors of one uint8 image (H, W) or (H, W, 3) RGB.

    cache: a ``FeatureCache`` to reuse earlier detections, or None to detect now; name: the argument
    named in errors. Deterministic: the same image and options give the same bytes.
    """
    if not isinstance(options, SiftOptions):
        raise ValueError(f"options: expected SiftOptions, got {type(options).__name__}")
    if cache is None:
        return _detect(_grey(image, name), options)
    if not isinstance(cache, FeatureCache):
        raise ValueError(f"cache: expected a FeatureCache or None, got {type(cache).__name__}")
    return cache.features(image, options, name)


def ratio_matches(descriptors1: np.ndarray, descriptors2: np.ndarray, ratio: float) -> np.ndarray:
    """Nearest-neighbour matches (K, 2) int (rows index descriptors1, descriptors2) that pass Lowe's ratio test.

    descriptors1 (N1, D), descriptors2 (N2, D) float32; a match is kept when its L2 distance is below
    ``ratio`` times the second-nearest distance. With fewer than two candidates in descriptors2
    nothing can pass the test and no match is returned.
    """
    import cv2

    ratio = validate.finite_scalar(ratio, "ratio", positive_only=True)
    if len(descriptors1) == 0 or len(descriptors2) < 2:
        return np.zeros((0, 2), np.int64)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(np.ascontiguousarray(descriptors1, np.float32),
                                               np.ascontiguousarray(descriptors2, np.float32), k=2)
    pairs = [(a.queryIdx, a.trainIdx) for a, b in knn if a.distance < ratio * b.distance]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def points_in_mask(points: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N,) bool: which pixel positions (N, 2) (x, y) fall on a True pixel of mask (H, W) (nearest pixel)."""
    H, W = mask.shape
    col = np.rint(points[:, 0]).astype(np.int64)
    row = np.rint(points[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    out = np.zeros(len(points), bool)
    out[inside] = mask[row[inside], col[inside]]
    return out


@dataclass(frozen=True)
class PlaneMatchOptions:
    """How keypoint matches of a plane correspondence are found.

    sift: detection settings; ratio: Lowe's ratio; mask_erosion_px: the plane masks are eroded by this
    many pixels first (keypoints on a boundary mix two planes); ransac_threshold_px: MAGSAC++'s
    maximum reprojection error of the plane homography; ransac_confidence, ransac_max_iters: its
    stopping rule; min_inliers: fewer homography inliers than this and the plane gets no matches.
    """

    sift: SiftOptions = field(default_factory=SiftOptions)
    ratio: float = 0.8
    mask_erosion_px: int = 2
    ransac_threshold_px: float = 3.0
    ransac_confidence: float = 0.999
    ransac_max_iters: int = 2000
    min_inliers: int = 12

    def __post_init__(self):
        _positive_int(self.mask_erosion_px, "mask_erosion_px", allow_zero=True)
        check_matching_options(self, min_inliers=4, model="a homography")


def check_matching_options(options, *, min_inliers: int, model: str) -> None:
    """Validate the shared fields of a keypoint-matching options dataclass: ``sift`` (SiftOptions),
    ``ratio`` in (0, 1], ``ransac_threshold_px`` > 0, ``ransac_confidence`` in (0, 1),
    ``ransac_max_iters`` >= 1 and ``min_inliers`` >= the least number of matches ``model`` needs."""
    if not isinstance(options.sift, SiftOptions):
        raise ValueError(f"sift: expected SiftOptions, got {type(options.sift).__name__}")
    r = validate.finite_scalar(options.ratio, "ratio", positive_only=True)
    if r > 1:
        raise ValueError(f"ratio: expected a value in (0, 1], got {r}")
    validate.finite_scalar(options.ransac_threshold_px, "ransac_threshold_px", positive_only=True)
    c = validate.finite_scalar(options.ransac_confidence, "ransac_confidence", positive_only=True)
    if c >= 1:
        raise ValueError(f"ransac_confidence: expected a value in (0, 1), got {c}")
    _positive_int(options.ransac_max_iters, "ransac_max_iters")
    if _positive_int(options.min_inliers, "min_inliers") < min_inliers:
        raise ValueError(f"min_inliers: {model} needs at least {min_inliers} matches, got {options.min_inliers}")


@dataclass(frozen=True, eq=False)
class PlaneMatch:
    """Keypoint matches of one plane correspondence.

    points1, points2: (K, 2) float64 pixel positions (x, y) in views 1 and 2, the homography's RANSAC
    inliers (K = 0 when it failed); homography: (3, 3) view-1 to view-2 pixel homography fitted by
    RANSAC (scale as OpenCV returns it, H[2, 2] = 1), or None when fewer than ``min_inliers`` matches
    support one; num_putative: matches inside both masks that passed the ratio test.
    """

    points1: np.ndarray
    points2: np.ndarray
    homography: np.ndarray | None
    num_putative: int

    @property
    def num_inliers(self) -> int:
        return int(self.points1.shape[0])


def require_images(problem, refiner: str):
    """(image1, image2) of a ``PairProblem``; ValueError naming image1 / image2 when one is missing."""
    for name in ("image1", "image2"):
        if getattr(problem, name) is None:
            raise ValueError(f"{name}: the refiner {refiner!r} needs both images, but the problem has no {name}")
    return problem.image1, problem.image2


def require_masks(problem, refiner: str):
    """(masks1 (M1, H, W), masks2 (M2, H, W)) of a ``PairProblem``, checked against the image sizes."""
    image1, image2 = require_images(problem, refiner)
    out = []
    for name, planes, image in (("planes1", problem.planes1, image1), ("planes2", problem.planes2, image2)):
        if planes.masks is None:
            raise ValueError(f"{name}.masks: the refiner {refiner!r} needs plane masks, but {name} has none")
        if planes.masks.shape[1:] != image.shape[:2]:
            raise ValueError(f"{name}.masks: expected full-resolution masks (M, {image.shape[0]}, {image.shape[1]}) "
                             f"like the image, got {planes.masks.shape}")
        out.append(planes.masks)
    return tuple(out)


def eroded_mask(mask: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) bool mask eroded by a disc of radius ``pixels`` (0: unchanged); outside the image counts as False."""
    import cv2

    if pixels == 0:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    return cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def _fit_plane(f1: SiftFeatures, f2: SiftFeatures, sel1: np.ndarray, sel2: np.ndarray,
               options: PlaneMatchOptions) -> PlaneMatch:
    import cv2

    i1, i2 = np.flatnonzero(sel1), np.flatnonzero(sel2)
    pairs = ratio_matches(f1.descriptors[i1], f2.descriptors[i2], options.ratio)
    if len(pairs) < options.min_inliers:
        return PlaneMatch(np.zeros((0, 2)), np.zeros((0, 2)), None, len(pairs))
    p1, p2 = f1.points[i1[pairs[:, 0]]], f2.points[i2[pairs[:, 1]]]
    H, inl = cv2.findHomography(p1, p2, cv2.USAC_MAGSAC, options.ransac_threshold_px,
                                maxIters=options.ransac_max_iters, confidence=options.ransac_confidence)
    if (H is None or inl is None or int(inl.sum()) < options.min_inliers or not np.all(np.isfinite(H))
            or np.linalg.matrix_rank(H, tol=1e-9 * np.abs(H).max()) < 3):  # MAGSAC++ can return a singular H
        return PlaneMatch(np.zeros((0, 2)), np.zeros((0, 2)), None, len(pairs))
    keep = inl.ravel().astype(bool)
    return PlaneMatch(p1[keep], p2[keep], H, len(pairs))


def plane_matches(problem, options: PlaneMatchOptions = PlaneMatchOptions(), cache: FeatureCache | None = None,
                  refiner: str = "plane_matches") -> list[PlaneMatch]:
    """Keypoint matches of every plane correspondence of a ``PairProblem``, in match order.

    For row j of ``problem.matches`` = (a, b): SIFT keypoints of image 1 inside the eroded mask of
    planes1[a], those of image 2 inside planes2[b], ratio-test matches between them, then a MAGSAC++
    homography (``cv2.findHomography`` with ``USAC_MAGSAC``) whose inliers are kept. Needs both images
    and both planes' full-resolution masks (ValueError naming image1 / image2 / planes1.masks /
    planes2.masks otherwise); ``refiner`` names the caller in those errors.
    """
    if not isinstance(problem, PairProblem):
        raise ValueError(f"problem: expected a PairProblem, got {type(problem).__name__}")
    if not isinstance(options, PlaneMatchOptions):
        raise ValueError(f"options: expected PlaneMatchOptions, got {type(options).__name__}")
    masks1, masks2 = require_masks(problem, refiner)
    if problem.num_matches == 0:
        return []
    f1 = sift_features(problem.image1, options.sift, cache, "image1")
    f2 = sift_features(problem.image2, options.sift, cache, "image2")
    inside1, inside2 = {}, {}
    for a in np.unique(problem.matches[:, 0]):
        inside1[a] = points_in_mask(f1.points, eroded_mask(masks1[a], options.mask_erosion_px))
    for b in np.unique(problem.matches[:, 1]):
        inside2[b] = points_in_mask(f2.points, eroded_mask(masks2[b], options.mask_erosion_px))
    return [_fit_plane(f1, f2, inside1[a], inside2[b], options) for a, b in problem.matches]


def image_matches(image1, image2, options: SiftOptions = SiftOptions(), ratio: float = 0.8,
                  cache: FeatureCache | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test SIFT matches over two whole images: (points1 (K, 2), points2 (K, 2)) pixel positions (x, y)."""
    f1 = sift_features(image1, options, cache, "image1")
    f2 = sift_features(image2, options, cache, "image2")
    pairs = ratio_matches(f1.descriptors, f2.descriptors, ratio)
    return f1.points[pairs[:, 0]], f2.points[pairs[:, 1]]
