"""Matching precision / recall / F (IoU >= 0.5 rule) and IPAA-X on hand-made cases."""

import numpy as np
import pytest

from planegeom.metrics_matching import (
    IPAA_LEVELS,
    MatchingCounts,
    best_gt_planes,
    ipaa_error,
    ipaa_table,
    matching_counts,
)


def test_predictions_on_the_gt_planes_are_correct_exactly_when_they_are_gt_pairs():
    eye = np.eye(3)
    gt = np.array([[0, 0], [1, 2]])
    c = matching_counts(np.array([[0, 0], [1, 2], [2, 1]]), gt, eye, eye)
    assert (c.true_positives, c.predicted, c.actual) == (2, 3, 2)
    assert c.precision == pytest.approx(2 / 3) and c.recall == 1.0 and c.f_score == pytest.approx(0.8)


def test_the_iou_rule_maps_each_prediction_to_its_best_gt_plane():
    # view 1: prediction 0 overlaps GT 1 best (0.6), prediction 1 only weakly (0.4 < 0.5)
    iou1 = np.array([[0.2, 0.6], [0.4, 0.1]])
    iou2 = np.array([[0.9]])
    gt = np.array([[1, 0], [0, 0]])
    c = matching_counts(np.array([[0, 0], [1, 0]]), gt, iou1, iou2)
    assert c.true_positives == 1        # (0, 0) -> GT (1, 0); (1, 0) has no GT plane in view 1
    assert best_gt_planes(iou1).tolist() == [1, -1]
    assert best_gt_planes(np.array([[0.5, 0.5]])).tolist() == [0]           # first on ties, >= 0.5
    assert best_gt_planes(np.zeros((2, 0))).tolist() == [-1, -1]


def test_two_predictions_on_one_gt_pair_count_twice_as_the_official_code():
    iou = np.array([[1.0], [0.8]])
    c = matching_counts(np.array([[0, 0], [1, 0]]), np.array([[0, 0]]), iou, np.array([[1.0]]))
    assert (c.true_positives, c.predicted, c.actual) == (2, 2, 1) and c.recall == 2.0


def test_counts_pool_over_pairs():
    a, b = MatchingCounts(1, 2, 4), MatchingCounts(3, 3, 4)
    pooled = a + b
    assert pooled == MatchingCounts(4, 5, 8)
    assert pooled.as_dict()["precision_pct"] == 80.0 and pooled.as_dict()["recall_pct"] == 50.0
    empty = MatchingCounts(0, 0, 0)
    assert np.isnan(empty.precision) and np.isnan(empty.recall) and np.isnan(empty.f_score)


def test_ipaa_error_counts_wrong_decisions():
    gt = np.array([[0, 0], [1, 1]])
    # 3 + 3 planes, 2 GT pairs: 4 decisions
    assert ipaa_error(gt, gt, 3, 3) == 0.0
    assert ipaa_error(gt[:1], gt, 3, 3) == 0.25                   # a GT pair missed
    assert ipaa_error(np.array([[0, 0], [1, 1], [2, 2]]), gt, 3, 3) == 0.5   # plane 2 matched in both views
    assert ipaa_error(np.array([[0, 1]]), gt, 3, 3) == 0.5        # both GT pairs missed (rows and columns in GT)
    assert ipaa_error(np.zeros((0, 2), int), np.zeros((0, 2), int), 2, 1) == 0.0


def test_ipaa_table_levels():
    table = ipaa_table([0.0, 0.25, 0.5, 1.0])
    assert list(table) == [f"ipaa_{x}" for x in IPAA_LEVELS]
    assert table["ipaa_100"] == 25.0 and table["ipaa_80"] == 25.0 and table["ipaa_70"] == 50.0
    assert table["ipaa_50"] == 75.0 and table["ipaa_0"] == 100.0
    # (1 - 0.1) * 100 = 90.00000000000001 >= 90, as the official float expression
    assert ipaa_table([0.1])["ipaa_90"] == 100.0


def test_bad_inputs():
    with pytest.raises(ValueError, match="pred_matches"):
        matching_counts(np.array([[0.5, 1]]), np.zeros((0, 2), int), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="pred_matches"):
        matching_counts(np.array([[5, 0]]), np.zeros((0, 2), int), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="gt_matches"):
        matching_counts(np.zeros((0, 2), int), np.array([[0, 7]]), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="iou1"):
        matching_counts(np.zeros((0, 2), int), np.zeros((0, 2), int), np.full((2, 2), 1.5), np.eye(2))
    with pytest.raises(ValueError, match="no decision"):
        ipaa_error(np.zeros((0, 2), int), np.zeros((0, 2), int), 0, 0)
    with pytest.raises(ValueError, match="out of range"):
        ipaa_error(np.array([[3, 0]]), np.zeros((0, 2), int), 3, 3)
    with pytest.raises(ValueError, match="errors"):
        ipaa_table([])
    with pytest.raises(ValueError, match="errors"):
        ipaa_table([1.5])
