"""The paper's tables shipped as package data."""

import json
import math

import pytest

from bench.paper import POSE_COLUMNS, paper_pose_rows, paper_tables


def test_the_shipped_tables_are_the_shared_reference(shared_dir):
    shipped = paper_tables()
    reference = json.loads((shared_dir / "paper" / "tables.json").read_text())["tables"]
    assert shipped == reference


def test_pose_rows_of_both_families():
    mp3d, scannet = paper_pose_rows("cam_pose", "mp3d"), paper_pose_rows("cam_pose", "scannet")
    reg = mp3d["NOPE-SAC-Reg (ours)"]
    assert (reg.trans_median_m, reg.rot_median_deg) == (0.52, 2.77)
    assert math.isnan(mp3d["SuperGlue"].trans_median_m)          # the paper gives no translation there
    assert {"SparsePlanes", "PlaneFormers"} <= set(mp3d)
    assert scannet["NOPE-SAC-Reg (ours)"].trans_median_m != reg.trans_median_m
    assert len(POSE_COLUMNS) == 10


def test_bad_table_or_family():
    with pytest.raises(ValueError, match="table: the paper has no table 'nope'"):
        paper_pose_rows("nope")
    with pytest.raises(ValueError, match="family: expected one of"):
        paper_pose_rows("cam_pose", "nyu")
