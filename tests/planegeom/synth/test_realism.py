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
