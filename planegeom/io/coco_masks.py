"""COCO segmentation masks: polygons and run-length encodings to and from boolean masks.

Polygons are lists ``[x0, y0, x1, y1, ...]`` in pixel coordinates with pixel centres at integers
(the SparsePlanes / PlaneFormers annotations trace their masks at half-pixel offsets, so their
vertices lie between pixel centres); an object's polygons are united, and a pixel is inside when its
centre is (an even-odd scanline fill, hand-written because OpenCV's ``fillPoly`` also fills the
pixels an edge passes through; pycocotools' rasteriser may differ at the boundary). Run-length encodings follow COCO: ``{"size": [H, W], "counts": ...}`` over the mask in
column-major order, starting with a run of zeros; ``counts`` is a list (uncompressed) or COCO's
compressed string. pycocotools is not a dependency; its string codec is a dozen lines, written here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["polygons_to_mask", "mask_to_polygons", "rle_encode", "rle_decode", "segmentation_to_mask"]

def _fill(xy: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixels (H, W) whose centres lie inside the closed polygon xy (V, 2), even-odd rule, half-open
    spans [x_left, x_right) on each row (so a shared edge belongs to one side only)."""
    mask = np.zeros((height, width + 1), np.int32)
    x0, y0 = xy[:, 0], xy[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    lo, hi = max(0, int(np.ceil(xy[:, 1].min()))), min(height - 1, int(np.floor(xy[:, 1].max())))
    if lo > hi:
        return np.zeros((height, width), bool)
    rows = np.arange(lo, hi + 1, dtype=np.float64)[:, None]
    crosses = ((y0 <= rows) & (rows < y1)) | ((y1 <= rows) & (rows < y0))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = x0 + (rows - y0) * (x1 - x0) / (y1 - y0)
    r, e = np.nonzero(crosses)
    cols = np.clip(np.ceil(x[r, e]), 0, width).astype(np.int64)
    np.add.at(mask, (r + lo, cols), 1)
    return (np.cumsum(mask, axis=1)[:, :width] % 2).astype(bool)


def polygons_to_mask(polygons, height: int, width: int) -> np.ndarray:
    """Boolean (H, W) mask of the union of COCO polygons (a list of flat [x, y, ...] lists): the pixels
    whose centres (integer coordinates) lie inside."""
    mask = np.zeros((height, width), bool)
    for k, poly in enumerate(polygons):
        xy = np.asarray(poly, dtype=np.float64)
        if xy.ndim != 1 or len(xy) < 6 or len(xy) % 2 or not np.all(np.isfinite(xy)):
            raise ValueError(f"segmentation: polygon {k} is not a flat list of at least three (x, y) vertices")
        mask |= _fill(xy.reshape(-1, 2), height, width)
    return mask


def mask_to_polygons(mask: np.ndarray) -> list[list[float]]:
    """COCO polygons of a boolean mask, one per outer boundary, traced a quarter pixel outside its
    boundary pixels' centres (on the mask upsampled twice), so ``polygons_to_mask`` fills back exactly
    the mask's pixels; holes are not represented (a polygon list cannot hold them) and fill in."""
    import cv2

    m = np.ascontiguousarray(mask, dtype=np.uint8)
    up = np.repeat(np.repeat(m, 2, axis=0), 2, axis=1)
    contours, _ = cv2.findContours(up, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        xy = c.reshape(-1, 2).astype(np.float64) / 2 - 0.25   # upsampled pixel u has its centre at u / 2 - 0.25
        out.append([float(v) for v in xy.ravel()])
    return out


def rle_encode(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE ``{"size": [H, W], "counts": [...]}`` of a boolean (H, W) mask."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask: expected a 2-D boolean array, got shape {m.shape}")
    flat = m.ravel(order="F")
    edges = np.concatenate([[0], np.flatnonzero(flat[1:] != flat[:-1]) + 1, [flat.size]])
    counts = np.diff(edges).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts
    return {"size": [int(m.shape[0]), int(m.shape[1])], "counts": counts}


def _decode_counts(s: str) -> list[int]:
    """COCO's compressed counts string (pycocotools ``rleFrString``): 5 bits per character, offset 48,
    a continuation bit, sign extension, and counts after the second stored as differences."""
    counts, p = [], 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p, k = p + 1, k + 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_decode(rle: dict) -> np.ndarray:
    """Boolean (H, W) mask of a COCO RLE (counts as a list or a compressed string)."""
    try:
        H, W = (int(v) for v in rle["size"])
        counts = rle["counts"]
    except (KeyError, TypeError, ValueError):
        raise ValueError("segmentation: an RLE needs 'size' [H, W] and 'counts'") from None
    if isinstance(counts, str):
        counts = _decode_counts(counts)
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim != 1 or np.any(counts < 0) or counts.sum() != H * W:
        raise ValueError(f"segmentation: RLE counts do not cover a {H} x {W} mask")
    values = np.arange(len(counts)) % 2 == 1
    return np.repeat(values, counts).reshape((H, W), order="F")


def segmentation_to_mask(segmentation, height: int, width: int) -> np.ndarray:
    """The (H, W) mask of a COCO ``segmentation``: a polygon list or an RLE dict."""
    if isinstance(segmentation, dict):
        mask = rle_decode(segmentation)
        if mask.shape != (height, width):
            raise ValueError(f"segmentation: RLE of size {list(mask.shape)}, but the image is {height} x {width}")
        return mask
    if isinstance(segmentation, list):
        return polygons_to_mask(segmentation, height, width)
    raise ValueError(f"segmentation: expected a polygon list or an RLE dict, got {type(segmentation).__name__}")
