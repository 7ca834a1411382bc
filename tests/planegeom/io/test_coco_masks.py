import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planegeom.io import coco_masks as cm


def _encode_counts(counts) -> str:
    """COCO's compressed string (pycocotools ``rleToString``), written from its specification."""
    out = []
    for i, x in enumerate(counts):
        if i > 2:
            x -= counts[i - 2]
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


@given(arrays(bool, st.tuples(st.integers(1, 9), st.integers(1, 9))))
def test_rle_round_trips_both_count_forms(mask):
    rle = cm.rle_encode(mask)
    assert rle["size"] == list(mask.shape) and sum(rle["counts"]) == mask.size
    np.testing.assert_array_equal(cm.rle_decode(rle), mask)
    compressed = {"size": rle["size"], "counts": _encode_counts(rle["counts"])}
    np.testing.assert_array_equal(cm.rle_decode(compressed), mask)


def test_rle_is_column_major_and_starts_with_zeros():
    mask = np.array([[1, 0], [1, 1]], bool)
    assert cm.rle_encode(mask)["counts"] == [0, 2, 1, 1]


def test_polygons_fill_back_their_masks():
    mask = np.zeros((40, 50), bool)
    mask[5:20, 10:30] = True
    mask[25:35, 3:8] = True
    mask[30, 40] = True  # a single pixel
    polys = cm.mask_to_polygons(mask)
    assert len(polys) == 3
    np.testing.assert_array_equal(cm.polygons_to_mask(polys, 40, 50), mask)


def test_half_pixel_polygon_covers_the_pixels_inside():
    # A square traced around pixels 2..4 at half-pixel offsets, as the dataset files trace their masks.
    square = [1.5, 1.5, 4.5, 1.5, 4.5, 4.5, 1.5, 4.5]
    mask = cm.polygons_to_mask([square], 8, 8)
    expected = np.zeros((8, 8), bool)
    expected[2:5, 2:5] = True
    np.testing.assert_array_equal(mask, expected)


def test_bad_segmentations():
    with pytest.raises(ValueError, match="polygon 0"):
        cm.segmentation_to_mask([[1.0, 2.0, 3.0]], 4, 4)
    with pytest.raises(ValueError, match="RLE of size"):
        cm.segmentation_to_mask(cm.rle_encode(np.zeros((2, 3), bool)), 4, 4)
    with pytest.raises(ValueError, match="'size'"):
        cm.rle_decode({"counts": [1]})
    with pytest.raises(ValueError, match="polygon list or an RLE"):
        cm.segmentation_to_mask("mask", 4, 4)


@given(arrays(bool, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_polygons_of_any_mask_fill_back_its_pixels_and_its_holes(mask):
    import cv2

    filled = np.zeros(mask.shape, np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    back = cm.polygons_to_mask(cm.mask_to_polygons(mask), *mask.shape)
    assert np.all(back[mask])                    # every pixel of the mask
    np.testing.assert_array_equal(back, filled.astype(bool) | mask)  # plus its holes, nothing else
