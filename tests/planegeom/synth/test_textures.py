"""Tests of planegeom.textures and the RGB renderer: procedural, seeded, view-independent appearance."""

import numpy as np
import pytest

from planegeom import MP3D_K, Pose
from planegeom.synth import RoomConfig, generate_scene
from planegeom.synth.textures import (
    AMBIENT,
    PATTERNS,
    SKY,
    SKY_DIRECTION,
    TEXELS_PER_METRE,
    TILE_TEXELS,
    Texture,
    lambert_shading,
    make_texture,
    plane_axes,
    surface_coordinates,
)
from tests.image_pairs import world_from_camera
from tests.planegeom.synth.test_scene import box_room
from tests.strategies import unit_vectors

PERIOD_M = TILE_TEXELS / TEXELS_PER_METRE


def test_textures_are_deterministic_and_seeded():
    for pattern in range(len(PATTERNS)):
        a, b = make_texture(pattern, 11, 0.8), make_texture(pattern, 11, 0.8)
        assert a.tile.shape == (TILE_TEXELS, TILE_TEXELS, 3) and a.tile.dtype == np.uint8
        assert a.tile.tobytes() == b.tile.tobytes()
        assert not np.array_equal(a.tile, make_texture(pattern, 12, 0.8).tile)


def test_richness_mixes_plain_paint_and_pattern():
    for pattern in range(len(PATTERNS)):
        plain = make_texture(pattern, 5, 0.0)
        assert plain.tile.shape == (1, 1, 3)
        uv = np.random.default_rng(0).uniform(-10, 10, (50, 2))
        np.testing.assert_array_equal(plain.sample(uv), np.broadcast_to(plain.tile[0, 0] / 255.0, (50, 3)))
        # Contrast grows with richness; a faint texture keeps the paint's mean colour.
        spread = [make_texture(pattern, 5, r).tile.astype(float).std(axis=(0, 1)).sum() for r in (0.1, 0.4, 1.0)]
        assert spread[0] < spread[1] < spread[2]
        faint = make_texture(pattern, 5, 0.02).tile.reshape(-1, 3).astype(float)
        assert np.median(np.abs(faint - plain.tile[0, 0]), axis=0).max() <= 2


def test_textures_tile_seamlessly():
    rng = np.random.default_rng(1)
    for pattern in range(len(PATTERNS)):
        tex = make_texture(pattern, 3, 1.0)
        uv = rng.uniform(-20, 20, (500, 2))
        shift = np.array([PERIOD_M, -2 * PERIOD_M])
        assert np.abs(tex.sample(uv) - tex.sample(uv + shift)).max() <= 1 / 255 + 1e-12
        # Across the wrap-around the tile changes no more than between any two neighbouring columns
        # (rows) inside it: no seam (the patterns' own edges, e.g. grout, occur inside too).
        tile = tex.tile.astype(float)
        for t in (tile, np.swapaxes(tile, 0, 1)):
            inside = np.abs(np.diff(t, axis=1)).mean(axis=(0, 2))
            assert np.abs(t[:, 0] - t[:, -1]).mean() <= 1.5 * inside.max() + 1.0


def test_sampling_is_bilinear_between_texel_centres():
    tile = np.zeros((4, 4, 3), dtype=np.uint8)
    tile[1, 2] = 200
    tex = Texture(tile, texels_per_metre=1.0)
    # Texel (row 1, column 2) is centred at (u, v) = (2.5, 1.5); halfway to its neighbour gives half.
    np.testing.assert_allclose(tex.sample([[2.5, 1.5], [3.0, 1.5], [2.5, 2.0], [6.5, 5.5]])[:, 0],
                               [200 / 255, 100 / 255, 100 / 255, 200 / 255], atol=1 / 255)


def test_plane_axes_are_right_handed_with_up_on_walls():
    rng = np.random.default_rng(2)
    n = unit_vectors(rng, (200,))
    e1, e2 = plane_axes(n)
    np.testing.assert_allclose(np.einsum("ni,ni->n", e1, e2), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(e1, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.cross(e1, e2), n, atol=1e-12)
    wall = np.array([[np.cos(0.3), np.sin(0.3), 0.0]])
    np.testing.assert_allclose(plane_axes(wall)[1], [[0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(np.concatenate(plane_axes(np.array([[0.0, 0, 1]]))), [[1, 0, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(np.concatenate(plane_axes(np.array([[0.0, 0, -1]]))), [[1, 0, 0], [0, -1, 0]], atol=1e-12)
    # On a wall, v is the height; coplanar planes share the coordinates.
    X = np.array([[1.0, 2.0, 1.7], [3.0, 2.0, 0.4]])
    uv = surface_coordinates(X, np.tile([0.0, -1.0, 0.0], (2, 1)))
    np.testing.assert_allclose(uv[:, 1], X[:, 2])
    np.testing.assert_allclose(uv[1, 0] - uv[0, 0], 2.0)  # e1 = up x n = (1, 0, 0), to the right seen from -y


def test_lambert_shading():
    light = np.array([0.0, 0.0, 2.5])
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    shade = lambert_shading(X, n, light)
    sky = AMBIENT + SKY * 0.5 * (1 + n @ SKY_DIRECTION)   # all but the point light's term
    assert shade[0] - sky[0] > shade[1] - sky[1] > 0     # facing the light beats grazing and farther
    assert shade[2] == pytest.approx(sky[2])             # facing away from the point light
    assert shade[3] == pytest.approx(sky[3])             # the point light in the plane
    # Perpendicular walls get different sky light, so their common edge shows.
    walls = lambert_shading(np.zeros((4, 3)), np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]), light)
    assert np.min(np.abs(np.subtract.outer(walls, walls))[~np.eye(4, dtype=bool)]) >= 0.02
    with pytest.raises(ValueError, match="light"):
        lambert_shading(X, n, light[:2])
    with pytest.raises(ValueError, match="normals"):
        lambert_shading(X, X, light)


def test_make_texture_validation():
    with pytest.raises(ValueError, match="pattern"):
        make_texture(len(PATTERNS), 0, 0.5)
    with pytest.raises(ValueError, match="pattern"):
        make_texture(True, 0, 0.5)
    with pytest.raises(ValueError, match="seed"):
        make_texture(0, -1, 0.5)
    with pytest.raises(ValueError, match="richness"):
        make_texture(0, 0, 1.5)
    with pytest.raises(ValueError, match="uv"):
        make_texture(0, 0, 0.5).sample(np.zeros((3, 3)))


# The RGB renderer --------------------------------------------------------------------------------

render = pytest.importorskip("planegeom.synth.render")
open3d = pytest.importorskip("open3d")
cv2 = pytest.importorskip("cv2")

RICH = RoomConfig(textured_share=1.0, richness_range=(1.0, 1.0), furniture_count_range=(2, 4))
PLAIN = RoomConfig(textured_share=0.0, furniture_count_range=(2, 4))


def views_into_the_room(scene, rng):
    """Two overlapping upright views: one looking towards the room centre, one 0.3 m aside, turned 10 degrees."""
    lo, hi = scene.footprint.min(axis=0), scene.footprint.max(axis=0)
    while True:
        p = np.r_[rng.uniform(lo, hi), rng.uniform(1.3, 1.6)]
        yaw = np.degrees(np.arctan2(-p[1], -p[0])) + rng.uniform(-30, 30)
        q = p + 0.3 * np.r_[np.sin(np.radians(yaw)), -np.cos(np.radians(yaw)), 0.0]
        if scene.free_space(np.stack([p, q]), 0.6).all():
            return world_from_camera(p, yaw), world_from_camera(q, yaw + 10.0)


def test_render_rgb_is_deterministic_and_paints_colours_of_the_hit_points():
    scene = generate_scene(np.random.default_rng(3), RICH)
    pose = views_into_the_room(scene, np.random.default_rng(0))[0]
    renderer = render.SceneRenderer(scene)
    a = renderer.render_rgb(pose, MP3D_K)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert a.tobytes() == render.SceneRenderer(scene).render_rgb(pose, MP3D_K).tobytes()
    small = renderer.render_rgb(pose, MP3D_K, size=(320, 240))
    assert small.shape == (240, 320, 3)
    ids, _, points = renderer.cast_pixels(pose, MP3D_K, render.pixel_centres((320, 240)).reshape(-1, 2))
    hit = ids >= 0
    np.testing.assert_array_equal(small.reshape(-1, 3)[hit], renderer.colours(points[hit], ids[hit]))
    assert np.all(small.reshape(-1, 3)[~hit] == 0)
    assert len(np.unique(small.reshape(-1, 3), axis=0)) > 1000      # textured, not flat


def test_a_surface_point_has_the_same_colour_from_two_views():
    scene = generate_scene(np.random.default_rng(8), RICH)
    renderer = render.SceneRenderer(scene)
    w1, w2 = views_into_the_room(scene, np.random.default_rng(1))
    px1 = render.pixel_centres((160, 120)).reshape(-1, 2)
    ids1, _, X1 = renderer.cast_pixels(w1, MP3D_K, px1)
    hit = ids1 >= 0
    X_cam2 = (X1[hit] - w2.t) @ w2.R
    ahead = X_cam2[:, 2] > 0.1
    px2 = (X_cam2[ahead] @ MP3D_K.T)[:, :2] / X_cam2[ahead, 2:]
    ids2, _, X2 = renderer.cast_pixels(w2, MP3D_K, px2)
    seen = (ids2 == ids1[hit][ahead]) & (np.linalg.norm(X2 - X1[hit][ahead], axis=1) < 1e-6)
    assert seen.sum() > 1000                      # the views share many surface points
    c1 = renderer.colours(X1[hit][ahead][seen], ids1[hit][ahead][seen]).astype(int)
    c2 = renderer.colours(X2[seen], ids2[seen]).astype(int)
    assert np.abs(c1 - c2).max() <= 1 and np.mean(c1 == c2) > 0.999


def sift_matches(w1, w2, image1, image2, renderer):
    """(keypoints in both images, correct matches): SIFT matches passing the ratio test whose keypoint
    in view 1, lifted by the true depth and moved into view 2, lands within 2 px of its match."""
    sift = cv2.SIFT_create()
    (k1, d1), (k2, d2) = (sift.detectAndCompute(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), None) for im in (image1, image2))
    if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
        return len(k1) + len(k2), 0
    pairs = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    if not pairs:
        return len(k1) + len(k2), 0
    p1 = np.array([k1[m.queryIdx].pt for m in pairs])
    p2 = np.array([k2[m.trainIdx].pt for m in pairs])
    _, _, X = renderer.cast_pixels(w1, MP3D_K, p1)
    X_cam2 = (X - w2.t) @ w2.R
    with np.errstate(invalid="ignore", divide="ignore"):
        proj = (X_cam2 @ MP3D_K.T)[:, :2] / X_cam2[:, 2:]
    return len(k1) + len(k2), int(np.sum(np.linalg.norm(proj - p2, axis=1) < 2.0))


def test_sift_finds_and_matches_rich_textures_but_not_plain_paint():
    keypoints, good = {}, {}
    for name, config in (("rich", RICH), ("plain", PLAIN)):
        scene = generate_scene(np.random.default_rng(0), config)   # the same room for both knobs
        renderer = render.SceneRenderer(scene)
        w1, w2 = views_into_the_room(scene, np.random.default_rng(0))
        keypoints[name], good[name] = sift_matches(w1, w2, renderer.render_rgb(w1, MP3D_K),
                                                   renderer.render_rgb(w2, MP3D_K), renderer)
    assert keypoints["rich"] >= 2000
    assert keypoints["plain"] <= keypoints["rich"] / 20
    assert good["rich"] >= 300
    assert good["plain"] <= 10


def test_shading_makes_plane_boundaries_visible_on_plain_paint():
    scene = box_room(5.0, 4.0, 2.8, textured_share=0.0, shared_wall_paint_probability=1.0)
    renderer = render.SceneRenderer(scene)
    pose = world_from_camera([-1.5, -1.0, 1.4], 40.0)       # looking into the corner (2.5, 2)
    image = renderer.render_rgb(pose, MP3D_K).astype(float)
    ids, _ = renderer.render(pose, MP3D_K, (640, 480))
    walls = [p for p in np.unique(ids) if scene.plane_kind[p] == 2]
    assert len(walls) == 2
    means = [image[ids == p].mean() for p in walls]
    assert abs(means[0] - means[1]) >= 3
    # Within a plain wall the brightness varies smoothly (no texture): neighbouring pixels differ little.
    wall = ids == walls[0]
    inner = wall[1:-1, 1:-1] & wall[2:, 1:-1] & wall[1:-1, 2:]
    grad = np.abs(np.diff(image.mean(axis=2), axis=0))[1:, 1:-1][inner[:, :]]
    assert np.percentile(grad, 99) <= 1.0


def test_colours_of_a_plain_room_need_no_texture_tiles():
    scene = box_room(textured_share=0.0)
    renderer = render.SceneRenderer(scene)
    renderer.render_rgb(world_from_camera([0.0, 0.0, 1.4], 10.0), MP3D_K, size=(160, 120))
    assert all(renderer.texture(p).tile.shape == (1, 1, 3) for p in range(scene.num_planes))


def test_render_rgb_rejects_batches():
    scene = box_room()
    with pytest.raises(ValueError, match="world_from_cam"):
        render.SceneRenderer(scene).render_rgb(Pose.identity((3,)), MP3D_K)
