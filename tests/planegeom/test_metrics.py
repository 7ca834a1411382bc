"""Tests of planegeom.metrics: pose errors, the paper's summary columns and the text table."""

import json
import math

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from tests.strategies import rng_of, rotations, seeds, translations, unit_vectors


def _pairs_at(rng, angles_deg):
    """(R_pred, R_gt) with R_gt^T R_pred a rotation of exactly the given angles about random axes."""
    R_gt = rotations(rng, (len(angles_deg),))
    D = Rotation.from_rotvec(unit_vectors(rng, (len(angles_deg),)) * np.radians(angles_deg)[:, None]).as_matrix()
    return R_gt @ D, R_gt


# --- errors ----------------------------------------------------------------------------------------

@given(seed=seeds)
def test_rotation_error_is_the_relative_angle(seed):
    rng = rng_of(seed)
    angles = np.concatenate([rng.uniform(0, 180, 10), 10.0 ** rng.uniform(-8, -3, 5), 180 - 10.0 ** rng.uniform(-6, -1, 5)])
    R_pred, R_gt = _pairs_at(rng, angles)
    np.testing.assert_allclose(pg.rotation_error_deg(R_pred, R_gt), angles, atol=1e-9)
    np.testing.assert_allclose(pg.rotation_error_deg(R_gt, R_pred), angles, atol=1e-9)


@given(seed=seeds)
def test_rotation_error_formulas_agree(seed):
    rng = rng_of(seed)
    generic = np.concatenate([rng.uniform(1, 179, 10), 180 - 10.0 ** rng.uniform(-6, 0, 5)])
    tiny = 10.0 ** rng.uniform(-8, 0, 5)
    for angles, tol in ((generic, 1e-9), (tiny, 1e-5)):  # acos near 1 resolves only ~1e-6 degrees
        R_pred, R_gt = _pairs_at(rng, angles)
        geo = pg.rotation_error_deg(R_pred, R_gt)
        quat = pg.quaternion_error_deg(pg.matrix_to_quat_wxyz(R_pred), pg.matrix_to_quat_wxyz(R_gt))
        np.testing.assert_allclose(quat, geo, atol=tol)
        assert np.all((quat >= 0) & (quat <= 180))


@given(seed=seeds)
def test_quaternion_error_is_sign_invariant(seed):
    rng = rng_of(seed)
    q1 = pg.matrix_to_quat_wxyz(rotations(rng, (6,)), canonical=False)
    q2 = pg.matrix_to_quat_wxyz(rotations(rng, (6,)), canonical=False)
    ref = pg.quaternion_error_deg(q1, q2)
    for s1 in (1, -1):
        for s2 in (1, -1):
            np.testing.assert_array_equal(pg.quaternion_error_deg(s1 * q1, s2 * q2), ref)


def test_errors_are_zero_at_identity():
    rng = rng_of(1)
    R = rotations(rng, (5,))
    assert np.all(pg.rotation_error_deg(R, R) <= 1e-12)
    assert np.all(pg.rotation_error_deg(np.eye(3), np.eye(3)) == 0)
    q = pg.matrix_to_quat_wxyz(R)
    assert np.all(pg.quaternion_error_deg(q, q) <= 1e-5)
    assert np.all(pg.quaternion_error_deg(q, -q) <= 1e-5)
    assert pg.quaternion_error_deg([1.0, 0, 0, 0], [1.0, 0, 0, 0]) == 0
    t = translations(rng, (5,))
    np.testing.assert_array_equal(pg.translation_error_m(t, t), np.zeros(5))


@given(seed=seeds)
def test_translation_error_is_euclidean_distance(seed):
    rng = rng_of(seed)
    a, b = translations(rng, (2, 4))
    np.testing.assert_allclose(pg.translation_error_m(a, b), np.sqrt(((a - b) ** 2).sum(-1)), rtol=1e-14)
    np.testing.assert_allclose(pg.translation_error_m(a, b[0]), np.linalg.norm(a - b[0], axis=-1), rtol=1e-14)


def test_errors_broadcast():
    rng = rng_of(2)
    R = rotations(rng, (2, 3))
    assert pg.rotation_error_deg(R, np.eye(3)).shape == (2, 3)
    q = pg.matrix_to_quat_wxyz(R)
    assert pg.quaternion_error_deg(q, q[0]).shape == (2, 3)


def test_float32_input_is_accepted():
    rng = rng_of(3)
    R_pred, R_gt = _pairs_at(rng, np.array([5.0, 40.0]))
    np.testing.assert_allclose(pg.rotation_error_deg(R_pred.astype(np.float32), R_gt.astype(np.float32)), [5, 40], atol=1e-3)
    q = pg.matrix_to_quat_wxyz(R_pred).astype(np.float32)
    np.testing.assert_allclose(pg.quaternion_error_deg(q, pg.matrix_to_quat_wxyz(R_gt).astype(np.float32)), [5, 40], atol=1e-2)
    t = np.array([[1.0, 2.0, 2.0]], np.float32)
    np.testing.assert_allclose(pg.translation_error_m(t, np.zeros(3, np.float32)), [3.0])
    s = pg.pose_summary(np.array([1.0, 2.0], np.float32), np.array([0.1, 0.3], np.float32))
    assert s.count == 2 and math.isclose(s.rot_mean_deg, 1.5)


# --- summary ------------------------------------------------------------------------------------------

def test_pose_summary_hand_computed_with_at_or_under_thresholds():
    rot = [5.0, 10.0, 15.0, 20.0, 30.0, 90.0]   # 10, 15 and 30 sit exactly on thresholds
    trans = [0.1, 0.2, 0.5, 0.7, 1.0, 3.0]     # 0.2, 0.5 and 1.0 likewise
    s = pg.pose_summary(rot, trans)
    assert s.count == 6
    assert math.isclose(s.trans_median_m, 0.6)
    assert math.isclose(s.trans_mean_m, 5.5 / 6)
    assert math.isclose(s.trans_le_1m_pct, 500 / 6)
    assert math.isclose(s.trans_le_0_5m_pct, 50.0)
    assert math.isclose(s.trans_le_0_2m_pct, 200 / 6)
    assert math.isclose(s.rot_median_deg, 17.5)
    assert math.isclose(s.rot_mean_deg, 170 / 6)
    assert math.isclose(s.rot_le_30deg_pct, 500 / 6)
    assert math.isclose(s.rot_le_15deg_pct, 50.0)
    assert math.isclose(s.rot_le_10deg_pct, 200 / 6)


@given(seed=seeds)
def test_pose_summary_matches_numpy(seed):
    rng = rng_of(seed)
    n = int(rng.integers(1, 40))
    r = rng.exponential(15.0, n)
    t = rng.exponential(0.7, n)
    s = pg.pose_summary(r, t)
    expect = [np.median(t), t.mean(), *(100 * np.mean(t <= x) for x in (1.0, 0.5, 0.2)),
              np.median(r), r.mean(), *(100 * np.mean(r <= x) for x in (30.0, 15.0, 10.0))]
    got = [s.trans_median_m, s.trans_mean_m, s.trans_le_1m_pct, s.trans_le_0_5m_pct, s.trans_le_0_2m_pct,
           s.rot_median_deg, s.rot_mean_deg, s.rot_le_30deg_pct, s.rot_le_15deg_pct, s.rot_le_10deg_pct]
    np.testing.assert_allclose(got, expect, rtol=1e-12)
    assert s.count == n


def _cam_pose(shared_dir):
    return json.loads((shared_dir / "paper" / "tables.json").read_text())["tables"]["cam_pose"]


def test_as_dict_uses_the_paper_column_keys(shared_dir):
    columns = _cam_pose(shared_dir)["columns"]
    d = pg.pose_summary([1.0, 20.0], [0.3, 1.2]).as_dict()
    assert list(d) == list(columns) + ["count"]


def test_from_dict_round_trips_a_paper_row(shared_dir):
    table = _cam_pose(shared_dir)
    columns = table["columns"]
    rows = [r for section in table["sections"].values() for r in section]
    with_none = next(r for r in rows if any(r[c] is None for c in columns))
    complete = next(r for r in rows if all(r[c] is not None for c in columns))
    for row in (with_none, complete):
        s = pg.PoseSummary.from_dict(row, count=7)
        d = s.as_dict()
        assert d["count"] == 7
        for c in columns:
            if row[c] is None:
                assert math.isnan(d[c])
            else:
                assert d[c] == row[c]
        again = pg.PoseSummary.from_dict(d).as_dict()
        assert again.keys() == d.keys()
        assert all(again[k] == d[k] or (math.isnan(again[k]) and math.isnan(d[k])) for k in d)
    text = pg.format_pose_table({with_none["row"]: pg.PoseSummary.from_dict(with_none)})
    line = next(l for l in text.splitlines() if l.startswith(with_none["row"]))
    cells = [c.strip() for c in line.split("|")[1:]]
    assert cells == ["-" if with_none[c] is None else (f"{with_none[c]:.1f}%" if c.endswith("_pct") else f"{with_none[c]:.2f}")
                     for c in columns]


def test_from_dict_missing_values_become_nan():
    s = pg.PoseSummary.from_dict({"rot_median_deg": 3.0})
    assert s.rot_median_deg == 3.0 and math.isnan(s.trans_mean_m) and s.count == 0


# --- table ----------------------------------------------------------------------------------------------

def test_format_pose_table_contents():
    a = pg.pose_summary([5.0, 10.0, 15.0, 20.0, 30.0, 90.0], [0.1, 0.2, 0.5, 0.7, 1.0, 3.0])
    b = pg.pose_summary([1.0], [0.05])
    text = pg.format_pose_table({"NOPE-SAC (analytic)": a, "Initial": b}, title="MP3D-like",
                                extra_columns={"ms / pair": {"Initial": "0.01"}})
    lines = text.splitlines()
    assert lines[0] == "MP3D-like"
    assert "Translation" in text and "Rotation" in text and "ms / pair" in text
    row_a = next(l for l in lines if l.startswith("NOPE-SAC (analytic)"))
    row_b = next(l for l in lines if l.startswith("Initial"))
    cells_a = [c.strip() for c in row_a.split("|")]
    assert cells_a[1:] == ["0.60", "0.92", "83.3%", "50.0%", "33.3%", "17.50", "28.33", "83.3%", "50.0%", "33.3%", "-"]
    assert [c.strip() for c in row_b.split("|")][-1] == "0.01"
    assert "100.0%" in row_b
    # the group titles sit over their columns
    header = next(l for l in lines if l.startswith("Method"))
    group = next(l for l in lines if "Translation" in l)
    assert header.index("Med.") < group.index("Translation") < header.index("(<=0.2m)")
    second_med = header.index("Med.", header.index("(<=0.2m)"))
    assert second_med < group.index("Rotation") < header.index("(<=10°)")


def test_format_pose_table_accepts_a_sequence_of_pairs():
    s = pg.pose_summary([1.0, 2.0], [0.1, 0.2])
    text = pg.format_pose_table([("first", s), ("second", s)])
    names = [l.split("|")[0].strip() for l in text.splitlines() if "|" in l]
    assert names[-2:] == ["first", "second"]


# --- bad input --------------------------------------------------------------------------------------------

_R = rotations(rng_of(4), (2,))
_Q = pg.matrix_to_quat_wxyz(_R)


@pytest.mark.parametrize("fn, name, args", [
    (pg.rotation_error_deg, "R_pred", (_R @ np.diag([1.0, 1.0, -1.0]), _R)),
    (pg.rotation_error_deg, "R_pred", (_R * 1.01, _R)),
    (pg.rotation_error_deg, "R_gt", (_R, _R[:, :2])),
    (pg.rotation_error_deg, "R_gt", (_R, np.full((3, 3), np.nan))),
    (pg.rotation_error_deg, "R_pred", (_R[:1].repeat(3, 0), _R)),   # batch (3,) vs (2,)
    (pg.quaternion_error_deg, "q_pred", (_Q * 1.1, _Q)),
    (pg.quaternion_error_deg, "q_gt", (_Q, np.zeros((2, 4)))),
    (pg.quaternion_error_deg, "q_gt", (_Q, _Q[:, :3])),
    (pg.quaternion_error_deg, "q_pred", (np.full(4, np.inf), _Q)),
    (pg.translation_error_m, "t_pred", (np.zeros((2, 2)), np.zeros((2, 3)))),
    (pg.translation_error_m, "t_gt", (np.zeros(3), np.array([0.0, np.nan, 0.0]))),
    (pg.translation_error_m, "t_pred", (np.zeros((4, 3)), np.zeros((2, 3)))),
    (pg.pose_summary, "rot_err_deg", ([], [])),
    (pg.pose_summary, "rot_err_deg", ([-1.0, 2.0], [0.1, 0.2])),
    (pg.pose_summary, "trans_err_m", ([1.0, 2.0], [0.1, -0.2])),
    (pg.pose_summary, "trans_err_m", ([1.0, 2.0], [0.1])),
    (pg.pose_summary, "rot_err_deg", ([np.nan], [0.1])),
    (pg.pose_summary, "trans_err_m", ([1.0], [np.inf])),
    (pg.format_pose_table, "rows", ({},)),
    (pg.format_pose_table, "rows", ({"x": {"rot_median_deg": 1.0}},)),
], ids=lambda x: x.__name__ if callable(x) else (x if isinstance(x, str) else ""))
def test_bad_input_raises_value_error_naming_argument(fn, name, args):
    with pytest.raises(ValueError, match=name):
        fn(*args)
