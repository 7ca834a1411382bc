"""The torch geometry against the numpy core (OpenCV axes, exact formulas) and its own closed forms."""

import numpy as np
import torch
from hypothesis import given

from learned import geometry as G
from planegeom import adapters, geometric_distances, plane_costs, quat_wxyz_to_matrix, warp_planes
from planegeom.rotations import matrix_to_quat_wxyz

from ..strategies import offsets, rng_of, rotations, seeds, translations, unit_vectors

OFFICIAL_EPS = 1e-5


def _habitat_pose(R_cv, t_cv):
    R_h, t_h = adapters.pose_to_habitat(R_cv, t_cv)
    return torch.tensor(R_h), torch.tensor(t_h)


@given(seeds)
def test_quaternion_matrix_matches_scipy(seed):
    q = matrix_to_quat_wxyz(rotations(rng_of(seed), (5,)), canonical=False)
    R = G.quat_wxyz_to_matrix(torch.tensor(q)).numpy()
    np.testing.assert_allclose(R, quat_wxyz_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(G.quat_wxyz_to_matrix(-torch.tensor(q)).numpy(), R, atol=0)


def test_quaternion_matrix_does_not_renormalise():
    """The official formula: 2 q gives 1 - 2 * 4 (y^2 + z^2) on the diagonal, not a rotation."""
    R = G.quat_wxyz_to_matrix(torch.tensor([2.0, 0.0, 0.0, 0.0], dtype=torch.float64))
    np.testing.assert_array_equal(R.numpy(), np.eye(3))
    R = G.quat_wxyz_to_matrix(torch.tensor([0.0, 0.0, 2.0, 0.0], dtype=torch.float64))
    assert float(R[0, 0]) == 1 - 2 * 4


@given(seeds)
def test_warp_is_the_core_plane_transfer_in_habitat_axes(seed):
    """(a.b)/(|b| + eps)^2 b equals the core's signed warp d' n' scaled by (d / (d + eps))^2, flipped by F."""
    rng = rng_of(seed)
    R, t = rotations(rng), translations(rng)
    n1, d1 = unit_vectors(rng, (6,)), offsets(rng, (6,), 0.05, 5.0)
    nw, s = warp_planes(n1, d1, R, t)
    expected = (s * (d1 / (d1 + OFFICIAL_EPS)) ** 2)[:, None] * nw @ adapters.HABITAT_FLIP
    R_h, t_h = _habitat_pose(R, t)
    got = G.warp_foot_points(torch.tensor(n1 * d1[:, None]), R_h, t_h).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12, rtol=1e-12)
    rot_only = G.warp_foot_points(torch.tensor(n1 * d1[:, None]), R_h, None).numpy()
    np.testing.assert_allclose(rot_only, ((d1**3 / (d1 + OFFICIAL_EPS) ** 2)[:, None] * nw) @ adapters.HABITAT_FLIP, atol=1e-12)


@given(seeds)
def test_geometry_rows_recover_the_signed_offset(seed):
    """sig * d1w is the signed warped offset and sig * n1w the warped normal (up to the official epsilons)."""
    rng = rng_of(seed)
    R, t = rotations(rng), translations(rng, scale=3.0)
    n1, d1 = unit_vectors(rng, (8,)), offsets(rng, (8,))
    n2, d2 = unit_vectors(rng, (8,)), offsets(rng, (8,))
    nw, s = warp_planes(n1, d1, R, t)
    R_h, t_h = _habitat_pose(R, t)
    rows, sig = G.geometry_rows(torch.tensor(n1 * d1[:, None]), torch.tensor(n2 * d2[:, None]),
                                R_h.expand(8, 3, 3), t_h.expand(8, 3))
    rows = rows.numpy()
    keep = np.abs(s) > 1e-3  # the sign test is only defined away from a zero offset
    np.testing.assert_array_equal(sig.numpy()[keep], np.where(s >= 0, 1.0, -1.0)[keep])
    np.testing.assert_allclose(rows[keep, 3], (s * (d1 / (d1 + OFFICIAL_EPS)) ** 2)[keep], atol=1e-9)
    np.testing.assert_allclose(rows[keep, :3], (nw @ adapters.HABITAT_FLIP)[keep], atol=1e-9)
    np.testing.assert_allclose(rows[:, 4:7], n2 @ adapters.HABITAT_FLIP, atol=1e-9)
    np.testing.assert_allclose(rows[:, 7], d2, atol=0)


@given(seeds)
def test_hypothesis_costs_match_the_core_eq16(seed):
    rng = rng_of(seed)
    K, M = 4, 7
    R, t = rotations(rng, (K,)), translations(rng, (K,))
    n1, d1 = unit_vectors(rng, (M,)), offsets(rng, (M,))
    n2, d2 = unit_vectors(rng, (M,)), offsets(rng, (M,))
    cost_r, cost_t = plane_costs(R, t, n1, d1, n2, d2, offset_eps=OFFICIAL_EPS)
    R_h, t_h = _habitat_pose(R, t)
    p1 = torch.tensor(n1 * d1[:, None]).expand(K, M, 3)
    p2 = torch.tensor(n2 * d2[:, None]).expand(K, M, 3)
    got_r, got_t = G.hypothesis_costs(p1, p2, R_h, t_h)
    np.testing.assert_allclose(got_r.numpy(), cost_r, atol=1e-12)
    np.testing.assert_allclose(got_t.numpy(), cost_t, atol=1e-12)


@given(seeds)
def test_angle_and_offset_match_the_core_matcher_terms(seed):
    rng = rng_of(seed)
    R, t = rotations(rng), translations(rng)
    n1, d1 = unit_vectors(rng, (5,)), offsets(rng, (5,))
    n2, d2 = unit_vectors(rng, (6,)), offsets(rng, (6,))
    angle, offset = geometric_distances(n1, d1, n2, d2, R, t, max_offset=1e9, offset_eps=OFFICIAL_EPS)
    R_h, t_h = _habitat_pose(R, t)
    got_a, got_o = G.normal_angle_and_offset(torch.tensor(n1 * d1[:, None])[:, None], torch.tensor(n2 * d2[:, None])[None],
                                             R_h, t_h)
    np.testing.assert_allclose(got_a.numpy(), angle, atol=1e-6)
    np.testing.assert_allclose(got_o.numpy(), offset, atol=1e-12)


def test_post_filter_thresholds():
    """An exact transfer is kept; 50 degrees off or 1.5 m off is not; a plane seen from behind is not."""
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    t = torch.zeros(1, 3, dtype=torch.float64)
    p1 = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    tilt = np.radians(50.0)
    cases = {
        (0.0, 0.0, 2.0): True,
        (0.0, 2 * np.sin(tilt), 2 * np.cos(tilt)): False,
        (0.0, 0.0, 3.5): False,
        (0.0, 0.0, 2.9): True,
    }
    for p2, kept in cases.items():
        assert bool(G.post_filter(p1, torch.tensor([p2], dtype=torch.float64), q, t)[0]) is kept, p2
    # Translating camera 1 by 3 m along the normal puts the plane behind view 2: warped offset 2 - 3 < 0.
    behind = G.post_filter(p1, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64), q,
                           torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64))  # Habitat z is OpenCV -z
    assert not bool(behind[0])
