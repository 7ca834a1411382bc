"""Export of a reconstructed room: meshes Open3D reads back with one colour per plane, a PNG, atomic
and deterministic writes."""

import numpy as np
import pytest

from planegeom import PlaneSet
from planegeom.reconstruct import FRUSTUM_COLOURS, ground_truth_scene, plane_colours, reconstruct, scene_mesh

from .room import points_on, room_pair

o3d = pytest.importorskip("open3d")
cv2 = pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def scene():
    room = room_pair()
    return ground_truth_scene(room.planes1, room.planes2, room.matches, room.pose, room.K)


def _read(path):
    mesh = o3d.io.read_triangle_mesh(str(path))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles), np.round(np.asarray(mesh.vertex_colors) * 255).astype(int)


@pytest.mark.parametrize("ext", ["ply", "glb", "obj"])
def test_mesh_reads_back_with_one_colour_per_plane(scene, tmp_path, ext):
    path = tmp_path / f"room.{ext}"
    summary = scene.save(path, colour="plane")
    assert summary.meshed == tuple(range(len(scene))) and summary.empty == ()
    V, T, C = _read(path)
    assert len(V) == summary.vertices and len(T) == summary.triangles
    colours = {tuple(c) for c in C} - set(FRUSTUM_COLOURS)
    assert colours == {tuple(c) for c in plane_colours(len(scene)).tolist()}
    # every plane-coloured vertex lies on its plane (the palette index is the plane index)
    palette = {tuple(c): k for k, c in enumerate(plane_colours(len(scene)).tolist())}
    for colour, k in palette.items():
        on = np.all(C == colour, axis=1)
        assert np.allclose(V[on] @ scene.normals[k], scene.offsets[k], atol=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"room.{ext}"] + (["room.mtl"] if ext == "obj" else []))


def test_mesh_without_cameras_has_no_frustum_and_cells_cover_the_masks(scene):
    mesh = scene_mesh(scene, colour="plane", cameras=False, cell=1)
    assert (mesh.triangle_plane >= 0).all()
    pixels = sum(int(p.masks[s].sum()) for k in range(len(scene)) for s, p in zip(scene.sources[k], (scene.planes1, scene.planes2)) if s >= 0)
    assert len(mesh.triangles) == 2 * pixels         # one quad per mask pixel at cell = 1
    coarse = scene_mesh(scene, colour="plane", cameras=False, cell=4)
    assert len(coarse.triangles) < len(mesh.triangles) / 8
    # triangles face the cameras: their normals point against the planes' normals (camera side)
    V, T = mesh.vertices, mesh.triangles
    face = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    assert np.all(np.einsum("ki,ki->k", face, scene.normals[mesh.triangle_plane]) < 0)


def test_png_render(scene, tmp_path):
    path = tmp_path / "room.png"
    scene.save(path, size=(320, 240))
    image = cv2.imread(str(path))
    assert image.shape == (240, 320, 3)
    assert 0.05 < np.mean(np.any(image != 255, axis=2)) < 0.99      # the planes fill part of the view


def test_writes_are_deterministic_and_atomic(scene, tmp_path):
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    scene.save(a)
    scene.save(b)
    assert a.read_bytes() == b.read_bytes()
    scene.save(a, colour="plane")           # replaces in place, no temporary left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.glb", "b.glb"]
    p1, p2 = tmp_path / "a.png", tmp_path / "b.png"
    scene.save(p1, size=(160, 120))
    scene.save(p2, size=(160, 120))
    assert p1.read_bytes() == p2.read_bytes()


def test_image_colours_and_splats(tmp_path):
    room = room_pair()
    images = (np.full((480, 640, 3), (200, 10, 10), np.uint8), np.full((480, 640, 3), (10, 10, 200), np.uint8))
    scene = reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K, images=images)
    mesh = scene_mesh(scene, cameras=False)                       # auto: image colours
    assert {tuple(c) for c in mesh.colours.tolist()} == {(200, 10, 10), (10, 10, 200)}
    bare1 = PlaneSet(room.planes1.normals, room.planes1.offsets)
    pts = points_on(room.planes1, 2)
    scene = reconstruct(bare1, room.planes2, room.matches, room.pose, room.K, points=(pts, None))
    summary = scene.save(tmp_path / "s.ply", colour="plane")
    lone1 = tuple(int(k) for k in np.flatnonzero(scene.sources[:, 1] < 0))
    assert summary.splatted == lone1 and summary.empty == ()
    with_images = reconstruct(bare1, room.planes2, room.matches, room.pose, room.K, points=(pts, None), images=images)
    mesh = scene_mesh(with_images, cameras=False)
    splat = np.isin(mesh.triangle_plane, lone1)
    assert {tuple(c) for c in mesh.colours[np.unique(mesh.triangles[splat])].tolist()} == {(200, 10, 10)}
    with pytest.raises(ValueError, match="colour"):
        scene_mesh(reconstruct(room.planes1, room.planes2, room.matches, room.pose, room.K, images=(images[0], None)),
                   colour="image")


def test_bad_paths(scene, tmp_path):
    with pytest.raises(ValueError, match="extension"):
        scene.save(tmp_path / "room.stl")
    with pytest.raises(ValueError, match="does not exist"):
        scene.save(tmp_path / "missing" / "room.ply")
    with pytest.raises(ValueError, match="colour"):
        scene.save(tmp_path / "room.ply", colour="rainbow")
