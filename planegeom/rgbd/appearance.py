"""Appearance descriptors of planes: hue-saturation histograms of the image inside each mask.

Why a colour histogram: it is computed in about a millisecond per frame, it does not depend on the
plane's shape in the image (which changes with the viewpoint far more than its colours do), and it
needs no texture: the walls, floors and cabinets of indoor RGB-D frames are often too plain for
keypoints (on four wide ICL-NUIM pairs whole-image SIFT gave 13 to 92 ratio-test matches, and the
5-point poses from them were 14 to 179 degrees off), while paint, wood and fabric colours tell them apart. Hue and saturation only
(no value) make it insensitive to shading. Histograms are square-rooted and normalised (Hellinger),
so the dot product of two descriptors is the Bhattacharyya coefficient of the histograms, in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate

__all__ = ["HistogramOptions", "colour_histograms", "appearance_affinity"]


@dataclass(frozen=True)
class HistogramOptions:
    """hue_bins, saturation_bins: the 2-D histogram's bins (8 x 4: coarse enough to be stable across
    views, fine enough to separate wood from paint); min_pixels: masks with fewer (counted) pixels
    get a uniform histogram (no information); pixel_step: every 2nd row and column is counted (a
    quarter of the work; a histogram of thousands of pixels hardly changes)."""

    hue_bins: int = 8
    saturation_bins: int = 4
    min_pixels: int = 20
    pixel_step: int = 2

    def __post_init__(self):
        for name in ("hue_bins", "saturation_bins", "min_pixels", "pixel_step"):
            validate.integer(getattr(self, name), name, minimum=1)


def colour_histograms(image: np.ndarray, masks: np.ndarray, options: HistogramOptions = HistogramOptions()) -> np.ndarray:
    """(M, hue_bins * saturation_bins) Hellinger-normalised hue-saturation histograms of image (H, W, 3)
    uint8 RGB inside each of the masks (M, H, W) bool."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image: expected uint8 (H, W, 3) RGB, got {img.dtype} {img.shape}")
    m = np.asarray(masks)
    if m.dtype != np.bool_ or m.ndim != 3 or m.shape[1:] != img.shape[:2]:
        raise ValueError(f"masks: expected bool (M, {img.shape[0]}, {img.shape[1]}), got {m.dtype} {m.shape}")
    hb, sb = options.hue_bins, options.saturation_bins
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)      # OpenCV: hue 0..179, saturation 0..255
    code = (hsv[..., 0].astype(np.int64) * hb // 180) * sb + hsv[..., 1].astype(np.int64) * sb // 256
    D = hb * sb
    out = np.full((len(m), D), 1.0 / np.sqrt(D))
    step = options.pixel_step
    code, m = code[::step, ::step], m[:, ::step, ::step]
    for k in range(len(m)):  # masks may overlap: each pixel counts for every mask it is in
        hist = np.bincount(code[m[k]], minlength=D).astype(np.float64)
        if hist.sum() >= options.min_pixels:
            out[k] = np.sqrt(hist / hist.sum())
    return out


def appearance_affinity(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """(M1, M2) Bhattacharyya coefficients in [0, 1] of two sets of ``colour_histograms``."""
    e1 = validate.as_float(e1, "e1", min_ndim=2)
    e2 = validate.as_float(e2, "e2", min_ndim=2)
    if e1.shape[1] != e2.shape[1]:
        raise ValueError(f"e1, e2: descriptors of different lengths, {e1.shape[1]} and {e2.shape[1]}")
    return np.clip(e1 @ e2.T, 0.0, 1.0)
