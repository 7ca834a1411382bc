"""A box room with a cabinet, rendered analytically into depth, plane ids and colours (no shared data).

World: x right, y down (the floor is y = +1.3), z forward, metres; the room spans x in [-2.5, 2.5],
y in [-1.3, 1.3], z in [-3, 3]; a cabinet (an axis-aligned box) stands on the floor against the
back wall. Each of the 6 walls and the cabinet's 4 faces that can be seen is one plane with its own colour.
"""

from __future__ import annotations

import numpy as np

import planegeom as pg
from planegeom.rgbd import RGBDFrame

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
ROOM = np.array([[-2.5, 2.5], [-1.3, 1.3], [-3.0, 3.0]])
CABINET = np.array([[0.4, 1.6], [0.5, 1.3], [2.2, 3.0]])
# plane k: axis, value, outward-looking side; walls 0-5 then the cabinet's faces 6-10
PLANES = [(0, -2.5), (0, 2.5), (1, -1.3), (1, 1.3), (2, -3.0), (2, 3.0),
          (0, 0.4), (0, 1.6), (1, 0.5), (2, 2.2)]
COLOURS = np.array([[200, 60, 60], [60, 200, 60], [230, 230, 230], [150, 100, 40], [60, 60, 200], [200, 200, 60],
                    [160, 40, 160], [40, 160, 160], [90, 90, 90], [240, 150, 20]], np.uint8)


def _hits(origin, dirs):
    """Ray parameter and plane id of the first hit of rays origin + s dirs (N, 3), world frame."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s_room = np.where(dirs > 0, (ROOM[:, 1] - origin) / dirs, (ROOM[:, 0] - origin) / dirs)
        inv = 1.0 / dirs
        lo = (CABINET[:, 0] - origin) * inv
        hi = (CABINET[:, 1] - origin) * inv
    s_room = np.where(np.isfinite(s_room) & (s_room > 0), s_room, np.inf)
    axis = np.argmin(s_room, axis=1)
    s = s_room[np.arange(len(dirs)), axis]
    wall = 2 * axis + (dirs[np.arange(len(dirs)), axis] > 0)
    enter = np.minimum(lo, hi)
    leave = np.maximum(lo, hi)
    t_in = np.nanmax(enter, axis=1)
    t_out = np.nanmin(leave, axis=1)
    face_axis = np.nanargmax(enter, axis=1)
    hit_box = (t_in < t_out) & (t_in > 0) & (t_in < s)
    # the cabinet face entered: the low side of its axis when the ray goes in +axis, else the high side;
    # its bottom lies on the floor (3) and its back on the back wall (5)
    positive = dirs[np.arange(len(dirs)), face_axis] > 0
    face = np.select([(face_axis == 0) & positive, face_axis == 0, (face_axis == 1) & positive, face_axis == 1,
                      (face_axis == 2) & positive], [6, 7, 8, 3, 9], 5)
    return np.where(hit_box, t_in, s), np.where(hit_box, face, wall)


def render(world_from_cam: pg.Pose, size=(640, 480), rng=None):
    """(depth (H, W), plane id (H, W), RGB image (H, W, 3)) seen by a camera in the room."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1).reshape(-1, 3)
    dirs = rays @ world_from_cam.R.T
    s, pid = _hits(world_from_cam.t, dirs)
    depth = s.reshape(H, W)  # rays have z = 1 in the camera, so s is the z-depth
    image = COLOURS[pid].reshape(H, W, 3).astype(np.int16)
    rng = np.random.default_rng(0) if rng is None else rng
    image = np.clip(image + rng.integers(-12, 13, image.shape), 0, 255).astype(np.uint8)
    return depth, pid.reshape(H, W), image


def frame(world_from_cam: pg.Pose, name: str = "room") -> tuple[RGBDFrame, np.ndarray]:
    depth, pid, image = render(world_from_cam)
    return RGBDFrame(depth, K, image, name), pid


def planes_in_camera(world_from_cam: pg.Pose, ids) -> tuple[np.ndarray, np.ndarray]:
    """(normals (k, 3), offsets (k,)) of room planes ``ids`` in the camera frame, n pointing from the camera."""
    cam_from_world = world_from_cam.inverse()
    out_n, out_d = [], []
    for k in ids:
        axis, value = PLANES[k]
        n = np.zeros(3)
        n[axis] = 1.0
        d = value
        n_c = cam_from_world.R @ n
        d_c = d + n_c @ cam_from_world.t
        if d_c < 0:
            n_c, d_c = -n_c, -d_c
        out_n.append(n_c)
        out_d.append(d_c)
    return np.array(out_n), np.array(out_d)


def camera(yaw_deg: float, position, pitch_deg: float = 10.0) -> pg.Pose:
    """world_from_cam of a camera at ``position`` turned by yaw (about world y) and pitched down."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("yx", [yaw_deg, -pitch_deg], degrees=True).as_matrix()
    return pg.Pose(R, np.asarray(position, float))
