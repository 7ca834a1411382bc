"""Tests of planegeom.scenes: procedural rooms of plane instances, free space, determinism, validation."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings

from planegeom import Pose
from planegeom.synth import FURNITURE_KINDS, PLANE_KINDS, RoomConfig, Scene, generate_scene
from planegeom.synth.textures import PATTERNS
from tests.strategies import rotations, seeds

FLOOR, CEILING, WALL, FURNITURE = (PLANE_KINDS.index(k) for k in ("floor", "ceiling", "wall", "furniture"))
BUSY = RoomConfig(l_shape_probability=0.5, furniture_count_range=(3, 6), door_count_range=(1, 3),
                  window_count_range=(1, 4))
_ARRAY_FIELDS = [f.name for f in dataclasses.fields(Scene) if f.name != "ceiling_height"]


def box_room(width=5.0, depth=4.0, height=2.8, **extra):
    """A W x D x H box room centred on the origin without furniture or openings (unless asked)."""
    config = RoomConfig(width_range_m=(width, width), depth_range_m=(depth, depth),
                        ceiling_height_range_m=(height, height), l_shape_probability=0.0, furniture_count_range=(0, 0),
                        door_count_range=(0, 0), window_count_range=(0, 0))
    return generate_scene(np.random.default_rng(0), dataclasses.replace(config, **extra))


def free_points(scene, rng, count=400, margin=0.3):
    lo, hi = scene.footprint.min(axis=0), scene.footprint.max(axis=0)
    X = np.column_stack([rng.uniform(lo, hi, (count, 2)), rng.uniform(0.0, scene.ceiling_height, count)])
    return X[scene.free_space(X, margin)]


@given(seed=seeds)
@settings(max_examples=25)
def test_scene_is_a_valid_plane_mesh(seed):
    s = generate_scene(np.random.default_rng(seed), BUSY)
    np.testing.assert_allclose(np.linalg.norm(s.plane_normals, axis=1), 1.0, atol=1e-12)
    # Every triangle lies on its plane to 1e-9 and is wound counter-clockwise about the plane normal.
    tri = s.vertices[s.triangles]
    n = s.plane_normals[s.triangle_plane]
    off = np.einsum("tki,ti->tk", tri, n) - s.plane_offsets[s.triangle_plane, None]
    assert np.abs(off).max() <= 1e-9
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ti,ti->t", cross, n) > 0)
    assert s.triangles.dtype == np.int32 and s.vertices.dtype == np.float64
    # Codes in range, every plane carries area, surfaces numbered 0.. and consistent in appearance.
    assert set(np.unique(s.plane_kind)) <= set(range(len(PLANE_KINDS)))
    assert set(np.unique(s.plane_pattern)) <= set(range(len(PATTERNS)))
    assert np.all((s.plane_richness >= 0) & (s.plane_richness <= 1))
    assert np.all(s.plane_areas() > 1e-4)
    surfaces = np.unique(s.plane_surface)
    np.testing.assert_array_equal(surfaces, np.arange(len(surfaces)))
    for k in surfaces:
        sel = s.plane_surface == k
        for arr in (s.plane_richness, s.plane_texture_seed, s.plane_pattern):
            assert len(np.unique(arr[sel])) == 1
    # Exactly one room floor and ceiling at z = 0 and z = H, plus one of each per corridor.
    floors = np.flatnonzero(s.plane_kind == FLOOR)
    np.testing.assert_allclose(s.plane_normals[floors], np.tile([0.0, 0.0, 1.0], (len(floors), 1)))
    np.testing.assert_allclose(s.plane_offsets[floors], 0.0)
    ceilings = np.flatnonzero(s.plane_kind == CEILING)
    assert len(ceilings) == len(floors)
    np.testing.assert_allclose(s.plane_offsets[ceilings], -s.ceiling_height)
    # Five faces per piece of furniture (four sides and a top).
    assert (s.plane_kind == FURNITURE).sum() == 5 * len(s.furniture_boxes)
    assert 2.4 <= s.ceiling_height <= 3.0
    assert np.all(s.vertices[:, 2] >= 0) and np.all(s.vertices[:, 2] <= s.ceiling_height + 1e-12)


@given(seed=seeds)
@settings(max_examples=20)
def test_normals_point_into_the_free_space(seed):
    # Convention: n . X - offset > 0 on the visible side. Free-space points see the floor and the
    # ceiling from above / below, every wall of a box room from inside, and no furniture face from
    # inside its box; each box centre lies behind all five of its faces.
    rng = np.random.default_rng(seed)
    s = generate_scene(rng, dataclasses.replace(BUSY, l_shape_probability=0.0))
    X = free_points(s, rng)
    assert len(X) > 20
    height = X @ s.plane_normals.T - s.plane_offsets
    # The room's own planes: floor, ceiling and the plane through each footprint edge (inward normal).
    a, b = s.footprint, np.roll(s.footprint, -1, axis=0)
    inward = np.c_[-(b - a)[:, 1], (b - a)[:, 0], np.zeros(len(a))] / np.linalg.norm(b - a, axis=1)[:, None]
    planes = np.r_[[[0, 0, 1, 0], [0, 0, -1, -s.ceiling_height]], np.c_[inward, np.einsum("ki,ki->k", inward[:, :2], a)]]
    room = np.any(np.all(np.isclose(np.c_[s.plane_normals, s.plane_offsets][:, None], planes[None]), axis=2), axis=1)
    assert room.sum() >= 6
    assert np.all(height[:, room] >= 0.3 - 1e-12)
    furniture = np.flatnonzero(s.plane_kind == FURNITURE).reshape(-1, 5)
    for faces, box, h in zip(furniture, s.furniture_boxes, s.furniture_heights):
        centre = np.r_[box.mean(axis=0), h / 2]
        assert np.all(s.plane_normals[faces] @ centre < s.plane_offsets[faces])


def test_box_room_geometry_and_areas():
    s = box_room(5.0, 4.0, 2.8)
    assert s.num_planes == 6
    np.testing.assert_allclose(s.footprint, [[-2.5, -2.0], [2.5, -2.0], [2.5, 2.0], [-2.5, 2.0]])
    areas = dict(zip(map(tuple, np.c_[s.plane_normals, s.plane_offsets].round(9)), s.plane_areas()))
    assert areas[(0.0, 0.0, 1.0, 0.0)] == pytest.approx(20.0)
    assert areas[(0.0, 0.0, -1.0, -2.8)] == pytest.approx(20.0)
    assert areas[(1.0, 0.0, 0.0, -2.5)] == pytest.approx(4.0 * 2.8)
    assert areas[(0.0, -1.0, 0.0, -2.0)] == pytest.approx(5.0 * 2.8)
    assert s.plane_areas().sum() == pytest.approx(2 * 20.0 + 2 * (5 + 4) * 2.8)


def test_l_shaped_room_footprint_and_notch():
    s = generate_scene(np.random.default_rng(3), RoomConfig(l_shape_probability=1.0, furniture_count_range=(0, 0)))
    fp = s.footprint
    assert fp.shape == (6, 2)
    x, y = fp[:, 0], fp[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # counter-clockwise
    # The notch is the corner of the bounding box that no footprint vertex reaches.
    corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * np.abs(fp).max(axis=0)
    missing = [c for c in corners if not np.any(np.all(np.isclose(fp, c), axis=1))]
    assert len(missing) == 1
    inside_notch = np.r_[missing[0] * 0.98, 1.4]
    assert not s.free_space(inside_notch[None], 0.0)[0]
    assert s.free_space(np.array([[0.0, 0.0, 1.4]]) - np.r_[missing[0] * 0.5, 0.0], 0.3)[0]
    box = generate_scene(np.random.default_rng(3), RoomConfig(l_shape_probability=0.0))
    assert box.footprint.shape == (4, 2)


def test_free_space_known_points():
    s = box_room(5.0, 4.0, 2.8)
    points = np.array([
        [0.0, 0.0, 1.4],    # centre
        [2.4, 0.0, 1.4],    # 0.1 m from the +x wall
        [0.0, -1.75, 1.4],  # 0.25 m from the -y wall
        [0.0, 0.0, 0.2],    # 0.2 m above the floor
        [0.0, 0.0, 2.55],   # 0.25 m below the ceiling
        [3.0, 0.0, 1.4],    # outside the room
        [2.0, 1.5, 1.0],    # inside, 0.5 m from two walls
    ])
    np.testing.assert_array_equal(s.free_space(points), [True, False, False, False, False, False, True])
    np.testing.assert_array_equal(s.free_space(points, margin=0.05), [True, True, True, True, True, False, True])
    np.testing.assert_array_equal(s.free_space(points, margin=0.0)[5], False)
    assert s.free_space(points.reshape(7, 1, 3)).shape == (7, 1)


def test_free_space_around_furniture():
    s = generate_scene(np.random.default_rng(11), RoomConfig(furniture_count_range=(4, 4)))
    assert len(s.furniture_boxes) >= 2
    for box, h in zip(s.furniture_boxes, s.furniture_heights):
        centre = box.mean(axis=0)
        assert not s.free_space(np.r_[centre, h / 2][None], 0.0)[0]           # inside the box
        assert not s.free_space(np.r_[centre, h + 0.29][None], 0.3)[0]        # 0.29 m above its top
        for corner in box:
            out = (corner - centre) / np.linalg.norm(corner - centre)
            # 0.29 m diagonally off a corner is too close; 1 mm off it is in free space at margin 0,
            # so every box lies inside the room and apart from the others.
            assert not s.free_space(np.r_[corner + 0.29 * out, h / 2][None], 0.3)[0]
            assert s.free_space(np.r_[corner + 0.001 * out, min(h / 2, 1.0)][None], 0.0)[0]


@given(seed=seeds)
@settings(max_examples=15)
def test_same_seed_same_bytes(seed):
    a = generate_scene(np.random.default_rng(seed), BUSY)
    b = generate_scene(np.random.default_rng(seed), BUSY)
    c = generate_scene(np.random.default_rng(seed + 1), BUSY)
    for name in _ARRAY_FIELDS:
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
        assert getattr(a, name).dtype == getattr(b, name).dtype
    assert a.ceiling_height == b.ceiling_height
    assert a.ceiling_height != c.ceiling_height


def test_arrays_are_read_only():
    s = box_room()
    for name in _ARRAY_FIELDS:
        with pytest.raises(ValueError):
            getattr(s, name)[...] = 0


def test_openings_split_walls_into_coplanar_instances():
    cfg = RoomConfig(l_shape_probability=0.0, furniture_count_range=(0, 0), door_count_range=(2, 2),
                     window_count_range=(3, 3), corridor_probability=1.0)
    s = generate_scene(np.random.default_rng(5), cfg)
    # The pieces of a wall: instances whose vertices all lie on that footprint edge.
    pieces_per_wall = []
    for a, b in zip(s.footprint, np.roll(s.footprint, -1, axis=0)):
        e = (b - a) / np.linalg.norm(b - a)
        pieces = []
        for p in np.flatnonzero(s.plane_kind == WALL):
            xy = s.vertices[np.unique(s.triangles[s.triangle_plane == p])][:, :2] - a
            along, across = xy @ e, xy @ np.array([-e[1], e[0]])
            if np.all(np.abs(across) < 1e-9) and np.all((along > -1e-9) & (along < np.linalg.norm(b - a) + 1e-9)):
                pieces.append(p)
        pieces_per_wall.append(pieces)
        # Coplanar, distinct instances with the wall's paint.
        np.testing.assert_allclose(s.plane_normals[pieces], np.tile(np.r_[-e[1], e[0], 0.0], (len(pieces), 1)))
        assert len(np.unique(s.plane_offsets[pieces].round(9))) == 1
        assert len(np.unique(s.plane_surface[pieces])) == 1
    # 2 doors + 3 windows cut the four walls into 4 + 5 instances.
    assert sum(map(len, pieces_per_wall)) == 9
    # Each corridor adds a floor instance coplanar with the room floor.
    assert (s.plane_kind == FLOOR).sum() == 3


def test_textured_share_controls_richness():
    plain = generate_scene(np.random.default_rng(2), RoomConfig(textured_share=0.0))
    rich = generate_scene(np.random.default_rng(2), RoomConfig(textured_share=1.0, richness_range=(0.7, 0.9)))
    assert np.all(plain.plane_richness == 0)
    # Ceilings are textured with half the share; everything else is textured at share 1.
    not_ceiling = rich.plane_kind != CEILING
    assert np.all((rich.plane_richness[not_ceiling] >= 0.7) & (rich.plane_richness[not_ceiling] <= 0.9))
    # The richness knob does not change the geometry (the same draws happen either way).
    np.testing.assert_array_equal(plain.vertices, rich.vertices)


def test_furniture_counts_and_kinds():
    cfg = RoomConfig(width_range_m=(7.0, 8.0), depth_range_m=(7.0, 8.0), furniture_count_range=(5, 5))
    s = generate_scene(np.random.default_rng(1), cfg)
    assert 1 <= len(s.furniture_boxes) <= 5
    assert set(s.furniture_kind) <= set(range(len(FURNITURE_KINDS)))
    assert np.all((s.furniture_heights > 0.4) & (s.furniture_heights < s.ceiling_height))
    assert len(generate_scene(np.random.default_rng(1), RoomConfig(furniture_count_range=(0, 0))).furniture_boxes) == 0


def test_planes_in_camera_follow_the_camera_convention():
    s = box_room(5.0, 4.0, 2.8)
    rng = np.random.default_rng(0)
    R = rotations(rng, (3,))
    C = np.array([[0.3, -0.2, 1.5], [-2.0, 1.5, 0.5], [1.0, 1.0, 2.5]])
    n_cam, d_cam = s.planes_in_camera(Pose(R, C))
    assert n_cam.shape == (3, 6, 3) and d_cam.shape == (3, 6)
    assert np.all(d_cam > 0)  # a camera inside a box room sees every face from the front
    # d_cam is the camera's distance to the plane; points of the plane satisfy n_cam . X_cam = d_cam.
    for b in range(3):
        for p in range(6):
            tri = s.vertices[s.triangles[s.triangle_plane == p][0]]
            X_cam = (tri - C[b]) @ R[b]
            np.testing.assert_allclose(X_cam @ n_cam[b, p], d_cam[b, p], atol=1e-12)
    with pytest.raises(ValueError, match="world_from_cam"):
        s.planes_in_camera(np.eye(4))


@pytest.mark.parametrize("field, value, match", [
    ("width_range_m", (6.0, 4.0), "width_range_m"),
    ("width_range_m", (1.0, 4.0), "width_range_m"),
    ("depth_range_m", (3.0,), "depth_range_m"),
    ("depth_range_m", (3.0, np.nan), "depth_range_m"),
    ("ceiling_height_range_m", (2.0, 2.8), "ceiling_height_range_m"),
    ("l_shape_probability", 1.5, "l_shape_probability"),
    ("l_notch_fraction_range", (0.1, 0.5), "l_notch_fraction_range"),
    ("furniture_count_range", (0, 2.5), "furniture_count_range"),
    ("furniture_count_range", (-1, 2), "furniture_count_range"),
    ("furniture_count_range", (True, 2), "furniture_count_range"),
    ("door_count_range", (0, 9), "door_count_range"),
    ("window_count_range", (3, 1), "window_count_range"),
    ("corridor_probability", -0.1, "corridor_probability"),
    ("textured_share", "half", "textured_share"),
    ("richness_range", (0.0, 0.5), "richness_range"),
    ("richness_range", (0.5, 1.5), "richness_range"),
    ("shared_wall_paint_probability", np.inf, "shared_wall_paint_probability"),
])
def test_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        RoomConfig(**{field: value})


def test_generate_scene_argument_errors():
    with pytest.raises(ValueError, match="rng"):
        generate_scene(42)
    with pytest.raises(ValueError, match="config"):
        generate_scene(np.random.default_rng(0), {"width_range_m": (3, 4)})


def test_scene_validation_errors():
    s = box_room()
    V = s.vertices.copy()
    V[0, 2] += 1e-6
    with pytest.raises(ValueError, match="off its plane"):
        dataclasses.replace(s, vertices=V)
    n = s.plane_normals.copy()
    n[0] = 0.0
    with pytest.raises(ValueError, match="plane_normals.*zero normal"):
        dataclasses.replace(s, plane_normals=n)
    T = s.triangles.copy()
    T[0, 0] = len(s.vertices)
    with pytest.raises(ValueError, match="triangles"):
        dataclasses.replace(s, triangles=T)
    with pytest.raises(ValueError, match="plane_kind"):
        dataclasses.replace(s, plane_kind=np.full(s.num_planes, 7))
    with pytest.raises(ValueError, match="plane_richness"):
        dataclasses.replace(s, plane_richness=np.full(s.num_planes, 1.5))
    with pytest.raises(ValueError, match="footprint"):
        dataclasses.replace(s, footprint=s.footprint[::-1])
    with pytest.raises(ValueError, match="triangle_plane"):
        dataclasses.replace(s, triangle_plane=np.zeros(len(s.triangles), dtype=np.int32))
    with pytest.raises(ValueError, match="margin"):
        s.free_space(np.zeros((1, 3)), margin=-0.1)
    with pytest.raises(ValueError, match="points"):
        s.free_space(np.zeros((4, 2)))


def test_scene_bounds_hold_every_vertex():
    scene = generate_scene(np.random.default_rng(3), RoomConfig(l_shape_probability=1.0))
    lo, hi = scene.bounds
    assert np.array_equal(lo, scene.vertices.min(axis=0)) and np.array_equal(hi, scene.vertices.max(axis=0))
    assert scene.bounds is scene.bounds and not scene.bounds.flags.writeable
