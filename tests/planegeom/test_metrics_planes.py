"""The plane reconstruction AP on hand-made cases whose answer is known by construction."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planegeom.metrics_planes import (
    NO_LIMIT,
    PAPER_AP_SETTINGS,
    APSetting,
    PlaneAPCounts,
    average_precision,
    entry_mask_iou,
    first_free_hits,
    mask_iou,
    plane_ap_counts,
    plane_errors,
)

COLUMNS = ["ap_all_1m_30deg", "ap_minus_offset_1m_30deg", "ap_minus_normal_1m_30deg",
           "ap_all_0.5m_15deg", "ap_minus_offset_0.5m_15deg", "ap_minus_normal_0.5m_15deg",
           "ap_all_0.2m_5deg", "ap_minus_offset_0.2m_5deg", "ap_minus_normal_0.2m_5deg"]


def _planes(n):
    """n distinct planes: normals spread over a half sphere, offsets 1, 2, ... metres."""
    a = np.linspace(0.2, 2.8, n)
    normals = np.stack([np.cos(a), np.sin(a), np.full(n, 0.3)], 1)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True), np.arange(1.0, n + 1)


def _single_view_case(n, view=0):
    """n GT entries, all single planes of one view, each with its own disjoint mask."""
    normals, offsets = _planes(n)
    sources = np.full((n, 2), -1)
    sources[:, view] = np.arange(n)
    iou = np.eye(n)
    return normals, offsets, sources, (iou, np.zeros((0, 0))) if view == 0 else (np.zeros((0, 0)), iou)


def _ap(normals_p, offsets_p, scores, sources_p, normals_g, offsets_g, sources_g, iou1, iou2):
    return plane_ap_counts(normals_p, offsets_p, scores, sources_p, normals_g, offsets_g, sources_g, iou1, iou2).ap()


def test_the_paper_columns_in_table_order():
    assert list(PAPER_AP_SETTINGS) == COLUMNS
    assert PAPER_AP_SETTINGS["ap_all_0.5m_15deg"] == APSetting(0.5, 15.0, 0.5)
    assert PAPER_AP_SETTINGS["ap_minus_offset_0.2m_5deg"] == APSetting(0.5, 5.0, NO_LIMIT)
    assert PAPER_AP_SETTINGS["ap_minus_normal_1m_30deg"] == APSetting(0.5, NO_LIMIT, 1.0)


def test_the_paper_columns_match_tables_json(shared_dir):
    import json

    table = json.loads((shared_dir / "paper" / "tables.json").read_text())["tables"]["3DPlane"]
    assert table["columns"] == list(PAPER_AP_SETTINGS)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_exact_planes_score_100_everywhere(n):
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    ap = _ap(normals, offsets, np.ones(n), sources, normals, offsets, sources, i1, i2)
    assert ap == {c: 100.0 for c in COLUMNS}


def test_two_planes_one_per_view_and_their_merge():
    normals, offsets = _planes(3)
    # GT: a single plane in each view and one merged pair
    sources = np.array([[0, -1], [-1, 0], [1, 1]])
    i1, i2 = np.eye(2), np.eye(2)
    ap = _ap(normals, offsets, np.ones(3), sources, normals, offsets, sources, i1, i2)
    assert set(ap.values()) == {100.0}


def test_a_dropped_plane_costs_its_share_of_recall():
    n = 4
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    keep = [0, 1, 3]
    ap = _ap(normals[keep], offsets[keep], np.ones(3), sources[keep], normals, offsets, sources, i1, i2)
    assert ap == pytest.approx({c: 100.0 * 3 / 4 for c in COLUMNS}, abs=1e-12)


def test_a_plane_moved_beyond_a_threshold_is_a_false_positive_there():
    n = 4
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    moved = offsets.copy()
    moved[3] += 0.3          # within 1 m and 0.5 m, beyond 0.2 m
    # the moved plane scores lowest: it comes last, so only recall is lost where it misses
    scores = np.array([1.0, 1.0, 1.0, 0.5])
    ap = _ap(normals, moved, scores, sources, normals, offsets, sources, i1, i2)
    for c in COLUMNS:
        missed = c in ("ap_all_0.2m_5deg", "ap_minus_normal_0.2m_5deg")
        assert ap[c] == pytest.approx(75.0 if missed else 100.0, abs=1e-12), c


def test_a_plane_moved_with_a_tied_score_is_ranked_first_when_listed_last():
    # official order: argsort(scores)[::-1]; ties come last-listed first, so the false positive leads:
    # precisions 0, 1/2, 2/3, 3/4 -> interpolated 3/4 at each of the three recall steps of 1/4
    n = 4
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    moved = offsets.copy()
    moved[3] += 1.5          # beyond every offset threshold
    ap = _ap(normals, moved, np.ones(n), sources, normals, offsets, sources, i1, i2)
    for c in COLUMNS:
        assert ap[c] == pytest.approx(100.0 * (9 / 16 if "minus_offset" not in c else 1.0), abs=1e-12), c


def test_a_normal_rotated_by_10_degrees_fails_only_the_5_degree_normal_columns():
    n = 3
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    axis = np.cross(normals[2], [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    tilted = normals.copy()
    tilted[2] = c * normals[2] + s * np.cross(axis, normals[2])     # rotated by 10° about axis
    ap = _ap(tilted, offsets, np.array([1.0, 1.0, 0.1]), sources, normals, offsets, sources, i1, i2)
    for col in COLUMNS:
        fails = col in ("ap_all_0.2m_5deg", "ap_minus_offset_0.2m_5deg")
        assert ap[col] == pytest.approx(100.0 * (2 / 3 if fails else 1.0), abs=1e-12), col


def test_duplicate_detections_are_false_positives_by_list_order():
    n = 3
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    # a fourth prediction: plane 0 again, listed last but scored highest; the list order makes the
    # first copy the true positive, so the top-scored detection is a false positive: AP = 3/4
    pn, pd = np.concatenate([normals, normals[:1]]), np.concatenate([offsets, offsets[:1]])
    ps = np.concatenate([sources, sources[:1]])
    iou = np.concatenate([i1, i1[:1]])
    ap = _ap(pn, pd, np.array([0.9, 0.9, 0.9, 1.0]), ps, normals, offsets, sources, iou, i2)
    assert set(np.round(list(ap.values()), 12)) == {75.0}
    # scored lowest instead, the duplicate comes after every true positive: AP = 100
    ap = _ap(pn, pd, np.array([0.9, 0.9, 0.9, 0.1]), ps, normals, offsets, sources, iou, i2)
    assert set(ap.values()) == {100.0}


def test_npos_counts_gt_entries_of_pairs_without_predictions():
    normals, offsets, sources, (i1, i2) = _single_view_case(2)
    full = plane_ap_counts(normals, offsets, np.ones(2), sources, normals, offsets, sources, i1, i2)
    empty = plane_ap_counts(np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 2), int), normals, offsets,
                            sources, np.zeros((0, 2)), np.zeros((0, 0)))
    pooled = full + empty
    assert pooled.npos == 4 and pooled.detections == 2
    assert set(pooled.ap().values()) == {50.0}


def test_ties_in_score_are_taken_last_listed_first():
    # [TP, FP] tied: the FP ranks first -> precision 1/2 at recall 1
    assert average_precision(np.array([True, False]), np.ones(2), 1) == 0.5
    assert average_precision(np.array([False, True]), np.ones(2), 1) == 1.0
    # distinct scores sort regardless of list order
    assert average_precision(np.array([True, False]), np.array([0.9, 0.1]), 1) == 1.0


def test_voc_average_precision_by_hand():
    # ranks: TP, FP, TP, FP, TP with npos 4 -> precisions 1, 1/2, 2/3, 2/4, 3/5; interpolated
    # 1 at recall 1/4, 2/3 at 2/4, 3/5 at 3/4, 0 after: AP = (1 + 2/3 + 3/5) / 4
    tp = np.array([True, False, True, False, True])
    scores = np.array([5.0, 4, 3, 2, 1])
    assert average_precision(tp, scores, 4) == pytest.approx((1 + 2 / 3 + 3 / 5) / 4, abs=1e-15)
    assert average_precision(np.zeros(0, bool), np.zeros(0), 3) == 0.0


def test_first_free_hits_takes_the_first_gt_even_when_taken():
    # prediction 1 hits GT 0 (taken) and GT 1 (free): the official argmax takes GT 0, a duplicate
    assert first_free_hits(np.array([[True, True], [True, True]])).tolist() == [True, False]
    assert first_free_hits(np.array([[False, True], [True, True]])).tolist() == [True, True]
    assert first_free_hits(np.zeros((3, 0), bool)).tolist() == [False] * 3


def test_entry_iou_table():
    iou1 = np.array([[0.8, 0.1], [0.2, 0.6]])
    iou2 = np.array([[0.7, 0.0], [0.3, 0.9]])
    pred = np.array([[0, -1], [-1, 1], [1, 0]])       # single view 1, single view 2, merged
    gt = np.array([[0, -1], [-1, 0], [1, 1]])
    out = entry_mask_iou(pred, gt, iou1, iou2)
    expect = np.array([
        [0.8, 0.0, iou1[0, 1]],                        # single v1: same view; other view 0; vs merged: view-1 IoU
        [0.0, iou2[1, 0], iou2[1, 1]],
        [iou1[1, 0], iou2[0, 0], (iou1[1, 1] + iou2[0, 1]) / 2],
    ])
    assert np.array_equal(out, expect)


def test_mask_iou_and_plane_errors():
    a = np.zeros((2, 4, 4), bool)
    a[0, :2] = True
    a[1, :, :1] = True
    b = np.zeros((2, 4, 4), bool)
    b[0, :1] = True
    iou = mask_iou(a, b)
    assert iou[0, 0] == 0.5 and iou[1, 0] == pytest.approx(1 / 7) and iou[0, 1] == 0.0 and iou[1, 1] == 0.0
    normal, offset = plane_errors([[0, 0, 1.0]], [2.0], [[0, 0, -1.0], [1.0, 0, 0]], [1.5, 2.0])
    assert normal[0, 0] == 0.0 and normal[0, 1] == pytest.approx(90.0) and offset.tolist() == [[0.5, 0.0]]


@given(st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_any_subset_of_exact_planes_scores_its_recall(n, seed):
    rng = np.random.default_rng(seed)
    normals, offsets, sources, (i1, i2) = _single_view_case(n)
    keep = np.flatnonzero(rng.random(n) < 0.6)
    ap = _ap(normals[keep], offsets[keep], rng.random(keep.size), sources[keep], normals, offsets, sources, i1, i2)
    assert all(v == pytest.approx(100.0 * keep.size / n, abs=1e-12) for v in ap.values())


def test_bad_inputs():
    with pytest.raises(ValueError, match="npos"):
        average_precision(np.array([True]), np.ones(1), 0)
    with pytest.raises(ValueError, match="true positives"):
        average_precision(np.array([True, True]), np.ones(2), 1)
    with pytest.raises(ValueError, match="scores"):
        average_precision(np.array([True]), np.ones(2), 1)
    with pytest.raises(ValueError, match="masks_a"):
        mask_iou(np.zeros((1, 2, 2)), np.zeros((1, 2, 2), bool))
    with pytest.raises(ValueError, match="mask sizes"):
        mask_iou(np.zeros((1, 2, 2), bool), np.zeros((1, 3, 2), bool))
    with pytest.raises(ValueError, match="sources_pred"):
        entry_mask_iou(np.array([[-1, -1]]), np.zeros((0, 2), int), np.zeros((1, 0)), np.zeros((1, 0)))
    with pytest.raises(ValueError, match="iou1"):
        entry_mask_iou(np.array([[3, -1]]), np.array([[0, -1]]), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="npos"):
        PlaneAPCounts(("a",), np.zeros((1, 0), bool), np.zeros(0), 0).ap()
    with pytest.raises(ValueError, match="settings"):
        normals, offsets, sources, (i1, i2) = _single_view_case(1)
        plane_ap_counts(normals, offsets, np.ones(1), sources, normals, offsets, sources, i1, i2, settings={})
    with pytest.raises(ValueError, match="min_iou"):
        APSetting(min_iou=-1.0)
