"""Tests of planegeom.rotations: quaternion conversions, rotation_between, project_to_so3, rotation_mean."""

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.rotations import (
    matrix_to_quat_wxyz,
    project_to_so3,
    quat_wxyz_to_matrix,
    rotation_angle_deg,
    rotation_between,
    rotation_mean,
)
from tests.strategies import rng_of, rotations, seeds, unit_vectors

I3 = np.eye(3)


def svd_nearest_rotation(X):
    """Reference: U diag(1, 1, det(U V^T)) V^T, the nearest rotation in Frobenius norm."""
    U, _, Vt = np.linalg.svd(X)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def assert_proper_rotation(R, atol=1e-12):
    RtR = np.swapaxes(R, -1, -2) @ R
    np.testing.assert_allclose(RtR, np.broadcast_to(I3, RtR.shape), atol=atol, rtol=0)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=atol, rtol=0)


def random_quats(rng, shape):
    q = rng.standard_normal(tuple(shape) + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def vector_pairs(rng, n):
    """Unit vector pairs, a quarter of them nearly opposite (within 1e-2 rad) or nearly equal."""
    a, b = unit_vectors(rng, (n,)), unit_vectors(rng, (n,))
    k = n // 4
    b[:k] = -a[:k] + 1e-2 * rng.uniform(-1.0, 1.0, (k, 3))
    b[k:2 * k] = a[k:2 * k] + 1e-2 * rng.uniform(-1.0, 1.0, (k, 3))
    return a, b / np.linalg.norm(b, axis=-1, keepdims=True)


def angle_between_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i->...", a, b)))


# ----------------------------------------------------------------------------- quaternions


@given(seeds)
def test_quat_matrix_matches_scipy(seed):
    q = random_quats(rng_of(seed), (5,))
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy's default order is (x, y, z, w)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), expected, atol=1e-14)


def test_quat_order_is_wxyz():
    """90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45) takes x onto y."""
    c = np.sqrt(0.5)
    R = quat_wxyz_to_matrix([c, 0.0, 0.0, c])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


@given(seeds)
def test_quat_round_trip_and_sign(seed):
    rng = rng_of(seed)
    q = random_quats(rng, (4, 2))
    R = quat_wxyz_to_matrix(q)
    assert R.shape == (4, 2, 3, 3)
    assert_proper_rotation(R)
    np.testing.assert_allclose(quat_wxyz_to_matrix(-q), R, atol=1e-15)
    back = matrix_to_quat_wxyz(R)
    assert np.all(back[..., 0] >= 0)
    canon = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(back, canon, atol=1e-12)
    raw = matrix_to_quat_wxyz(R, canonical=False)
    np.testing.assert_allclose(np.abs(np.einsum("...i,...i->...", raw, q)), 1.0, atol=1e-12)


def test_quat_normalize_option():
    q = np.array([2.0, 0.0, 0.0, 2.0])
    np.testing.assert_allclose(quat_wxyz_to_matrix(q, normalize=True), quat_wxyz_to_matrix(q / np.linalg.norm(q)),
                               atol=1e-15)


def test_quat_empty_batches():
    assert quat_wxyz_to_matrix(np.zeros((0, 4))).shape == (0, 3, 3)
    assert matrix_to_quat_wxyz(np.zeros((0, 3, 3))).shape == (0, 4)
    assert rotation_angle_deg(np.zeros((0, 3, 3))).shape == (0,)


def test_float32_accepted():
    rng = rng_of(7)
    q = random_quats(rng, (3,)).astype(np.float32)
    R = quat_wxyz_to_matrix(q)
    assert R.dtype == np.float64
    R32 = R.astype(np.float32)
    assert matrix_to_quat_wxyz(R32).shape == (3, 4)
    assert rotation_angle_deg(R32).shape == (3,)
    assert project_to_so3(R32).dtype == np.float64
    assert rotation_mean(R32).shape == (3, 3)
    a = unit_vectors(rng, (3,)).astype(np.float32)
    assert rotation_between(a, a[::-1]).shape == (3, 3, 3)


# ----------------------------------------------------------------------------- rotation_angle_deg


@given(seeds)
def test_rotation_angle_deg_of_axis_angle(seed):
    rng = rng_of(seed)
    axis = unit_vectors(rng, (6,))
    theta = rng.uniform(0.0, np.pi, 6)
    R = Rotation.from_rotvec(axis * theta[:, None]).as_matrix()
    np.testing.assert_allclose(rotation_angle_deg(R), np.degrees(theta), atol=1e-9)
    np.testing.assert_allclose(rotation_angle_deg(np.swapaxes(R, -1, -2)), np.degrees(theta), atol=1e-9)


def test_rotation_angle_deg_identity_and_half_turn():
    np.testing.assert_allclose(rotation_angle_deg(np.stack([I3, np.diag([1.0, -1.0, -1.0])])), [0.0, 180.0],
                               atol=1e-12)


# ----------------------------------------------------------------------------- rotation_between


@given(seeds)
def test_rotation_between_maps_a_to_b(seed):
    a, b = vector_pairs(rng_of(seed), 8)
    R = rotation_between(a, b)
    assert R.shape == (8, 3, 3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, a), b, atol=1e-12)
    assert_proper_rotation(R)


@given(seeds)
def test_rotation_between_is_the_smallest_rotation(seed):
    """Its angle is the angle between a and b, and its axis is a x b (left fixed)."""
    a, b = vector_pairs(rng_of(seed), 8)
    R = rotation_between(a, b)
    np.testing.assert_allclose(rotation_angle_deg(R), angle_between_deg(a, b), atol=1e-9)
    axis = np.cross(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, axis), axis, atol=1e-12)


@given(seeds)
def test_rotation_between_broadcasts(seed):
    rng = rng_of(seed)
    a, b = unit_vectors(rng), unit_vectors(rng, (2, 3))
    R = rotation_between(a, b)
    assert R.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(R[1, 2], rotation_between(a, b[1, 2]), atol=1e-15)


@given(seeds)
def test_rotation_between_identical_vectors(seed):
    a = unit_vectors(rng_of(seed), (5,))
    np.testing.assert_allclose(rotation_between(a, a), np.broadcast_to(I3, (5, 3, 3)), atol=1e-15)


@given(seeds)
def test_rotation_between_antipodal_vectors(seed):
    a = unit_vectors(rng_of(seed), (5,))
    R = rotation_between(a, -a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, a), -a, atol=1e-12)
    assert_proper_rotation(R)
    np.testing.assert_allclose(rotation_angle_deg(R), 180.0, atol=1e-6)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rotation_between_antipodal_coordinate_axes(axis):
    a = np.eye(3)[axis]
    R = rotation_between(a, -a)
    np.testing.assert_allclose(R @ a, -a, atol=1e-15)
    assert_proper_rotation(R)


@pytest.mark.parametrize("gap", [1e-2, 1e-4, 1e-5, 3e-6, 1e-6, 1e-7, 1e-9, 1e-12])
def test_rotation_between_nearly_antipodal(gap):
    """b at angle pi - gap from a: still a proper rotation taking a onto b (no cancellation in 1 + a.b)."""
    rng = rng_of(11)
    a = unit_vectors(rng, (20,))
    u = np.cross(a, unit_vectors(rng, (20,)))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    b = -np.cos(gap) * a + np.sin(gap) * u
    R = rotation_between(a, b)
    assert_proper_rotation(R)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, a), b, atol=1e-12)


# ----------------------------------------------------------------------------- project_to_so3


@given(seeds)
def test_project_to_so3_keeps_rotations(seed):
    R = rotations(rng_of(seed), (10,))
    np.testing.assert_allclose(project_to_so3(R), R, atol=1e-14)
    np.testing.assert_allclose(project_to_so3(2.5 * R), R, atol=1e-14)


@given(seeds)
def test_project_to_so3_matches_svd_on_random_matrices(seed):
    rng = rng_of(seed)
    X = rng.standard_normal((20, 3, 3))  # about half of them have det < 0
    P = project_to_so3(X)
    assert_proper_rotation(P)
    np.testing.assert_allclose(P, svd_nearest_rotation(X), atol=1e-10)


@given(seeds)
def test_project_to_so3_matches_svd_on_negative_determinants(seed):
    rng = rng_of(seed)
    X = rng.standard_normal((10, 3, 3))
    X[np.linalg.det(X) > 0, 0] *= -1.0
    assert np.all(np.linalg.det(X) < 0)
    P = project_to_so3(X)
    assert_proper_rotation(P)
    np.testing.assert_allclose(P, svd_nearest_rotation(X), atol=1e-10)


@given(seeds)
def test_project_to_so3_matches_svd_on_near_singular_matrices(seed):
    """Singular values (1, s2, s3) with s3 tiny and of either sign, around the Newton / SVD switch."""
    rng = rng_of(seed)
    U, V = rotations(rng, (8,)), rotations(rng, (8,))
    s2 = rng.uniform(0.2, 1.0, 8)
    s3 = rng.choice([-1.0, 1.0], 8) * 10.0 ** rng.uniform(-9, -1, 8)
    S = np.zeros((8, 3, 3))
    S[:, 0, 0], S[:, 1, 1], S[:, 2, 2] = 1.0, s2, s3
    X = U @ S @ np.swapaxes(V, -1, -2)
    P = project_to_so3(X)
    assert_proper_rotation(P)
    np.testing.assert_allclose(P, svd_nearest_rotation(X), atol=1e-9)


@given(seeds)
def test_project_to_so3_of_noisy_rotation_is_nearest(seed):
    rng = rng_of(seed)
    R = rotations(rng, (6,))
    X = R + 0.05 * rng.standard_normal((6, 3, 3))
    P = project_to_so3(X)
    dist = np.linalg.norm(X - P, axis=(-2, -1))
    others = rotations(rng, (6, 50))
    # The projection is no farther from X than its own starting rotation or random rotations.
    assert np.all(dist <= np.linalg.norm(X - R, axis=(-2, -1)) + 1e-12)
    assert np.all(dist[:, None] <= np.linalg.norm(X[:, None] - others, axis=(-2, -1)) + 1e-12)


def test_project_to_so3_batch_shape_and_degenerate():
    assert project_to_so3(np.zeros((2, 0, 3, 3))).shape == (2, 0, 3, 3)
    P = project_to_so3(np.zeros((3, 3)))
    assert_proper_rotation(P)
    P = project_to_so3(np.outer([1.0, 2.0, 3.0], [0.0, 1.0, 1.0]))  # rank 1
    assert_proper_rotation(P)


# ----------------------------------------------------------------------------- rotation_mean


@given(seeds)
def test_rotation_mean_of_identical_rotations(seed):
    rng = rng_of(seed)
    R = rotations(rng, (3,))
    stack = np.repeat(R[:, None], 4, axis=1)
    np.testing.assert_allclose(rotation_mean(stack), R, atol=1e-14)
    np.testing.assert_allclose(rotation_mean(stack, weights=rng.uniform(0.1, 1.0, (3, 4))), R, atol=1e-14)


@given(seeds)
def test_rotation_mean_order_and_quaternion_sign_invariance(seed):
    rng = rng_of(seed)
    q = random_quats(rng, (6,))
    w = rng.uniform(0.1, 1.0, 6)
    ref = rotation_mean(quat_wxyz_to_matrix(q), w)
    perm = rng.permutation(6)
    np.testing.assert_allclose(rotation_mean(quat_wxyz_to_matrix(q[perm]), w[perm]), ref, atol=1e-13)
    signs = rng.choice([-1.0, 1.0], (6, 1))
    np.testing.assert_allclose(rotation_mean(quat_wxyz_to_matrix(signs * q), w), ref, atol=1e-13)


@given(seeds)
def test_rotation_mean_is_svd_projection_of_weighted_sum(seed):
    rng = rng_of(seed)
    R = rotations(rng, (2, 5))
    w = rng.uniform(0.0, 1.0, (2, 5))
    M = rotation_mean(R, w)
    assert_proper_rotation(M)
    np.testing.assert_allclose(M, svd_nearest_rotation(np.einsum("bk,bkij->bij", w, R)), atol=1e-10)
    np.testing.assert_allclose(rotation_mean(R, 7.0 * w), M, atol=1e-13)
    np.testing.assert_allclose(rotation_mean(R), svd_nearest_rotation(R.sum(axis=1)), atol=1e-10)


@given(seeds)
def test_rotation_mean_of_two_is_geodesic_midpoint(seed):
    rng = rng_of(seed)
    R1 = rotations(rng)
    rv = unit_vectors(rng) * rng.uniform(0.0, 0.95 * np.pi)
    R2 = R1 @ Rotation.from_rotvec(rv).as_matrix()
    mid = R1 @ Rotation.from_rotvec(rv / 2).as_matrix()
    np.testing.assert_allclose(rotation_mean(np.stack([R1, R2])), mid, atol=1e-10)


@given(seeds)
def test_rotation_mean_respects_weights_and_valid(seed):
    rng = rng_of(seed)
    R = rotations(rng, (6,))
    w = rng.uniform(0.1, 1.0, 6)
    keep = np.array([True, False, True, True, False, True])
    expected = rotation_mean(R[keep], w[keep])
    np.testing.assert_allclose(rotation_mean(R, np.where(keep, w, 0.0)), expected, atol=1e-13)
    np.testing.assert_allclose(rotation_mean(R, w, valid=keep), expected, atol=1e-13)
    # The mask wins over any weight: invalid rows may carry large weights.
    np.testing.assert_allclose(rotation_mean(R, np.where(keep, w, 1e6), valid=keep), expected, atol=1e-13)
    np.testing.assert_allclose(rotation_mean(R, valid=keep), rotation_mean(R[keep]), atol=1e-13)
    # A single valid row gives that rotation.
    one = np.zeros(6, bool)
    one[3] = True
    np.testing.assert_allclose(rotation_mean(R, w, valid=one), R[3], atol=1e-14)


@given(seeds)
def test_rotation_mean_weights_pull_towards_heavier(seed):
    rng = rng_of(seed)
    R = rotations(rng, (2,))
    heavy = rotation_mean(R, [0.9, 0.1])
    d0 = rotation_angle_deg(np.swapaxes(heavy, -1, -2) @ R[0])
    d1 = rotation_angle_deg(np.swapaxes(heavy, -1, -2) @ R[1])
    assert d0 <= d1 + 1e-9


def test_rotation_mean_all_zero_weights_raises():
    R = rotations(rng_of(0), (2, 3))
    with pytest.raises(ValueError, match="weights"):
        rotation_mean(R, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="weights"):
        rotation_mean(R, np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="valid"):
        rotation_mean(R, valid=np.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="weights"):
        rotation_mean(np.zeros((0, 3, 3)))


# ----------------------------------------------------------------------------- bad input

_BAD_ROTATIONS = {
    "non-orthonormal": np.diag([1.0, 1.0, 1.1]),
    "reflection": np.diag([1.0, 1.0, -1.0]),
    "nan": np.full((3, 3), np.nan),
    "inf": np.diag([np.inf, 1.0, 1.0]),
    "shape": np.eye(3)[:2],
    "string": np.array([["a"] * 3] * 3),
}


@pytest.mark.parametrize("q", [
    [1.0, 0.0, 0.0],                 # shape
    [np.nan, 0.0, 0.0, 0.0],         # NaN
    [np.inf, 0.0, 0.0, 0.0],         # inf
    [0.0, 0.0, 0.0, 0.0],            # zero
    [1.0, 0.1, 0.0, 0.0],            # not unit
])
def test_quat_wxyz_to_matrix_bad_input(q):
    with pytest.raises(ValueError, match="^q"):
        quat_wxyz_to_matrix(q)


def test_quat_wxyz_to_matrix_zero_even_when_normalizing():
    with pytest.raises(ValueError, match="^q"):
        quat_wxyz_to_matrix(np.zeros(4), normalize=True)


@pytest.mark.parametrize("kind", sorted(_BAD_ROTATIONS))
def test_matrix_to_quat_wxyz_bad_input(kind):
    with pytest.raises(ValueError, match="^R"):
        matrix_to_quat_wxyz(_BAD_ROTATIONS[kind])


@pytest.mark.parametrize("kind", sorted(_BAD_ROTATIONS))
def test_rotation_angle_deg_bad_input(kind):
    with pytest.raises(ValueError, match="^R"):
        rotation_angle_deg(_BAD_ROTATIONS[kind])


@pytest.mark.parametrize("which", ["a", "b"])
@pytest.mark.parametrize("bad", [
    [1.0, 0.0],              # shape
    [np.nan, 0.0, 1.0],      # NaN
    [np.inf, 0.0, 0.0],      # inf
    [0.0, 0.0, 0.0],         # zero vector
    [1.0, 1.0, 0.0],         # not unit
])
def test_rotation_between_bad_input(which, bad):
    args = {"a": [1.0, 0.0, 0.0], "b": [0.0, 1.0, 0.0], which: bad}
    with pytest.raises(ValueError, match=f"^{which}"):
        rotation_between(**args)


def test_rotation_between_batch_mismatch():
    rng = rng_of(1)
    with pytest.raises(ValueError, match=r"a \(2,\), b \(3,\)"):
        rotation_between(unit_vectors(rng, (2,)), unit_vectors(rng, (3,)))


@pytest.mark.parametrize("X", [np.zeros((3, 4)), np.zeros(3), np.full((3, 3), np.nan),
                               np.diag([np.inf, 1.0, 1.0]), np.array([["x"] * 3] * 3)])
def test_project_to_so3_bad_input(X):
    with pytest.raises(ValueError, match="^X"):
        project_to_so3(X)


@pytest.mark.parametrize("kind", sorted(_BAD_ROTATIONS))
def test_rotation_mean_bad_rotations(kind):
    R = np.stack([I3, _BAD_ROTATIONS[kind]]) if kind not in ("shape", "string") else _BAD_ROTATIONS[kind][None]
    with pytest.raises(ValueError, match="^R"):
        rotation_mean(R)


def test_rotation_mean_needs_a_set_axis():
    with pytest.raises(ValueError, match="^R"):
        rotation_mean(I3)


@pytest.mark.parametrize("w", [[1.0, -0.5], [1.0, np.nan], [1.0, np.inf], [1.0, 1.0, 1.0]])
def test_rotation_mean_bad_weights(w):
    with pytest.raises(ValueError, match="^weights"):
        rotation_mean(np.stack([I3, I3]), w)


@pytest.mark.parametrize("valid", [np.array([1, 1]), np.array([1.0, 0.0]), np.ones(3, bool)])
def test_rotation_mean_bad_valid(valid):
    with pytest.raises(ValueError, match="^valid"):
        rotation_mean(np.stack([I3, I3]), valid=valid)


@pytest.mark.parametrize("phi", [np.array([0.3, -0.2, 0.5]), np.array([1e-8, 0.0, 2e-8]), np.array([0.0, 2.9, 0.1])])
def test_left_jacobian_matches_finite_differences(phi):
    J = pg.left_jacobian(phi)
    h = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        step = Rotation.from_rotvec(phi + d) * Rotation.from_rotvec(phi).inv()
        np.testing.assert_allclose(step.as_rotvec() / h, J[:, k], atol=1e-5)


def test_left_jacobian_batches_and_checks_its_input():
    phis = np.array([[[0.3, -0.2, 0.5], [0.0, 2.9, 0.1]]])
    J = pg.left_jacobian(phis)
    assert J.shape == (1, 2, 3, 3)
    np.testing.assert_array_equal(J[0, 1], pg.left_jacobian(phis[0, 1]))
    with pytest.raises(ValueError, match="rotvecs"):
        pg.left_jacobian([[0.0, np.nan, 0.0]])
