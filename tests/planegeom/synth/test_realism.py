"""Set statistics and realism targets."""

import numpy as np
import pytest

from planegeom.synth import check_targets, format_report, set_statistics, targets_for
from planegeom.synth.realism import Target
from planegeom.synth import generate

pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def items():
    return generate("mp3d-realistic", 6, seed=4)


def test_statistics_follow_their_definitions(items):
    s = set_statistics(items)
    rot = [np.degrees(np.arccos(np.clip((np.trace(it.gt.pose.R) - 1) / 2, -1, 1))) for it in items]
    assert s.count == 6
    assert s.rotation_median_deg == pytest.approx(np.median(rot), abs=1e-6)
    assert s.translation_median_m == pytest.approx(np.median([np.linalg.norm(it.gt.pose.t) for it in items]))
    assert s.overlap_mean_pct == pytest.approx(100 * np.mean([it.gt.overlap for it in items]))
    assert sum(s.rank_pct) == pytest.approx(100.0)
    tp = sum(len({tuple(m) for m in it.problem.matches.tolist()} & {tuple(m) for m in it.gt.matches.tolist()})
             for it in items)
    assert s.precision_pct == pytest.approx(100 * tp / sum(it.problem.num_matches for it in items))
    assert s.recall_pct == pytest.approx(100 * tp / sum(len(it.gt.matches) for it in items))


def test_report_lists_every_target(items):
    s = set_statistics(items)
    targets = targets_for("mp3d", realistic=True)
    text = format_report(s, targets, title="t")
    for t in targets.values():
        assert t.name in text
    checks = check_targets(s, targets)
    assert set(checks) == set(targets)
    assert all(isinstance(ok, bool) for _, ok in checks.values())


def test_targets():
    t = Target("x", "1 ±1", 0.0, 2.0)
    assert t.met(1.0) and not t.met(2.5)
    assert "rank_pct.3" in targets_for("mp3d") and "rank_pct.3" not in targets_for("scannet")
    assert targets_for("scannet")["initial.rot_median_deg"].low == pytest.approx(14.68 * 0.9)
    with pytest.raises(ValueError, match="family"):
        targets_for("nyu")
    with pytest.raises(ValueError, match="items"):
        set_statistics([])


# Texture: SIFT matches per plane correspondence -----------------------------------------------------

cv2 = pytest.importorskip("cv2")

from planegeom import PairProblem, PlaneSet, Pose  # noqa: E402
from planegeom.camera import MP3D_K  # noqa: E402
from planegeom.homography import plane_homography  # noqa: E402
from planegeom.planes import warp_planes  # noqa: E402
from planegeom.synth.realism import PlaneSiftCounts, plane_sift_counts, sift_count_distance, sift_count_summary  # noqa: E402


def _rotation_y(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _warped_pair(image1, pose, n1=np.array([0.0, 0.0, 1.0]), d1=3.0):
    """A fronto-parallel plane filling view 1 and the exact view 2 of it: image and mask warped by the
    plane homography; the problem has the one true correspondence."""
    H = plane_homography(pose.R, pose.t, n1, d1, MP3D_K)
    image2 = cv2.warpPerspective(image1, H, (640, 480), flags=cv2.INTER_LINEAR)
    mask1 = np.ones((480, 640), bool)
    mask2 = cv2.warpPerspective(mask1.astype(np.uint8), H, (640, 480), flags=cv2.INTER_NEAREST).astype(bool)
    n2, d2 = warp_planes(n1[None], np.array([d1]), pose.R, pose.t)
    return PairProblem(PlaneSet(n1[None], np.array([d1]), masks=mask1[None]), PlaneSet(n2, d2, masks=mask2[None]),
                       np.array([[0, 0]]), pose, MP3D_K, image1, image2)


def _texture(seed):
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((60, 80)).astype(np.float32), (640, 480), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.random((240, 320)).astype(np.float32), (640, 480), interpolation=cv2.INTER_CUBIC)
    tex = coarse + 0.5 * fine
    return np.repeat(np.clip((tex - tex.min()) / np.ptp(tex) * 255, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


POSE = Pose(_rotation_y(6.0), np.array([0.3, 0.05, 0.1]))


def test_a_textured_plane_warped_by_its_homography_gives_correct_matches():
    problem = _warped_pair(_texture(0), POSE)
    c = plane_sift_counts(problem, POSE)
    assert isinstance(c, PlaneSiftCounts) and len(c) == 1
    assert c.keypoints1[0] >= 300 and c.keypoints2[0] >= 300
    assert c.correct[0] >= 100
    assert c.correct[0] <= c.putative[0] <= min(c.keypoints1[0], c.keypoints2[0])
    assert c.correct[0] >= 0.9 * c.putative[0]           # an exact warp: nearly every ratio-test match is right
    # A wrong ground truth (twice the sideways translation) confirms few of the same putative matches.
    wrong = Pose(POSE.R, np.array([0.6, 0.05, 0.1]))
    assert plane_sift_counts(problem, wrong).correct[0] <= 0.2 * c.putative[0]
    # A tighter tolerance never confirms more.
    assert plane_sift_counts(problem, POSE, tolerance_px=1.0).correct[0] <= c.correct[0]


def test_a_plain_plane_gives_no_matches():
    plain = np.full((480, 640, 3), 140, np.uint8)
    c = plane_sift_counts(_warped_pair(plain, POSE), POSE)
    assert c.keypoints1.tolist() == [0] and c.putative.tolist() == [0] and c.correct.tolist() == [0]


def test_plane_sift_counts_rejects_bad_input():
    problem = _warped_pair(_texture(1), POSE)
    with pytest.raises(ValueError, match="pose"):
        plane_sift_counts(problem, Pose.identity((2,)))
    with pytest.raises(ValueError, match="tolerance_px"):
        plane_sift_counts(problem, POSE, tolerance_px=0.0)
    with pytest.raises(ValueError, match="image1"):
        plane_sift_counts(PairProblem(problem.planes1, problem.planes2, problem.matches, POSE), POSE)
    with pytest.raises(ValueError, match="problem"):
        plane_sift_counts("pair", POSE)


def _counts(correct):
    c = np.array(correct, dtype=np.int64)
    return PlaneSiftCounts(c + 5, c + 5, c + 1, c)


def test_sift_count_summary_follows_its_definitions():
    s = sift_count_summary([_counts([0, 0, 20]), _counts([3])])
    assert (s.pairs, s.planes, s.weight) == (2, 4, 2.0)
    assert s.zero_pct == pytest.approx(50.0) and s.enough_pct == pytest.approx(25.0)
    assert s.plane_quantiles == (0.0, 0.0, 3.0, 20.0)    # inverted CDF of 0, 0, 3, 20 at .25 .5 .75 .9
    assert s.plane_mean == pytest.approx(23 / 4)
    assert s.pair_quantiles[1] == 3.0 and s.pairs_enough_pct == pytest.approx(50.0)
    # A zero weight drops a pair, a weight of 3 counts its planes three times.
    only_first = sift_count_summary([_counts([0, 0, 20]), _counts([3])], [1.0, 0.0])
    assert only_first.zero_pct == pytest.approx(200 / 3) and only_first.pairs_enough_pct == pytest.approx(100.0)
    heavy = sift_count_summary([_counts([0, 0, 20]), _counts([3])], [1.0, 3.0])
    assert heavy.zero_pct == pytest.approx(100 * 2 / 6) and heavy.plane_mean == pytest.approx((20 + 9) / 6)
    assert sift_count_summary([_counts([0, 0, 20])], enough=25).enough_pct == 0.0
    with pytest.raises(ValueError, match="weights"):
        sift_count_summary([_counts([1])], [1.0, 2.0])
    with pytest.raises(ValueError, match="weights"):
        sift_count_summary([_counts([1])], [-1.0])
    with pytest.raises(ValueError, match="counts"):
        sift_count_summary([np.array([1])])


def test_sift_count_distance_is_the_largest_gap_of_the_cumulative_counts():
    a, b = [_counts([0, 0, 20]), _counts([3])], [_counts([0, 3, 3, 3])]
    # CDFs at 0, 3, 20: a 0.5, 0.75, 1; b 0.25, 1, 1.
    assert sift_count_distance(a, b) == pytest.approx(0.25)
    assert sift_count_distance(a, a) == 0.0 and sift_count_distance(b, b) == 0.0
    # Weighting the second pair three times: a's CDF 2/6, 5/6, 1 against b's.
    assert sift_count_distance(a, b, [1.0, 3.0]) == pytest.approx(1 / 6)
    assert sift_count_distance([_counts([50])], [_counts([0])]) == 1.0
    with pytest.raises(ValueError, match="reference"):
        sift_count_distance(a, [_counts([])])
