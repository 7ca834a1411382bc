"""Lifting pixels onto planes: lifted points lie on their plane and project back to their pixels."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planegeom import MP3D_K
from planegeom.reconstruct import lift_pixels, mask_cells, mask_pixels
from planegeom.reconstruct.lift import cell_corners

from .room import WALL_NORMALS, WALL_OFFSETS, room_pair


@given(st.integers(0, 2**31 - 1))
def test_lifted_points_lie_on_the_plane_and_project_back(seed):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n[2] = abs(n[2]) + 0.3
    n /= np.linalg.norm(n)
    d = rng.uniform(0.5, 8.0)
    px = rng.uniform([-0.5, -0.5], [639.5, 479.5], size=(50, 2))
    X, valid = lift_pixels(px, n, d, MP3D_K)
    assert np.all(np.isnan(X[~valid]))
    Xv = X[valid]
    assert np.allclose(Xv @ n, d, atol=1e-9 * d) and np.all(Xv[:, 2] > 0)
    back = Xv @ MP3D_K.T
    assert np.allclose(back[:, :2] / back[:, 2:], px[valid], atol=1e-8)
    # the rays with n . r > 0 are exactly the valid ones
    r = np.concatenate([px, np.ones((50, 1))], 1) @ np.linalg.inv(MP3D_K).T
    assert np.array_equal(valid, r @ n > 0)


def test_rays_that_miss_the_plane_in_front_are_invalid():
    # the plane z = -1 is behind the camera; the plane x = 1 is met only by rays to the right
    X, valid = lift_pixels([[320.0, 240.0]], [0.0, 0.0, -1.0], -1.0, MP3D_K)   # n . X = d with d < 0: z = 1
    assert valid[0] and np.allclose(X[0], [0, 0, 1])
    _, valid = lift_pixels([[320.0, 240.0]], [0.0, 0.0, -1.0], 1.0, MP3D_K)      # z = -1
    assert not valid[0]
    _, valid = lift_pixels([[100.0, 240.0], [400.0, 240.0], [320.0, 240.0]], [1.0, 0, 0], 1.0, MP3D_K)
    assert valid.tolist() == [False, True, False]


def test_room_mask_pixels_lift_onto_the_true_walls():
    room = room_pair()
    scale = 640 / room.mask_size[0]
    for planes, walls, cam in ((room.planes1, room.walls1, room.world_from_cam1), (room.planes2, room.walls2, room.world_from_cam2)):
        for k, wall in enumerate(walls):
            px = mask_pixels(planes.masks[k])
            px_k = (px + 0.5) * scale - 0.5           # the same pixel centres in the K image
            X, valid = lift_pixels(px_k, planes.normals[k], planes.offsets[k], MP3D_K)
            assert valid.all()
            world = cam.apply(X)
            assert np.allclose(world @ WALL_NORMALS[wall], WALL_OFFSETS[wall], atol=1e-9)


def test_mask_cells_and_corners():
    m = np.zeros((5, 7), bool)
    m[:2, :4] = True
    m[4, 6] = True
    c = mask_cells(m, 2)
    assert c.shape == (3, 4)
    assert c.tolist() == [[True, True, False, False], [False, False, False, False], [False, False, False, True]]
    assert np.array_equal(mask_cells(m, 1), m)
    x, y = cell_corners((5, 7), 2)
    assert x.tolist() == [-0.5, 1.5, 3.5, 5.5, 6.5] and y.tolist() == [-0.5, 1.5, 3.5, 4.5]
    assert mask_pixels(m).tolist()[:2] == [[0.0, 0.0], [1.0, 0.0]]


def test_bad_inputs():
    with pytest.raises(ValueError, match="pixels"):
        lift_pixels(np.zeros((3, 3)), [0, 0, 1.0], 1.0, MP3D_K)
    with pytest.raises(ValueError, match="normal"):
        lift_pixels(np.zeros((3, 2)), [0, 0, 2.0], 1.0, MP3D_K)
    with pytest.raises(ValueError, match="offset"):
        lift_pixels(np.zeros((3, 2)), [0, 0, 1.0], np.ones(2), MP3D_K)
    with pytest.raises(ValueError, match="K"):
        lift_pixels(np.zeros((3, 2)), [0, 0, 1.0], 1.0, np.eye(2))
    with pytest.raises(ValueError, match="mask"):
        mask_pixels(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="cell"):
        mask_cells(np.zeros((2, 2), bool), 0)
