"""Ground truth of rendered pairs: camera-frame planes, visibility, correspondences, overlap."""

import numpy as np
import pytest

from planegeom import Pose, warp_planes
from planegeom.camera import MP3D_K
from planegeom.camera import scale_intrinsics
from planegeom.camera import pixel_rays
from planegeom.synth.views import image_overlap, pair_ground_truth, views_cannot_overlap, visible_planes
from tests.image_pairs import _BOX_NORMALS, _BOX_OFFSETS, box_room_pair, world_from_camera


class _BoxScene:
    """The exact box room of ``tests.image_pairs`` with the ``Scene.planes_in_camera`` convention
    (world normals point into the room: n · X > offset inside)."""

    def planes_in_camera(self, world_from_cam):
        return -_BOX_NORMALS @ world_from_cam.R, _BOX_NORMALS @ world_from_cam.t - _BOX_OFFSETS


_BOX_SCENE = _BoxScene()


def test_pair_ground_truth_planes_match_the_exact_depth():
    size = (160, 120)
    pair = box_room_pair(0, size=size)
    w1 = world_from_camera([-1.2, -1.0, 1.5], 40.0)
    gt = pair_ground_truth(_BOX_SCENE, w1, w1, pair.plane_id1, pair.depth1, pair.plane_id1, pair.depth1,
                           scale_intrinsics(MP3D_K, size), min_area_fraction=0.01)
    X = pixel_rays(scale_intrinsics(MP3D_K, size), size) * pair.depth1[..., None]
    for k, mask in enumerate(gt.planes1.masks):
        assert gt.planes1.offsets[k] > 0
        np.testing.assert_allclose(X[mask] @ gt.planes1.normals[k], gt.planes1.offsets[k], atol=1e-9)
    assert gt.overlap == pytest.approx(1.0)


def test_pair_ground_truth_transfers_with_the_pose():
    size = (160, 120)
    pair = box_room_pair(1, size=size)
    w1 = world_from_camera([-1.2, -1.0, 1.5], 40.0)
    w2 = world_from_camera(np.array([-1.2, -1.0, 1.5]) + [0.6, 0.4, 0.0], 20.0)
    gt = pair_ground_truth(_BOX_SCENE, w1, w2, pair.plane_id1, pair.depth1, pair.plane_id2, pair.depth2,
                           scale_intrinsics(MP3D_K, size), min_area_fraction=0.01)
    np.testing.assert_allclose(gt.pose.R, pair.gt.R, atol=1e-12)
    i, j = gt.matches.T
    n, d = warp_planes(gt.planes1.normals[i], gt.planes1.offsets[i], gt.pose.R, gt.pose.t)
    np.testing.assert_allclose(n, gt.planes2.normals[j], atol=1e-9)
    np.testing.assert_allclose(d, gt.planes2.offsets[j], atol=1e-9)
    assert np.array_equal(gt.ids1[i], gt.ids2[j]) and len(i) >= 2
    assert gt.planes1.masks.shape == (len(gt.ids1), 120, 160)
    assert 0.05 < gt.overlap < 0.95
    assert gt.rank == 3
    assert gt.overlap == image_overlap(pair.depth1, pair.depth2, gt.pose, scale_intrinsics(MP3D_K, size))
    known = pair_ground_truth(_BOX_SCENE, w1, w2, pair.plane_id1, pair.depth1, pair.plane_id2, pair.depth2,
                              scale_intrinsics(MP3D_K, size), min_area_fraction=0.01, overlap=0.25)
    assert known.overlap == 0.25 and np.array_equal(known.matches, gt.matches)   # a given overlap is kept


def test_overlap_extremes():
    pair = box_room_pair(0, size=(160, 120))
    K = scale_intrinsics(MP3D_K, (160, 120))
    assert image_overlap(pair.depth1, pair.depth1, Pose.identity(), K) == pytest.approx(1.0)
    # A camera turned around sees nothing of the first view.
    back = box_room_pair(0, size=(160, 120), yaw2_deg=180.0, baseline=(0.0, 0.0, 0.0))
    assert image_overlap(back.depth1, back.depth2, back.gt, K) < 0.01


def test_visible_planes_threshold():
    pid = np.full((10, 10), -1)
    pid[:5] = 3
    pid[5, :2] = 7
    ids, frac = visible_planes(pid, 0.05)
    assert ids.tolist() == [3] and frac.tolist() == [0.5]
    ids, _ = visible_planes(pid, 0.01)
    assert ids.tolist() == [3, 7]


def test_batched_overlap_and_shared_planes_equal_the_loop():
    from planegeom.synth.views import shared_planes

    pairs = [box_room_pair(k, size=(64, 48)) for k in range(3)]
    K = scale_intrinsics(MP3D_K, (64, 48))
    depth1, depth2 = np.stack([p.depth1 for p in pairs]), np.stack([p.depth2 for p in pairs])
    ids1, ids2 = np.stack([p.plane_id1 for p in pairs]), np.stack([p.plane_id2 for p in pairs])
    gts = Pose(np.stack([p.gt.R for p in pairs]), np.stack([p.gt.t for p in pairs]))
    batch = image_overlap(depth1, depth2, gts, K)
    loop = [image_overlap(p.depth1, p.depth2, p.gt, K) for p in pairs]
    assert batch.shape == (3,) and isinstance(loop[0], float)
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-12)
    counts = shared_planes(ids1, ids2, 0.01)
    assert counts.tolist() == [shared_planes(p.plane_id1, p.plane_id2, 0.01) for p in pairs]
    for p in pairs:   # against visible_planes, the definition
        a, _ = visible_planes(p.plane_id1, 0.01)
        b, _ = visible_planes(p.plane_id2, 0.01)
        assert shared_planes(p.plane_id1, p.plane_id2, 0.01) == len(np.intersect1d(a, b))
    assert image_overlap(depth1[:0], depth2[:0], gts[:0], K).shape == (0,)
    assert shared_planes(ids1[:0], ids2[:0], 0.01).shape == (0,)


def _random_camera_pairs(seed: int, count: int):
    """A furnished room and up to ``count`` camera pairs in its free space: uniform positions, uniform
    orientations, the second camera within 3 m of the first along each axis."""
    from scipy.spatial.transform import Rotation

    from planegeom.synth import RoomConfig, generate_scene

    rng = np.random.default_rng(seed)
    scene = generate_scene(rng, RoomConfig(l_shape_probability=0.5, furniture_count_range=(2, 8)))
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    c1 = rng.uniform(lo, hi, (count, 3))
    c2 = c1 + rng.uniform(-3.0, 3.0, (count, 3))
    free = scene.free_space(c1, margin=0.1) & scene.free_space(c2, margin=0.1)
    c1, c2, count = c1[free], c2[free], int(free.sum())
    w1 = Pose(Rotation.random(count, random_state=rng.integers(2**31)).as_matrix(), c1)
    w2 = Pose(Rotation.random(count, random_state=rng.integers(2**31)).as_matrix(), c2)
    return scene, w1, w2, np.stack([lo, hi])


@pytest.mark.parametrize("size", [(16, 12), (32, 24), (160, 120)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_views_that_cannot_overlap_have_zero_overlap(seed, size):
    from planegeom.synth.render import SceneRenderer

    scene, w1, w2, bounds = _random_camera_pairs(seed, 6000)
    K = scale_intrinsics(MP3D_K, size)
    blind = views_cannot_overlap(w1, w2, K, size, bounds)
    renderer = SceneRenderer(scene)
    _, d1 = renderer.render(w1, MP3D_K, size=size)
    _, d2 = renderer.render(w2, MP3D_K, size=size)
    overlap = image_overlap(d1, d2, w2.inverse().compose(w1), K)
    assert 0.2 < blind.mean() < 0.9 and (overlap > 0).mean() > 0.1   # both kinds occur
    assert np.all(overlap[blind] == 0)


def test_views_that_cannot_overlap_by_construction():
    K, size = scale_intrinsics(MP3D_K, (32, 24)), (32, 24)
    bounds = np.array([[-4.0, -4.0, 0.0], [4.0, 4.0, 3.0]])
    ahead = world_from_camera([0.0, 0.0, 1.5], 0.0, 0.0)
    cases = {"same camera": (ahead, ahead, False),
             "back to back, 1 m apart": (ahead, world_from_camera([-1.0, 0.0, 1.5], 180.0, 0.0), True),
             "face to face": (ahead, world_from_camera([3.0, 0.0, 1.5], 180.0, 0.0), False),
             "back to back at one point (the pyramids touch)": (ahead, world_from_camera([0.0, 0.0, 1.5], 180.0, 0.0), False),
             "side by side, looking apart": (world_from_camera([0.0, 1.0, 1.5], 90.0, 0.0),
                                             world_from_camera([0.0, -1.0, 1.5], -90.0, 0.0), True)}
    for name, (a, b, want) in cases.items():
        assert bool(views_cannot_overlap(a, b, K, size, bounds)) is want, name
        assert bool(views_cannot_overlap(b, a, K, size, bounds)) is want, name   # symmetric
    # Batched over any leading shape, each entry as on its own.
    R = np.stack([ahead.R, world_from_camera([-1.0, 0.0, 1.5], 180.0, 0.0).R] * 3).reshape(3, 2, 3, 3)
    t = np.stack([ahead.t, [-1.0, 0.0, 1.5]] * 3).reshape(3, 2, 3)
    out = views_cannot_overlap(Pose(np.broadcast_to(ahead.R, (3, 2, 3, 3)), np.broadcast_to(ahead.t, (3, 2, 3))),
                               Pose(R, t), K, size, bounds)
    assert out.shape == (3, 2) and out.tolist() == [[False, True]] * 3


@pytest.mark.parametrize("change, match", [
    ({"world_from_cam1": np.eye(4)}, "world_from_cam1: expected a Pose"),
    ({"world_from_cam2": Pose(np.stack([np.eye(3)] * 2), np.zeros((2, 3)))}, "expected one batch shape"),
    ({"K": np.eye(3) * 0}, "K: expected intrinsics"),
    ({"size": (32, 0)}, "size: expected two positive integers"),
    ({"size": 32}, r"size: expected \(width, height\)"),
    ({"bounds": np.zeros((3, 3))}, r"bounds: expected shape|bounds: expected \(2, 3\)"),
    ({"bounds": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])}, "lowest <= highest"),
    ({"bounds": np.array([[np.nan, 0.0, 0.0], [1.0, 1.0, 1.0]])}, "bounds: contains NaN"),
])
def test_views_cannot_overlap_rejects_bad_input(change, match):
    args = {"world_from_cam1": Pose.identity(), "world_from_cam2": Pose.identity(),
            "K": scale_intrinsics(MP3D_K, (32, 24)), "size": (32, 24), "bounds": np.array([[-1.0] * 3, [1.0] * 3])}
    with pytest.raises(ValueError, match=match):
        views_cannot_overlap(**{**args, **change})
