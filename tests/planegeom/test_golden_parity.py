"""Parity with the official NOPE-SAC outputs in shared/golden/nopesac (camera head and matching head).

The golden poses are in Habitat axes (camera 1 in camera 2's frame), the planes are n*d vectors in
each view's OpenCV frame; see golden/nopesac/README.md. Tolerances are the README's "float64" level.
"""

import json
import zlib

import numpy as np
import pytest

from planegeom.adapters import HABITAT_FLIP, planes_from_nd, pose_from_habitat
from planegeom.costs import plane_costs
from planegeom.matching import geometric_affinity, geometric_distances, mutual_matches, sinkhorn
from planegeom.planes import warp_planes
from planegeom.rotations import quat_wxyz_to_matrix

OFFICIAL_EPS = 1e-5  # the official warp divides by (|p| + 1e-5)^2
ATOL = RTOL = 1e-9


def _golden(shared_dir):
    return shared_dir / "golden" / "nopesac"


@pytest.fixture(scope="module")
def camera_cases(shared_dir):
    root = _golden(shared_dir)
    index = json.loads((root / "camera_head_cases_index.json").read_text())
    with np.load(root / "camera_head_cases.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return [(case, {k[len(case["prefix"]):]: v for k, v in arrays.items() if k.startswith(case["prefix"])})
            for case in index["cases"]]


@pytest.fixture(scope="module")
def matching_cases(shared_dir):
    root = _golden(shared_dir)
    index = json.loads((root / "matching_head_cases_index.json").read_text())
    with np.load(root / "matching_head_cases.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return index, [(case, {k[len(case["prefix"]):]: v for k, v in arrays.items() if k.startswith(case["prefix"])})
                   for case in index["cases"]]


@pytest.fixture(scope="module")
def bin_score(shared_dir):
    """The dustbin score from the fill recipe, checked against its checksum in keys_matching_head.json."""
    keys = json.loads((_golden(shared_dir) / "keys_matching_head.json").read_text())["keys"]
    entry = next(k for k in keys if k["key"] == "bin_score")
    assert entry["shape"] == [] and entry["rule"] == "bias_or_scalar" and entry["mult"] == 1.0
    value = (0.1 * np.random.default_rng(zlib.crc32(b"bin_score")).standard_normal(())).astype(np.float32)
    assert float(value) == entry["sum"] == entry["first"][0]
    return float(value)


def _cv_pose(q, t):
    return pose_from_habitat(quat_wxyz_to_matrix(q), t)


def test_golden_files_are_complete(camera_cases, matching_cases):
    assert len(camera_cases) == 30
    assert sorted({case["m"] for case, _ in camera_cases}) == [0, 1, 2, 3, 5, 8, 12, 20]
    index, cases = matching_cases
    assert len(cases) == 12 and index["threshold"] == 0.2 and index["sinkhorn_iters"] == 200
    for case, a in camera_cases:
        m = case["m"]
        assert a["hyp_q"].shape == (m + 1, 4) and a["p1"].shape == (m, 3)
        if m:
            assert a["cost_rot"].shape == (m + 1, m)


# ----------------------------------------------------------------------------- camera head


def test_camera_head_costs(camera_cases):
    checked = 0
    for case, a in camera_cases:
        if case["m"] < 1:
            continue
        R, t = _cv_pose(a["hyp_q"], a["hyp_t"])
        n1, d1 = planes_from_nd(a["p1"], "p1")
        n2, d2 = planes_from_nd(a["p2"], "p2")
        cost_r, cost_t = plane_costs(R, t, n1, d1, n2, d2, offset_eps=OFFICIAL_EPS)
        np.testing.assert_allclose(cost_r, a["cost_rot"], atol=ATOL, rtol=RTOL, err_msg=case["name"])
        np.testing.assert_allclose(cost_t, a["cost_trans"], atol=ATOL, rtol=RTOL, err_msg=case["name"])
        checked += 1
    assert checked == 28


def test_camera_head_warped_planes(camera_cases):
    """p1_warped: the view-1 planes warped by the AIM pose, as Habitat foot points with the official epsilon."""
    checked = 0
    for case, a in camera_cases:
        if case["m"] < 1:
            continue
        R, t = _cv_pose(a["aim_q"], a["aim_t"])
        n1, d1 = planes_from_nd(a["p1"], "p1")
        nw, s = warp_planes(n1, d1, R, t)
        foot_cv = (s * (d1 / (d1 + OFFICIAL_EPS)) ** 2)[:, None] * nw
        np.testing.assert_allclose(foot_cv @ HABITAT_FLIP.T, a["p1_warped"], atol=ATOL, rtol=RTOL,
                                   err_msg=case["name"])
        np.testing.assert_allclose(a["p2"] @ HABITAT_FLIP.T, a["p2_habitat"], atol=0)
        # The official sign test: +1 iff the warped foot point's x has the sign of the rotation-only warp's x.
        np.testing.assert_array_equal(np.where(s >= 0, 1.0, -1.0), a["sig"], err_msg=case["name"])
        checked += 1
    assert checked == 28


# ----------------------------------------------------------------------------- matching head


def _matching_inputs(a):
    R, t = _cv_pose(a["q"], a["t"])
    n1, d1 = planes_from_nd(a["p1"], "p1")
    n2, d2 = planes_from_nd(a["p2"], "p2")
    return n1, d1, n2, d2, R, t


def test_matching_head_distances(matching_cases):
    for case, a in matching_cases[1]:
        angle, offset = geometric_distances(*_matching_inputs(a), offset_eps=OFFICIAL_EPS)
        np.testing.assert_allclose(angle, a["normal_angle_deg"], atol=2e-6, rtol=RTOL, err_msg=case["name"])
        np.testing.assert_allclose(offset, a["offset_diff"], atol=ATOL, rtol=RTOL, err_msg=case["name"])


def test_matching_head_scores(matching_cases):
    for case, a in matching_cases[1]:
        S = a["score_app"] + geometric_affinity(*_matching_inputs(a), offset_eps=OFFICIAL_EPS)
        np.testing.assert_allclose(S, a["scores"], atol=ATOL, rtol=RTOL, err_msg=case["name"])


def test_matching_head_sinkhorn_and_assignment(matching_cases, bin_score):
    for case, a in matching_cases[1]:
        logP = sinkhorn(a["scores"], bin_score)
        assert logP.shape == a["log_assignment"].shape
        np.testing.assert_allclose(logP, a["log_assignment"], atol=5e-6, rtol=0, err_msg=case["name"])
        A = mutual_matches(logP, 0.2)
        np.testing.assert_array_equal(A, a["assignment"].astype(bool), err_msg=case["name"])
        assert A.sum() == case["n_assigned"]


def test_matching_head_end_to_end(matching_cases, bin_score):
    """From the inputs and S_e alone, our geometric scores through Sinkhorn give the official assignment."""
    for case, a in matching_cases[1]:
        S = a["score_app"] + geometric_affinity(*_matching_inputs(a), offset_eps=OFFICIAL_EPS)
        A = mutual_matches(sinkhorn(S, bin_score), 0.2)
        np.testing.assert_array_equal(A, a["assignment"].astype(bool), err_msg=case["name"])
