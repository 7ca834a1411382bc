"""Tests of planegeom.render: plane ids and depth by ray casting (Open3D), checked against geometry."""

import numpy as np
import pytest
from hypothesis import given, settings

from planegeom import MP3D_K, Pose
from planegeom.synth import RoomConfig, generate_scene
from planegeom.synth.textures import plane_axes
from tests.image_pairs import _BOX_NORMALS, _BOX_OFFSETS, _render, world_from_camera
from tests.planegeom.synth.test_scene import BUSY, box_room
from tests.strategies import rotations, seeds

pytest.importorskip("open3d")
from planegeom.camera import MP3D_IMAGE_SIZE, scale_intrinsics
from planegeom.synth.render import SceneRenderer, pixel_centres

CLOSED = RoomConfig(l_shape_probability=0.5, furniture_count_range=(2, 5), door_count_range=(1, 3),
                    window_count_range=(1, 4), corridor_probability=1.0)


def upright_cameras(scene, rng, count, margin=0.5):
    """Cameras in free space at 1.2-1.7 m, pitched -11 degrees, looking towards the room centre +- 60 degrees."""
    lo, hi = scene.footprint.min(axis=0), scene.footprint.max(axis=0)
    R, C = [], []
    while len(C) < count:
        p = np.r_[rng.uniform(lo, hi), rng.uniform(1.2, 1.7)]
        if scene.free_space(p[None], margin)[0]:
            yaw = np.degrees(np.arctan2(-p[1], -p[0])) + rng.uniform(-60, 60)
            pose = world_from_camera(p, yaw)
            R.append(pose.R)
            C.append(pose.t)
    return Pose(np.array(R), np.array(C))


def camera_points(depth, size):
    """Camera-frame points (..., H, W, 3) of z-depths (..., H, W) of an image of ``size``."""
    K = scale_intrinsics(MP3D_K, size)
    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    with np.errstate(invalid="ignore"):
        return rays * depth[..., None]


def numpy_box_render(world_from_cam, K, size, normals, offsets):
    """Nearest front-facing plane hit of every pixel ray in a convex room (the exact reference);
    K is the intrinsics of the ``size`` image, pixel (u, v) the ray K^-1 [u, v, 1]."""
    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T @ world_from_cam.R.T
    C = world_from_cam.t
    slope = rays @ normals.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offsets - normals @ C) / slope
    t = np.where((slope < 0) & (t > 0), t, np.inf)
    pid = np.argmin(t, axis=-1)
    return pid, np.take_along_axis(t, pid[..., None], -1)[..., 0]


@given(seed=seeds)
@settings(max_examples=8)
def test_depth_lies_on_the_plane_of_its_id(seed):
    rng = np.random.default_rng(seed)
    scene = generate_scene(rng, BUSY)
    poses = upright_cameras(scene, rng, 4)
    size = (160, 120)
    pid, depth = SceneRenderer(scene).render(poses, MP3D_K, size)
    assert pid.shape == depth.shape == (4, 120, 160)
    assert pid.dtype == np.int32 and depth.dtype == np.float64
    hit = pid >= 0
    assert hit.mean() > 0.9
    assert np.all(np.isinf(depth[~hit])) and np.all(depth[hit] > 0)
    n_cam, d_cam = scene.planes_in_camera(poses)                         # (4, P, 3), (4, P)
    X = camera_points(depth, size)
    b = np.broadcast_to(np.arange(4)[:, None, None], pid.shape)[hit]
    p = pid[hit]
    residual = np.einsum("ri,ri->r", X[hit], n_cam[b, p]) - d_cam[b, p]
    assert np.abs(residual).max() <= 1e-6
    assert np.all(d_cam[b, p] > 0)  # every hit is on the visible side of its plane


def test_agrees_with_the_numpy_box_room_fixture():
    # tests/image_pairs renders the box [-2.5, 2.5] x [-2, 2] x [0, 2.8] exactly (K of the image itself).
    scene = box_room(5.0, 4.0, 2.8)
    mapping = np.array([int(np.flatnonzero(np.all(np.isclose(np.c_[scene.plane_normals, scene.plane_offsets],
                                                              np.r_[n, o]), axis=1))[0])
                        for n, o in zip(_BOX_NORMALS, _BOX_OFFSETS)])
    renderer = SceneRenderer(scene)
    for position, yaw, pitch, size in (([0.3, -0.2, 1.5], 0.0, -11.0, MP3D_IMAGE_SIZE), ([-1.2, -1.0, 1.5], 40.0, -11.0, MP3D_IMAGE_SIZE),
                                       ([1.0, 1.2, 0.6], 200.0, 30.0, (160, 120))):
        pose = world_from_camera(position, yaw, pitch)
        ref_id, ref_depth, _ = _render(pose, scale_intrinsics(MP3D_K, size), size, None, set(range(6)))
        pid, depth = renderer.render(pose, MP3D_K, size)
        assert pid.shape == ref_id.shape == (size[1], size[0])
        same = pid == mapping[ref_id]
        assert same.mean() > 0.999          # differences only where a pixel ray passes through an edge
        np.testing.assert_allclose(depth[same], ref_depth[same], rtol=1e-12)
        np.testing.assert_allclose(depth, ref_depth, rtol=1e-5)


@given(seed=seeds)
@settings(max_examples=10)
def test_ids_agree_with_numpy_ray_plane_intersection(seed):
    rng = np.random.default_rng(seed)
    W, D, H = rng.uniform(3, 8), rng.uniform(3, 8), rng.uniform(2.4, 3.0)
    scene = box_room(W, D, H)
    C = np.r_[rng.uniform(-W / 2 + 0.3, W / 2 - 0.3), rng.uniform(-D / 2 + 0.3, D / 2 - 0.3), rng.uniform(0.3, H - 0.3)]
    pose = Pose(rotations(rng), C)                   # any orientation, ceiling and floor included
    size = (160, 120)
    pid, depth = SceneRenderer(scene).render(pose, MP3D_K, size)
    ref_id, ref_depth = numpy_box_render(pose, scale_intrinsics(MP3D_K, size), size, scene.plane_normals,
                                         scene.plane_offsets)
    assert np.all(pid >= 0)
    same = pid == ref_id
    assert same.mean() > 0.995
    np.testing.assert_allclose(depth[same], ref_depth[same], rtol=1e-12)
    np.testing.assert_allclose(depth, ref_depth, rtol=1e-4)


def test_batch_render_equals_single_renders():
    rng = np.random.default_rng(4)
    scene = generate_scene(rng, BUSY)
    renderer = SceneRenderer(scene)
    poses = upright_cameras(scene, rng, 6)
    batch_id, batch_depth = renderer.render(poses, MP3D_K)
    for i in range(6):
        pid, depth = renderer.render(poses[i], MP3D_K)
        assert pid.tobytes() == batch_id[i].tobytes() and depth.tobytes() == batch_depth[i].tobytes()
    # (2, 3) batches keep their shape; cast_pixels at the pixel centres is the same computation.
    grid_id, _ = renderer.render(Pose(poses.R.reshape(2, 3, 3, 3), poses.t.reshape(2, 3, 3)), MP3D_K)
    assert grid_id.shape == (2, 3, 120, 160)
    np.testing.assert_array_equal(grid_id.reshape(6, 120, 160), batch_id)
    cid, cdepth, points = renderer.cast_pixels(poses, MP3D_K, pixel_centres((160, 120)).reshape(-1, 2))
    np.testing.assert_array_equal(cid.reshape(6, 120, 160), batch_id)
    np.testing.assert_array_equal(cdepth.reshape(6, 120, 160), batch_depth)
    # World points are the camera centre plus depth along the pixel ray.
    X_cam = camera_points(batch_depth, (160, 120)).reshape(6, -1, 3)
    np.testing.assert_allclose(points, np.einsum("bij,bnj->bni", poses.R, X_cam) + poses.t[:, None], atol=1e-9)


def test_background_is_minus_one_and_inf():
    scene = box_room()
    renderer = SceneRenderer(scene)
    # Outside the room and looking away from it, nothing is in view (faces are one-sided).
    pid, depth = renderer.render(world_from_camera([6.0, 0.0, 1.4], 0.0), MP3D_K)
    assert np.all(pid == -1) and np.all(np.isinf(depth))
    # Doors onto nothing: a full turn from the room centre sees through them.
    open_doors = generate_scene(np.random.default_rng(0), RoomConfig(
        l_shape_probability=0.0, door_count_range=(4, 4), corridor_probability=0.0, furniture_count_range=(0, 0)))
    yaws = np.arange(0, 360, 30)
    poses = [world_from_camera([0.0, 0.0, 1.2], y, 0.0) for y in yaws]
    pid, depth = SceneRenderer(open_doors).render(Pose(np.stack([p.R for p in poses]), np.stack([p.t for p in poses])),
                                                  MP3D_K)
    miss = pid == -1
    assert miss.any() and not miss.all()
    assert np.all(np.isinf(depth[miss])) and np.all(np.isfinite(depth[~miss]))


def edge_points(scene, per_edge=7):
    """Points along every triangle edge (vertices included), and which of them lie inside the surface
    of their plane: 1e-4 m away in 8 directions within the plane, the coplanar triangles still cover
    them (quad diagonals, cells of a split wall, the cut between coplanar instances)."""
    tri = scene.vertices[scene.triangles]
    s = np.linspace(0.0, 1.0, per_edge)[None, :, None]
    points = np.concatenate([tri[:, k, None] * (1 - s) + tri[:, (k + 1) % 3, None] * s for k in range(3)], axis=1)
    key = np.c_[scene.plane_normals, scene.plane_offsets].round(9)[scene.triangle_plane]
    interior = np.zeros(points.shape[:2], dtype=bool)
    angles = np.arange(8) * np.pi / 4
    for group in np.unique(key, axis=0):
        members = np.flatnonzero(np.all(key == group, axis=1))
        e1, e2 = plane_axes(group[:3])
        to2d = np.stack([e1, e2], axis=1)                                         # (3, 2)
        A = tri[members] @ to2d                                                   # (k, 3, 2)
        P = points[members] @ to2d                                                # (k, 3m, 2)
        probes = P[..., None, :] + 1e-4 * np.stack([np.cos(angles), np.sin(angles)], -1)  # (k, 3m, 8, 2)
        d = probes[..., None, :] - A[:, 0]                                        # (..., k_tri, 2)
        u, v = A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]
        det = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        b1 = (d[..., 0] * v[:, 1] - d[..., 1] * v[:, 0]) / det
        b2 = (u[:, 0] * d[..., 1] - u[:, 1] * d[..., 0]) / det
        covered = np.any((b1 >= -1e-12) & (b2 >= -1e-12) & (b1 + b2 <= 1 + 1e-12), axis=-1)
        interior[members] = covered.all(axis=-1)
    return points.reshape(-1, 3), interior.ravel()


def test_closed_rooms_have_no_holes_even_at_edges():
    rng = np.random.default_rng(7)
    for _ in range(3):
        scene = generate_scene(rng, CLOSED)
        renderer = SceneRenderer(scene)
        poses = upright_cameras(scene, rng, 3)
        pid, _ = renderer.render(poses, MP3D_K)
        assert np.all(pid >= 0)
        # Aim rays exactly at points along every triangle edge and at every vertex, where float32 ray
        # tests tie or leak: none may miss and every hit must be a front face; where the aimed point
        # is inside its surface, nothing beyond it may be hit (no leak through a crack).
        targets, interior = edge_points(scene)
        assert interior.mean() > 0.1
        for i in range(len(poses)):
            X_cam = (targets - poses.t[i]) @ poses.R[i]
            front = X_cam[:, 2] > 0.05
            px = (X_cam[front] @ MP3D_K.T)[:, :2] / X_cam[front, 2:]
            ids, depth, _ = renderer.cast_pixels(poses[i], MP3D_K, px)
            assert np.all(ids >= 0)
            _, d_cam = scene.planes_in_camera(poses[i])
            assert np.all(d_cam[ids] > 0)
            inside = interior[front]
            assert np.all(depth[inside] <= X_cam[front, 2][inside] * (1 + 1e-6))


def test_intrinsics_scaling_and_pixel_centres():
    K = MP3D_K
    Ks = scale_intrinsics(K, (160, 120))
    np.testing.assert_allclose(Ks, [[517.97 / 4, 0, 320.5 / 4 - 0.5], [0, 517.97 / 4, 240.5 / 4 - 0.5], [0, 0, 1]])
    np.testing.assert_array_equal(scale_intrinsics(K, MP3D_IMAGE_SIZE), K)
    # The centre of a 640 x 480 image (319.5, 239.5) maps onto the centre of the small image.
    centred = K.copy()
    centred[:2, 2] = [319.5, 239.5]
    np.testing.assert_allclose(scale_intrinsics(centred, (160, 120))[:2, 2], [79.5, 59.5])
    for size in [(160, 120), (200, 100), (640, 480)]:
        px = pixel_centres(size)
        W, H = size
        assert px.shape == (H, W, 2)
        hom = np.concatenate([px, np.ones((H, W, 1))], axis=-1) @ (scale_intrinsics(K, size) @ np.linalg.inv(K)).T
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        np.testing.assert_allclose(hom, np.stack([u, v, np.ones_like(u)], -1), atol=1e-9)


def test_a_plane_point_lands_in_the_expected_pixel():
    scene = box_room(5.0, 4.0, 2.8)
    pose = world_from_camera([0.0, 0.0, 1.4], 0.0, 0.0)        # looking along +x at the wall x = 2.5
    size = (160, 120)
    j, i = 37, 31                                                # a low-resolution pixel (x, y)
    u, v = (j + 0.5) * 4 - 0.5, (i + 0.5) * 4 - 0.5              # its centre in the 640 x 480 image
    ray_cam = np.linalg.inv(MP3D_K) @ np.r_[u, v, 1.0]
    ray = pose.R @ ray_cam
    X = pose.t + (2.5 - pose.t[0]) / ray[0] * ray                # where it meets the wall x = 2.5
    X_cam = pose.R.T @ (X - pose.t)
    np.testing.assert_allclose((scale_intrinsics(MP3D_K, size) @ X_cam)[:2] / X_cam[2], [j, i], atol=1e-9)
    pid, depth = SceneRenderer(scene).render(pose, MP3D_K, size)
    wall = int(np.flatnonzero(np.all(np.isclose(np.c_[scene.plane_normals, scene.plane_offsets], [-1, 0, 0, -2.5]), 1))[0])
    assert pid[i, j] == wall
    assert depth[i, j] == pytest.approx(X_cam[2], rel=1e-12)


def test_typical_views_see_a_realistic_number_of_planes():
    rng = np.random.default_rng(2024)
    visible = []
    for _ in range(15):
        scene = generate_scene(rng)
        pid, _ = SceneRenderer(scene).render(upright_cameras(scene, rng, 4), MP3D_K)
        for view in pid:
            counts = np.bincount(view[view >= 0], minlength=scene.num_planes)
            visible.append(int((counts >= 0.005 * view.size).sum()))
    assert 4 <= np.median(visible) <= 12
    assert np.percentile(visible, 90) <= 16


def test_bad_inputs():
    scene = box_room()
    renderer = SceneRenderer(scene)
    pose = world_from_camera([0.0, 0.0, 1.4], 0.0)
    with pytest.raises(ValueError, match="scene"):
        SceneRenderer("room")
    for threads in (0, -1, 1.0, True):
        with pytest.raises(ValueError, match="threads"):
            SceneRenderer(scene, threads=threads)
    with pytest.raises(ValueError, match="world_from_cam"):
        renderer.render(np.eye(4), MP3D_K)
    for K in (np.eye(3)[:2], np.diag([-500.0, 500.0, 1.0]), np.full((3, 3), np.nan), np.eye(3) * 2):
        with pytest.raises(ValueError, match="K"):
            renderer.render(pose, K)
    for size in ((0, 120), (160.0, 120), (True, 120), (160,), "160x120"):
        with pytest.raises(ValueError, match="size"):
            renderer.render(pose, MP3D_K, size)
    with pytest.raises(ValueError, match="world_from_cam"):
        renderer.render_rgb(Pose.identity((2,)), MP3D_K)
    with pytest.raises(ValueError, match="pixels"):
        renderer.cast_pixels(pose, MP3D_K, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="pixels"):
        renderer.cast_pixels(Pose.identity((2,)), MP3D_K, np.zeros((3, 5, 2)))
    with pytest.raises(ValueError, match="plane_id"):
        renderer.colours(np.zeros((2, 3)), np.array([0, -1]))
    with pytest.raises(ValueError, match="plane_id"):
        renderer.colours(np.zeros((2, 3)), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="k_size"):
        scale_intrinsics(MP3D_K, (160, 120), k_size=(0, 480))


def test_thread_count_does_not_change_the_hits():
    scene = generate_scene(np.random.default_rng(4), RoomConfig())
    poses = upright_cameras(scene, np.random.default_rng(5), 6)
    renders = [SceneRenderer(scene, threads=k).render(poses, MP3D_K, (64, 48)) for k in (1, 2, 3)]
    renders.append(SceneRenderer(scene).render(poses, MP3D_K, (64, 48)))
    for pid, depth in renders[1:]:
        assert pid.tobytes() == renders[0][0].tobytes() and depth.tobytes() == renders[0][1].tobytes()
