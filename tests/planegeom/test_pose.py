"""Tests of planegeom.pose.Pose: construction, quaternions, homogeneous matrices, inverse, compose, apply, indexing."""

import numpy as np
import pytest
from hypothesis import given

from planegeom.pose import Pose
from tests.strategies import rng_of, rotations, seeds, translations

I3 = np.eye(3)


def random_pose(rng, shape=()):
    return Pose(rotations(rng, shape), translations(rng, shape))


def random_quats(rng, shape=()):
    q = rng.standard_normal(tuple(shape) + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def assert_identity(pose, atol=1e-12):
    np.testing.assert_allclose(pose.R, np.broadcast_to(I3, pose.R.shape), atol=atol, rtol=0)
    np.testing.assert_allclose(pose.t, 0.0, atol=atol, rtol=0)


# ----------------------------------------------------------------------------- construction


def test_identity():
    p = Pose.identity()
    assert p.shape == ()
    np.testing.assert_array_equal(p.R, I3)
    np.testing.assert_array_equal(p.t, np.zeros(3))
    b = Pose.identity((2, 3))
    assert b.shape == (2, 3) and b.R.shape == (2, 3, 3, 3) and b.t.shape == (2, 3, 3)
    assert_identity(b, atol=0)


def test_arrays_are_read_only_float64_copies():
    R = rotations(rng_of(0)).astype(np.float32)
    t = np.array([1.0, 2.0, 3.0], dtype=np.float32)
    p = Pose(R, t)
    assert p.R.dtype == np.float64 and p.t.dtype == np.float64
    with pytest.raises(ValueError):
        p.R[0, 0] = 2.0
    with pytest.raises(ValueError):
        p.t[0] = 2.0
    t[0] = 100.0
    assert p.t[0] == 1.0
    R64, t64 = rotations(rng_of(1)), np.zeros(3)
    p = Pose(R64, t64)
    t64[0] = 5.0
    assert p.t[0] == 0.0


def test_integer_translation_accepted():
    p = Pose(I3, np.array([1, 2, 3]))
    assert p.t.dtype == np.float64


@given(seeds)
def test_float32_input_accepted(seed):
    rng = rng_of(seed)
    R, t = rotations(rng, (4,)).astype(np.float32), translations(rng, (4,)).astype(np.float32)
    p = Pose(R, t)
    np.testing.assert_allclose(p.R, R, atol=0)
    assert p.apply(np.zeros((4, 1, 3), np.float32)).dtype == np.float64
    assert Pose.from_quat_wxyz(random_quats(rng, (4,)).astype(np.float32), t).shape == (4,)


# ----------------------------------------------------------------------------- quaternions


@given(seeds)
def test_quaternion_round_trip(seed):
    rng = rng_of(seed)
    q, t = random_quats(rng, (5,)), translations(rng, (5,))
    p = Pose.from_quat_wxyz(q, t)
    np.testing.assert_array_equal(p.t, t)
    back = p.as_quat_wxyz()
    np.testing.assert_allclose(back, q * np.sign(q[:, :1]), atol=1e-12)


@given(seeds)
def test_quaternion_sign_gives_same_pose(seed):
    rng = rng_of(seed)
    q, t = random_quats(rng, (5,)), translations(rng, (5,))
    np.testing.assert_allclose(Pose.from_quat_wxyz(-q, t).R, Pose.from_quat_wxyz(q, t).R, atol=1e-15)


@given(seeds)
def test_as_quat_is_canonical(seed):
    rng = rng_of(seed)
    q = random_quats(rng, (6,))
    q[:3] *= -np.sign(q[:3, :1])  # force w < 0 on half
    p = Pose.from_quat_wxyz(q, np.zeros((6, 3)))
    assert np.all(p.as_quat_wxyz()[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(p.as_quat_wxyz(), axis=-1), 1.0, atol=1e-14)
    raw = p.as_quat_wxyz(canonical=False)
    np.testing.assert_allclose(np.abs(np.sum(raw * q, axis=-1)), 1.0, atol=1e-12)


def test_quaternion_of_known_rotation():
    """A quarter turn about z, w first."""
    c = np.sqrt(0.5)
    p = Pose.from_quat_wxyz([c, 0.0, 0.0, c], np.zeros(3))
    np.testing.assert_allclose(p.apply([[1.0, 0.0, 0.0]]), [[0.0, 1.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(p.as_quat_wxyz(), [c, 0.0, 0.0, c], atol=1e-15)


def test_from_quat_normalize():
    p = Pose.from_quat_wxyz([3.0, 0.0, 0.0, 3.0], np.zeros(3), normalize=True)
    c = np.sqrt(0.5)
    np.testing.assert_allclose(p.as_quat_wxyz(), [c, 0.0, 0.0, c], atol=1e-15)


# ----------------------------------------------------------------------------- matrices


@given(seeds)
def test_matrix_round_trip(seed):
    rng = rng_of(seed)
    p = random_pose(rng, (2, 3))
    T = p.as_matrix()
    assert T.shape == (2, 3, 4, 4)
    np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (2, 3, 4)))
    q = Pose.from_matrix(T)
    np.testing.assert_array_equal(q.R, p.R)
    np.testing.assert_array_equal(q.t, p.t)


@given(seeds)
def test_matrix_acts_like_apply(seed):
    rng = rng_of(seed)
    p = random_pose(rng)
    X = rng.standard_normal((7, 3))
    Xh = np.concatenate([X, np.ones((7, 1))], axis=1)
    np.testing.assert_allclose((Xh @ p.as_matrix().T)[:, :3], p.apply(X), atol=1e-12)


# ----------------------------------------------------------------------------- algebra


@given(seeds)
def test_compose_with_inverse_is_identity(seed):
    p = random_pose(rng_of(seed), (4,))
    assert_identity(p.compose(p.inverse()))
    assert_identity(p.inverse().compose(p))


@given(seeds)
def test_inverse_is_an_involution(seed):
    p = random_pose(rng_of(seed), (3,))
    q = p.inverse().inverse()
    np.testing.assert_allclose(q.R, p.R, atol=1e-15)
    np.testing.assert_allclose(q.t, p.t, atol=1e-12)


@given(seeds)
def test_apply_of_compose_is_apply_twice(seed):
    rng = rng_of(seed)
    c_from_b, b_from_a = random_pose(rng, (3,)), random_pose(rng, (3,))
    X = rng.standard_normal((3, 5, 3))
    np.testing.assert_allclose(c_from_b.compose(b_from_a).apply(X), c_from_b.apply(b_from_a.apply(X)), atol=1e-12)


@given(seeds)
def test_inverse_undoes_apply(seed):
    rng = rng_of(seed)
    p = random_pose(rng)
    X = rng.standard_normal((6, 3))
    np.testing.assert_allclose(p.inverse().apply(p.apply(X)), X, atol=1e-12)


@given(seeds)
def test_compose_is_associative(seed):
    rng = rng_of(seed)
    a, b, c = (random_pose(rng) for _ in range(3))
    left, right = a.compose(b).compose(c), a.compose(b.compose(c))
    np.testing.assert_allclose(left.R, right.R, atol=1e-14)
    np.testing.assert_allclose(left.t, right.t, atol=1e-12)


@given(seeds)
def test_compose_broadcasts_batch_against_single(seed):
    rng = rng_of(seed)
    batch, single = random_pose(rng, (4,)), random_pose(rng)
    for composed in (batch.compose(single), single.compose(batch)):
        assert composed.shape == (4,)
    bs = batch.compose(single)
    for i in range(4):
        ref = batch[i].compose(single)
        np.testing.assert_allclose(bs.R[i], ref.R, atol=1e-15)
        np.testing.assert_allclose(bs.t[i], ref.t, atol=1e-14)


def test_apply_to_known_points():
    c = np.sqrt(0.5)
    p = Pose.from_quat_wxyz([c, 0.0, 0.0, c], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(p.apply([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [[1.0, 3.0, 3.0], [1.0, 2.0, 4.0]],
                               atol=1e-15)


@given(seeds)
def test_apply_batched_shapes(seed):
    rng = rng_of(seed)
    p = random_pose(rng, (2, 3))
    X = rng.standard_normal((2, 3, 4, 3))
    Y = p.apply(X)
    assert Y.shape == (2, 3, 4, 3)
    np.testing.assert_allclose(Y[1, 2], X[1, 2] @ p.R[1, 2].T + p.t[1, 2], atol=1e-14)
    # One point set under many poses, and many point sets under one pose.
    Y = p.apply(X[0, 0])
    assert Y.shape == (2, 3, 4, 3)
    np.testing.assert_allclose(Y[1, 0], X[0, 0] @ p.R[1, 0].T + p.t[1, 0], atol=1e-14)
    Y = p[0, 0].apply(X)
    np.testing.assert_allclose(Y[1, 2], X[1, 2] @ p.R[0, 0].T + p.t[0, 0], atol=1e-14)


# ----------------------------------------------------------------------------- indexing


@given(seeds)
def test_indexing(seed):
    rng = rng_of(seed)
    p = random_pose(rng, (5,))
    assert len(p) == 5
    for index in (0, -1, slice(1, 4), np.array([4, 0, 2]), np.array([True, False, True, False, True])):
        sub = p[index]
        np.testing.assert_array_equal(sub.R, p.R[index])
        np.testing.assert_array_equal(sub.t, p.t[index])
    assert p[2].shape == () and p[1:4].shape == (3,)
    q = random_pose(rng, (2, 3))
    assert len(q) == 2 and q[1].shape == (3,) and q[1, 2].shape == ()
    np.testing.assert_array_equal(q[1, 2].R, q.R[1, 2])


def test_unbatched_pose_has_no_len_or_index():
    p = Pose.identity()
    with pytest.raises(TypeError):
        len(p)
    with pytest.raises(IndexError):
        p[0]


def test_repr():
    assert "shape=(2,)" in repr(Pose.identity((2,)))
    assert repr(Pose.identity()).startswith("Pose(R=")


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("R", [
    np.diag([1.0, 1.0, 1.01]),                  # not orthonormal
    np.diag([1.0, 1.0, -1.0]),                  # reflection
    -I3,                                        # reflection (det -1)
    np.full((3, 3), np.nan),
    np.diag([np.inf, 1.0, 1.0]),
    np.eye(3)[:2],                              # shape
    np.eye(4),                                  # shape
])
def test_bad_rotation(R):
    with pytest.raises(ValueError, match="^R"):
        Pose(R, np.zeros(3))


@pytest.mark.parametrize("t", [np.zeros(2), np.zeros((3, 1)), [np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0], ["a", "b", "c"]])
def test_bad_translation(t):
    with pytest.raises(ValueError, match="^t"):
        Pose(I3, t)


def test_batch_shapes_must_agree():
    with pytest.raises(ValueError, match="R and t"):
        Pose(np.broadcast_to(I3, (2, 3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="R and t"):
        Pose(I3, np.zeros((1, 3)))


def test_identity_bad_shape():
    with pytest.raises(ValueError, match="shape"):
        Pose.identity((-1,))


@pytest.mark.parametrize("q", [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0]])
def test_from_quat_bad_quaternion(q):
    with pytest.raises(ValueError, match="^q"):
        Pose.from_quat_wxyz(q, np.zeros(3))


def test_from_quat_bad_translation():
    with pytest.raises(ValueError, match="^t"):
        Pose.from_quat_wxyz([1.0, 0.0, 0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="R and t"):
        Pose.from_quat_wxyz(np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)), np.zeros((3, 3)))


@pytest.mark.parametrize("T", [np.eye(4)[:3], np.full((4, 4), np.nan), np.diag([1.0, 1.0, 1.0, 2.0]),
                               np.vstack([np.eye(4)[:3], [0.1, 0.0, 0.0, 1.0]])])
def test_from_matrix_bad_input(T):
    with pytest.raises(ValueError, match="^T"):
        Pose.from_matrix(T)


def test_from_matrix_bad_rotation_block():
    T = np.eye(4)
    T[2, 2] = -1.0
    with pytest.raises(ValueError, match="^R"):
        Pose.from_matrix(T)


@pytest.mark.parametrize("other", [np.eye(4), None, (I3, np.zeros(3))])
def test_compose_bad_input(other):
    with pytest.raises(ValueError, match="^other"):
        Pose.identity().compose(other)


@pytest.mark.parametrize("points", [np.zeros(3), np.zeros((4, 2)), [[np.nan, 0.0, 0.0]], [[np.inf, 0.0, 0.0]]])
def test_apply_bad_points(points):
    with pytest.raises(ValueError, match="^points"):
        Pose.identity().apply(points)


def test_apply_batch_mismatch():
    with pytest.raises(ValueError, match="points"):
        Pose.identity((3,)).apply(np.zeros((2, 4, 3)))


def test_indexing_applies_to_batch_axes_only():
    """Indices (including Ellipsis) select poses, never matrix entries."""
    R = rotations(rng_of(8), (4, 2))
    P = Pose(R, np.arange(24.0).reshape(4, 2, 3))
    assert P[..., 0].shape == (4,)
    np.testing.assert_array_equal(P[..., 1].R, R[:, 1])
    np.testing.assert_array_equal(P[1:3].t, np.arange(24.0).reshape(4, 2, 3)[1:3])
    assert P[2, 1].shape == ()
