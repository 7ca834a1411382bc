"""Writing a ``PlanarScene``: a coloured triangle mesh (PLY, OBJ, GLB through Open3D) and a PNG render.

Meshes are written with Open3D's tensor mesh writer (``open3d.t.io.write_triangle_mesh``; Open3D 0.20's
legacy glTF writer produces files its own reader rejects), positions in float64 (PLY; float32 in
GLB), colours as float RGB in [0, 1] (uint8 / 255, so 8-bit colours read back exactly), vertex normals
towards the cameras. An OBJ comes with its ``.mtl`` file beside it.

The PNG is rendered with Open3D's CPU ray caster (``RaycastingScene``, Embree) rather than its
``OffscreenRenderer``, which needs a GPU context (Vulkan / EGL) that headless machines often lack, and
rather than matplotlib, whose 3D polygons are depth-sorted per polygon (painter's algorithm) and so
draw crossing planes wrongly: every pixel of the PNG is the first triangle its ray meets, coloured by
its interpolated vertex colour and shaded by the angle to the ray; the frustums are drawn on top as
lines. The virtual camera looks along the mean optical axis of the two cameras from behind and above
them, framing the scene's points.

Every file is written atomically: into a temporary directory beside the target, then renamed.
Open3D is imported here only, on first use.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import validate
from ..optional import import_optional
from ..files import atomic_write, atomic_write_path
from .mesh import FRUSTUM_COLOURS, FRUSTUM_DEPTH_M, SceneMesh, scene_mesh
from .scene import PlanarScene

__all__ = ["SaveSummary", "save_scene", "render_scene", "write_mesh", "MESH_FORMATS"]

MESH_FORMATS = (".ply", ".obj", ".glb")
#: PNG size and vertical field of view of the render: 960 x 720, 60°.
RENDER_SIZE = (960, 720)
RENDER_FOV_DEG = 60.0


@dataclass(frozen=True)
class SaveSummary:
    """What ``save_scene`` wrote: path; planes, the scene's plane count; meshed / splatted / empty, the
    planes drawn from a mask, from 3D points only, or not at all (no mask and no points); vertices and
    triangles of the mesh (of the rendered mesh for a PNG)."""

    path: str
    planes: int
    meshed: tuple[int, ...]
    splatted: tuple[int, ...]
    empty: tuple[int, ...]
    vertices: int
    triangles: int


def _open3d():
    return import_optional("open3d", "render", "writing scenes")


def save_scene(scene: PlanarScene, path, *, colour: str = "auto", cell: int | None = None, cameras: bool = True,
               size=RENDER_SIZE) -> SaveSummary:
    """Write ``scene`` to ``path``: ``.ply`` / ``.obj`` / ``.glb`` the mesh of ``scene_mesh`` (colour, cell,
    cameras as there), ``.png`` the render of ``render_scene`` at ``size`` = (W, H). Atomic."""
    if not isinstance(scene, PlanarScene):
        raise ValueError(f"scene: expected a PlanarScene, got {type(scene).__name__}")
    target = Path(os.fspath(path))
    ext = target.suffix.lower()
    if ext not in MESH_FORMATS + (".png",):
        raise ValueError(f"path: unknown extension {target.suffix!r} (expected one of {', '.join(MESH_FORMATS + ('.png',))})")
    mesh = scene_mesh(scene, colour=colour, cell=cell, cameras=cameras and ext != ".png")
    if ext == ".png":
        import cv2

        image = render_mesh(mesh, scene, size=size, cameras=cameras)
        ok, buf = cv2.imencode(".png", image[..., ::-1])
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
            raise RuntimeError("PNG encoding failed")
        with atomic_write(target, name="path") as f:
            f.write(buf.tobytes())
    else:
        atomic_write_path(target, lambda tmp: write_mesh(mesh, tmp), name="path")
    return SaveSummary(str(target), len(scene), mesh.meshed, mesh.splatted, mesh.empty, len(mesh.vertices),
                       len(mesh.triangles))


def write_mesh(mesh: SceneMesh, path) -> None:
    """Write a ``SceneMesh`` with Open3D (format from the extension of ``path``; not atomic by itself)."""
    o3d = _open3d()
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float64))
    m.vertex.colors = o3d.core.Tensor(np.ascontiguousarray(mesh.colours / 255.0, dtype=np.float32))
    m.vertex.normals = o3d.core.Tensor(np.ascontiguousarray(mesh.normals, dtype=np.float32))
    m.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, dtype=np.int32))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Warning):
        ok = o3d.t.io.write_triangle_mesh(os.fspath(path), m)
    if not ok:
        raise ValueError(f"path: Open3D could not write {os.fspath(path)!r}")


def render_scene(scene: PlanarScene, *, size=RENDER_SIZE, colour: str = "auto", cell: int | None = None,
                 cameras: bool = True) -> np.ndarray:
    """(H, W, 3) uint8 RGB render of ``scene`` at ``size`` = (W, H) (module docstring); white background."""
    if not isinstance(scene, PlanarScene):
        raise ValueError(f"scene: expected a PlanarScene, got {type(scene).__name__}")
    return render_mesh(scene_mesh(scene, colour=colour, cell=cell, cameras=False), scene, size=size, cameras=cameras)


def render_mesh(mesh: SceneMesh, scene: PlanarScene, *, size=RENDER_SIZE, cameras: bool = True) -> np.ndarray:
    """The render of a scene's plane mesh (without frustum boxes), with the frustums of ``scene`` as lines."""
    import cv2

    o3d = _open3d()
    W, H = validate.image_size(size)
    eye, R = _viewpoint(mesh, scene)
    f = 0.5 * H / np.tan(np.radians(RENDER_FOV_DEG) / 2)
    Kv = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    image = np.full((H, W, 3), 255, np.uint8)
    planes = mesh.triangle_plane >= 0
    if planes.any():
        used, tris = np.unique(mesh.triangles[planes], return_inverse=True)
        tris = tris.reshape(-1, 3)
        caster = o3d.t.geometry.RaycastingScene()
        caster.add_triangles(o3d.core.Tensor(mesh.vertices[used].astype(np.float32)),
                             o3d.core.Tensor(tris.astype(np.uint32)))
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        # einsum: BLAS's (N, 3) x (3, 3) product is several times slower at this N
        dirs = np.einsum("ij,nj->ni", R @ np.linalg.inv(Kv), np.stack([u.ravel(), v.ravel(), np.ones(W * H)], 1))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        rays = np.concatenate([np.tile(eye, (len(dirs), 1)), dirs], axis=1).astype(np.float32)
        out = caster.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        prim = out["primitive_ids"].numpy().astype(np.int64)
        hit = prim != np.iinfo(np.uint32).max
        if hit.any():
            bary = out["primitive_uvs"].numpy()[hit].astype(np.float64)
            corner = tris[prim[hit]]
            cols = mesh.colours[used].astype(np.float64)
            rgb = ((1 - bary[:, :1] - bary[:, 1:]) * cols[corner[:, 0]] + bary[:, :1] * cols[corner[:, 1]]
                   + bary[:, 1:] * cols[corner[:, 2]])
            nrm = out["primitive_normals"].numpy()[hit].astype(np.float64)
            shade = 0.45 + 0.55 * np.abs(np.einsum("ki,ki->k", nrm, dirs[hit]))
            flat = image.reshape(-1, 3)
            flat[hit] = np.clip(rgb * shade[:, None] + 0.5, 0, 255).astype(np.uint8)
    if cameras:
        for view, rgb in zip((1, 2), FRUSTUM_COLOURS):
            _draw_frustum(image, scene, view, eye, R, Kv, rgb, cv2)
    return image


def _viewpoint(mesh: SceneMesh, scene: PlanarScene) -> tuple[np.ndarray, np.ndarray]:
    """Eye (3,) and world_from_view rotation (3, 3) (OpenCV axes) of the render's virtual camera."""
    cams = scene.cameras
    centres = np.stack([c.t for c in cams])
    forward = sum(c.R[:, 2] for c in cams)
    if np.linalg.norm(forward) < 1e-6:         # cameras facing each other: look along camera 2
        forward = cams[1].R[:, 2]
    forward /= np.linalg.norm(forward)
    down = cams[1].R[:, 1]
    down = down - (down @ forward) * forward
    down = down / np.linalg.norm(down) if np.linalg.norm(down) > 1e-6 else np.array([0.0, 1.0, 0.0])
    on_planes = np.unique(mesh.triangles[mesh.triangle_plane >= 0])
    pts = np.concatenate([mesh.vertices[on_planes], centres])
    target = np.median(pts, axis=0)
    radius = max(float(np.percentile(np.linalg.norm(pts - target, axis=1), 90)), 0.5)
    eye = target - forward * (1.1 * radius / np.tan(np.radians(RENDER_FOV_DEG) / 2)) - down * (0.5 * radius)
    z = target - eye
    z /= np.linalg.norm(z)
    y = down - (down @ z) * z
    y /= np.linalg.norm(y)
    return eye, np.stack([np.cross(y, z), y, z], axis=1)


def _draw_frustum(image, scene: PlanarScene, view: int, eye, R, Kv, rgb, cv2) -> None:
    W, H = scene.image_size
    corners = FRUSTUM_DEPTH_M * (np.array([[-0.5, -0.5, 1.0], [W - 0.5, -0.5, 1.0], [W - 0.5, H - 0.5, 1.0],
                                           [-0.5, H - 0.5, 1.0]]) @ np.linalg.inv(scene.K).T)
    cam = scene.cameras[view - 1]
    pts = np.concatenate([cam.t[None], cam.apply(corners)])
    local = (pts - eye) @ R
    if np.any(local[:, 2] <= 1e-6):
        return                                     # behind the virtual camera: not drawn
    px = local @ Kv.T
    px = np.round(px[:, :2] / px[:, 2:] * 16).astype(np.int64)   # 4 bits of sub-pixel precision
    colour = tuple(int(c) for c in rgb)
    for i in range(1, 5):
        for a, b in ((0, i), (i, i % 4 + 1)):
            cv2.line(image, tuple(px[a]), tuple(px[b]), colour, 2, cv2.LINE_AA, shift=4)
