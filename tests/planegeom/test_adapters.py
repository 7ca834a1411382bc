"""Tests of planegeom.adapters: the Habitat <-> OpenCV pose flip, the official rel_pose form, n*d planes."""

import numpy as np
import pytest
from hypothesis import given

from planegeom.adapters import (
    HABITAT_FLIP,
    planes_from_nd,
    planes_to_nd,
    pose_from_habitat,
    pose_from_official,
    pose_to_habitat,
    pose_to_official,
)
from planegeom.planes import canonical_planes, warp_planes
from planegeom.pose import Pose
from planegeom.rotations import quat_wxyz_to_matrix
from tests.strategies import offsets, rng_of, rotations, seeds, translations, unit_vectors

F = np.diag([1.0, -1.0, -1.0])
I3 = np.eye(3)


def random_quats(rng, shape=()):
    q = rng.standard_normal(tuple(shape) + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_habitat_flip_constant():
    np.testing.assert_array_equal(HABITAT_FLIP, F)


# ----------------------------------------------------------------------------- Habitat poses


@given(seeds)
def test_flip_identity(seed):
    """R_cv = F R_h F and t_cv = F t_h, batched."""
    rng = rng_of(seed)
    R_h, t_h = rotations(rng, (2, 3)), translations(rng, (2, 3))
    R_cv, t_cv = pose_from_habitat(R_h, t_h)
    assert R_cv.shape == (2, 3, 3, 3) and t_cv.shape == (2, 3, 3)
    np.testing.assert_allclose(R_cv, F @ R_h @ F, atol=0)
    np.testing.assert_allclose(t_cv, t_h @ F.T, atol=0)


@given(seeds)
def test_habitat_round_trips(seed):
    rng = rng_of(seed)
    R, t = rotations(rng, (4,)), translations(rng, (4,))
    for there, back in ((pose_to_habitat, pose_from_habitat), (pose_from_habitat, pose_to_habitat)):
        R2, t2 = back(*there(R, t))
        np.testing.assert_array_equal(R2, R)
        np.testing.assert_array_equal(t2, t)


@given(seeds)
def test_habitat_pose_moves_flipped_points(seed):
    """X2_cv = R_cv X1_cv + t_cv is the same motion as X2_h = R_h X1_h + t_h with X_h = F X_cv."""
    rng = rng_of(seed)
    R_h, t_h = rotations(rng), translations(rng)
    R_cv, t_cv = pose_from_habitat(R_h, t_h)
    X1 = rng.standard_normal((5, 3))
    via_habitat = ((X1 @ F.T) @ R_h.T + t_h) @ F.T
    np.testing.assert_allclose(X1 @ R_cv.T + t_cv, via_habitat, atol=1e-12)


@given(seeds)
def test_warp_in_opencv_equals_warp_in_habitat(seed):
    """Warping with the OpenCV pose = flip planes to Habitat, warp with the Habitat pose, flip back."""
    rng = rng_of(seed)
    n1, d1 = unit_vectors(rng, (6,)), offsets(rng, (6,))
    R_h, t_h = rotations(rng), translations(rng)
    R_cv, t_cv = pose_from_habitat(R_h, t_h)
    n_cv, d_cv = warp_planes(n1, d1, R_cv, t_cv)
    n_h, d_h = warp_planes(n1 @ F.T, d1, R_h, t_h)
    np.testing.assert_allclose(n_cv, n_h @ F.T, atol=1e-14)
    np.testing.assert_allclose(d_cv, d_h, atol=1e-12)
    # In n*d form (the official foot points), F maps one onto the other.
    np.testing.assert_allclose(planes_to_nd(n_cv, d_cv), planes_to_nd(n_h, d_h) @ F.T, atol=1e-12)


def test_habitat_float32_accepted():
    R, t = pose_from_habitat(rotations(rng_of(0)).astype(np.float32), np.ones(3, np.float32))
    assert R.dtype == np.float64 and t.dtype == np.float64
    R, t = pose_to_habitat(rotations(rng_of(0)).astype(np.float32), np.ones(3, np.float32))
    assert R.dtype == np.float64 and t.dtype == np.float64


# ----------------------------------------------------------------------------- official rel_pose


@given(seeds)
def test_pose_from_official(seed):
    rng = rng_of(seed)
    q, pos = random_quats(rng, (3,)), translations(rng, (3,))
    pose = pose_from_official(pos, q)
    assert isinstance(pose, Pose) and pose.shape == (3,)
    np.testing.assert_allclose(pose.R, F @ quat_wxyz_to_matrix(q) @ F, atol=1e-15)
    np.testing.assert_allclose(pose.t, pos @ F.T, atol=0)
    other = pose_from_official(pos, -q)
    np.testing.assert_allclose(other.R, pose.R, atol=1e-15)


@given(seeds)
def test_official_round_trip(seed):
    rng = rng_of(seed)
    q, pos = random_quats(rng, (4,)), translations(rng, (4,))
    pos2, q2 = pose_to_official(pose_from_official(pos, q))
    np.testing.assert_allclose(pos2, pos, atol=1e-15)
    assert np.all(q2[:, 0] >= 0)
    np.testing.assert_allclose(q2, q * np.sign(q[:, :1]), atol=1e-12)
    pose = Pose(rotations(rng, (4,)), translations(rng, (4,)))
    back = pose_from_official(*pose_to_official(pose))
    np.testing.assert_allclose(back.R, pose.R, atol=1e-12)
    np.testing.assert_allclose(back.t, pose.t, atol=1e-15)


def test_official_known_case():
    """A 180-degree yaw about Habitat y (up), q = (0, 0, 1, 0), is a 180-degree turn about OpenCV y (down)."""
    pose = pose_from_official([1.0, 2.0, 3.0], [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(pose.R, np.diag([-1.0, 1.0, -1.0]), atol=1e-15)
    np.testing.assert_allclose(pose.t, [1.0, -2.0, -3.0], atol=0)


def test_official_float32_accepted():
    pose = pose_from_official(np.ones(3, np.float32), np.array([1.0, 0.0, 0.0, 0.0], np.float32))
    assert pose.R.dtype == np.float64


# ----------------------------------------------------------------------------- n*d planes


@given(seeds)
def test_nd_round_trip(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (2, 5)), offsets(rng, (2, 5))
    p = planes_to_nd(n, d)
    np.testing.assert_allclose(p, n * d[..., None], atol=0)
    n2, d2 = planes_from_nd(p)
    np.testing.assert_allclose(n2, n, atol=1e-15)
    np.testing.assert_allclose(d2, d, atol=1e-14)
    np.testing.assert_allclose(planes_to_nd(n2, d2), p, atol=1e-14)


@given(seeds)
def test_nd_of_negative_offset_is_same_plane(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (5,)), rng.uniform(-3.0, -0.5, 5)
    p = planes_to_nd(n, d)
    nc, dc = canonical_planes(n, d)
    np.testing.assert_allclose(p, planes_to_nd(nc, dc), atol=1e-15)
    n2, d2 = planes_from_nd(p)
    np.testing.assert_allclose(n2, nc, atol=1e-15)
    np.testing.assert_allclose(d2, dc, atol=1e-14)


def test_planes_from_nd_min_offset():
    p = np.array([[0.0, 0.0, 1e-6]])
    n, d = planes_from_nd(p)
    np.testing.assert_allclose(n, [[0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="^p"):
        planes_from_nd(p, min_offset=1e-3)


def test_nd_float32_accepted():
    n, d = planes_from_nd(np.array([[0.0, 0.0, 2.0]], np.float32))
    assert n.dtype == np.float64 and d.dtype == np.float64
    assert planes_to_nd(n.astype(np.float32), d.astype(np.float32)).dtype == np.float64


# ----------------------------------------------------------------------------- bad input

_BAD_R = {
    "non-orthonormal": np.diag([1.0, 1.0, 1.1]),
    "reflection": F @ np.diag([1.0, 1.0, -1.0]),
    "nan": np.full((3, 3), np.nan),
    "inf": np.diag([np.inf, 1.0, 1.0]),
    "shape": np.eye(2),
}
_BAD_T = {"shape": np.zeros(2), "nan": np.array([np.nan, 0.0, 0.0]), "inf": np.array([0.0, 0.0, -np.inf])}


@pytest.mark.parametrize("fn", [pose_from_habitat, pose_to_habitat])
@pytest.mark.parametrize("kind", sorted(_BAD_R))
def test_habitat_bad_rotation(fn, kind):
    with pytest.raises(ValueError, match="^R"):
        fn(_BAD_R[kind], np.zeros(3))


@pytest.mark.parametrize("fn", [pose_from_habitat, pose_to_habitat])
@pytest.mark.parametrize("kind", sorted(_BAD_T))
def test_habitat_bad_translation(fn, kind):
    with pytest.raises(ValueError, match="^t"):
        fn(I3, _BAD_T[kind])


@pytest.mark.parametrize("kind", sorted(_BAD_T))
def test_pose_from_official_bad_position(kind):
    with pytest.raises(ValueError, match="position"):
        pose_from_official(_BAD_T[kind], [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("q", [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0]])
def test_pose_from_official_bad_rotation(q):
    with pytest.raises(ValueError, match="rotation_wxyz"):
        pose_from_official(np.zeros(3), q)


def test_pose_from_official_batch_mismatch():
    with pytest.raises(ValueError, match="position"):
        pose_from_official(np.zeros((2, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)))


def test_pose_from_official_normalize():
    pose = pose_from_official(np.zeros(3), [2.0, 0.0, 2.0, 0.0], normalize=True)
    np.testing.assert_allclose(pose.R, F @ quat_wxyz_to_matrix(np.array([1.0, 0.0, 1.0, 0.0]) / np.sqrt(2.0)) @ F,
                               atol=1e-15)
    with pytest.raises(ValueError, match="rotation_wxyz"):
        pose_from_official(np.zeros(3), np.zeros(4), normalize=True)


@pytest.mark.parametrize("pose", [None, (I3, np.zeros(3)), np.eye(4)])
def test_pose_to_official_bad_input(pose):
    with pytest.raises(ValueError, match="^pose"):
        pose_to_official(pose)


@pytest.mark.parametrize("p", [np.zeros((2, 3)), np.zeros(3), np.full((1, 3), np.nan), np.full((1, 3), np.inf),
                               np.ones((2, 2))])
def test_planes_from_nd_bad_input(p):
    with pytest.raises(ValueError, match="^p"):
        planes_from_nd(p)


def test_planes_from_nd_uses_given_name():
    with pytest.raises(ValueError, match="^p1"):
        planes_from_nd(np.zeros((1, 3)), "p1")


@pytest.mark.parametrize("n", [np.zeros((2, 3)), np.array([[0.0, 0.0, 1.1], [0.0, 0.0, 1.0]]),
                               np.full((2, 3), np.nan), np.ones((2, 2))])
def test_planes_to_nd_bad_normals(n):
    with pytest.raises(ValueError, match="^normals"):
        planes_to_nd(n, np.ones(2))


@pytest.mark.parametrize("d", [[1.0, np.nan], [np.inf, 1.0], [1.0, 1.0, 1.0]])
def test_planes_to_nd_bad_offsets(d):
    with pytest.raises(ValueError, match="^offsets"):
        planes_to_nd(I3[:2], d)


def test_habitat_cameras_flip_only_the_camera_axes():
    from planegeom import quat_wxyz_to_matrix
    from planegeom.adapters import camera_from_habitat, camera_to_habitat

    rng = np.random.default_rng(4)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pos = rng.normal(size=(5, 3))
    cams = camera_from_habitat(pos, q)
    assert cams.shape == (5,)
    # a point on the Habitat camera's -z axis (in front of it) is in front of the OpenCV camera (+z)
    R_h = quat_wxyz_to_matrix(q)
    ahead = pos + np.einsum("bij,j->bi", R_h, [0.0, 0.0, -2.0])
    local = np.einsum("bji,bj->bi", cams.R, ahead - cams.t)
    np.testing.assert_allclose(local, np.tile([0.0, 0.0, 2.0], (5, 1)), atol=1e-12)
    back_pos, back_q = camera_to_habitat(cams)
    np.testing.assert_allclose(back_pos, pos)
    np.testing.assert_allclose(np.abs(np.einsum("bi,bi->b", back_q, q)), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="world_from_cam: expected a Pose"):
        camera_to_habitat(np.eye(4))
