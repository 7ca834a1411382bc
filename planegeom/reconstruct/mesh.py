"""The triangle mesh of a ``PlanarScene`` (numpy arrays; ``export`` writes it with Open3D).

Each plane is meshed from its masks: the mask is cut into cells of ``cell`` x ``cell`` pixels, the
cells it covers at least half of are kept, and each kept cell becomes a quad (two triangles) whose
corners (pixel edges) are lifted onto the plane through K. Cells of one mask share their corners, so
the mesh of a plane covers its mask exactly at cell = 1 and follows its boundary. Triangles face the
camera that saw them (counter-clockwise seen from it). A plane without a mask but with 3D points is
drawn as one square splat per point (the point-cloud fallback); a plane with neither has no geometry.
Cameras are drawn as frustums: the 8 edges of a pyramid from the centre to the image corners at
``frustum_depth_m``, each a thin closed box. The mesh is in the scene frame (camera 2's).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from .. import validate
from .lift import _lift, cell_corners, mask_cells, mask_intrinsics
from .scene import PlanarScene, sample_image

__all__ = ["SceneMesh", "scene_mesh", "plane_colours", "FRUSTUM_COLOURS", "default_cell"]

#: RGB of camera 1's and camera 2's frustums (never a plane colour of ``plane_colours``).
FRUSTUM_COLOURS = ((230, 25, 75), (0, 130, 200))
#: Frustum depth 0.3 m and edge width 1.5 cm: camera-sized markers in metre-scale rooms.
FRUSTUM_DEPTH_M = 0.3
FRUSTUM_EDGE_M = 0.015
#: Side of a point splat, 3 cm: about the spacing of depth points of a 640 x 480 sensor at 5 m.
SPLAT_M = 0.03


@dataclass(frozen=True, eq=False)
class SceneMesh:
    """vertices (V, 3) metres, triangles (T, 3) int64, colours (V, 3) uint8 RGB, normals (V, 3) unit (towards
    the camera that saw them); triangle_plane (T,) int64: the scene plane of each triangle, -1 for
    frustums; meshed, splatted, empty: the scene planes drawn from a mask (in at least one view), drawn
    from 3D points only, not drawn."""

    vertices: np.ndarray
    triangles: np.ndarray
    colours: np.ndarray
    normals: np.ndarray
    triangle_plane: np.ndarray
    meshed: tuple[int, ...]
    splatted: tuple[int, ...]
    empty: tuple[int, ...]


def plane_colours(count: int) -> np.ndarray:
    """(count, 3) uint8 distinct RGB colours, one per plane index (golden-ratio hues at alternating
    saturation and value), none equal to a ``FRUSTUM_COLOURS`` entry. Deterministic."""
    count = validate.integer(count, "count")
    out, seen, i = [], set(FRUSTUM_COLOURS), 0
    while len(out) < count:
        h = (0.12 + 0.6180339887498949 * i) % 1.0
        s = (0.55, 0.85, 0.7)[i % 3]
        v = (0.95, 0.75, 0.85, 0.65)[(i // 3) % 4]
        rgb = tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(h, s, v))
        if rgb not in seen:
            seen.add(rgb)
            out.append(rgb)
        i += 1
    return np.array(out, np.uint8).reshape(-1, 3)


def default_cell(mask_width: int) -> int:
    """Cell side in mask pixels: 1 up to 160-pixel-wide masks, else ``round(width / 160)`` (4 at 640 x 480),
    so a full view has at most about 160 x 120 quads."""
    return max(1, int(round(mask_width / 160)))


def scene_mesh(scene: PlanarScene, *, colour: str = "auto", cell: int | None = None, cameras: bool = True,
               frustum_depth_m: float = FRUSTUM_DEPTH_M) -> SceneMesh:
    """The mesh of ``scene`` (module docstring). colour: "image" (sampled from the views' images, which
    must be given), "plane" (``plane_colours``) or "auto" (image when both images are given); cell: mask
    pixels per quad side (default ``default_cell``); cameras: add the two frustums."""
    if not isinstance(scene, PlanarScene):
        raise ValueError(f"scene: expected a PlanarScene, got {type(scene).__name__}")
    colour = validate.option(colour, "colour", ("auto", "image", "plane"))
    if colour == "auto":
        colour = "image" if all(img is not None for img in scene.images) else "plane"
    if colour == "image":
        for v, img in enumerate(scene.images, start=1):
            if img is None and np.any(scene.sources[:, v - 1] >= 0):
                raise ValueError(f"colour: 'image' needs the images of both views; view {v} has none")
    if cell is not None:
        cell = validate.integer(cell, "cell", minimum=1)
    frustum_depth_m = validate.finite_scalar(frustum_depth_m, "frustum_depth_m", positive_only=True)
    palette = plane_colours(len(scene))
    parts, meshed, splatted, empty = [], [], [], []
    for k in range(len(scene)):
        got, from_mask = [], False
        for view, planes in ((1, scene.planes1), (2, scene.planes2)):
            src = scene.sources[k, view - 1]
            if src < 0:
                continue
            if planes.masks is not None:
                part = _mask_quads(scene, k, view, planes.masks[src], cell, colour, palette[k])
                from_mask |= part is not None
            else:
                part = _splats(scene, k, view, colour, palette[k])
            if part is not None:
                got.append(part)
        if not got:
            empty.append(k)
            continue
        (meshed if from_mask else splatted).append(k)
        parts.extend((V, T, C, N, k) for V, T, C, N in got)
    if cameras:
        for view, rgb in zip((1, 2), FRUSTUM_COLOURS):
            V, T = _frustum(scene, view, frustum_depth_m)
            parts.append((V, T, np.tile(np.array(rgb, np.uint8), (len(V), 1)), _box_normals(V), -1))
    return _concatenate(parts, tuple(meshed), tuple(splatted), tuple(empty))


def _concatenate(parts, meshed, splatted, empty) -> SceneMesh:
    Vs, Ts, Cs, Ns, Ps, base = [], [], [], [], [], 0
    for V, T, C, N, k in parts:
        Vs.append(V)
        Ts.append(T + base)
        Cs.append(C)
        Ns.append(N)
        Ps.append(np.full(len(T), k, np.int64))
        base += len(V)
    cat = lambda xs, shape, dtype: np.concatenate(xs).astype(dtype) if xs else np.zeros(shape, dtype)
    return SceneMesh(cat(Vs, (0, 3), np.float64), cat(Ts, (0, 3), np.int64), cat(Cs, (0, 3), np.uint8),
                     cat(Ns, (0, 3), np.float64), cat(Ps, (0,), np.int64), meshed, splatted, empty)


def _mask_quads(scene: PlanarScene, k: int, view: int, mask: np.ndarray, cell, colour: str, rgb):
    """(vertices, triangles, colours, normals) of one view's mask of scene plane k, or None when empty."""
    H, W = mask.shape
    c = default_cell(W) if cell is None else cell
    cells = mask_cells(mask, c)
    if not cells.any():
        return None
    xs, ys = cell_corners((H, W), c)
    n, d = scene.plane_in_camera(k, view)
    Km = mask_intrinsics(scene.K, (W, H), scene.image_size)
    # lift every corner of the grid once; cells need all four corners in front within the depth limit
    gx, gy = np.meshgrid(xs, ys)
    px = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rays = np.concatenate([px, np.ones((len(px), 1))], axis=1) @ np.linalg.inv(Km).T
    X, ok = _lift(rays, n, d)
    ok[ok] = X[ok, 2] <= scene.max_depth_m
    Wc1 = len(xs)
    ci, cj = np.nonzero(cells)
    a = ci * Wc1 + cj
    b, cc, dd = a + 1, a + Wc1, a + Wc1 + 1
    keep = ok[a] & ok[b] & ok[cc] & ok[dd]
    a, b, cc, dd = a[keep], b[keep], cc[keep], dd[keep]
    if a.size == 0:
        return None
    used, inverse = np.unique(np.concatenate([a, b, cc, dd]), return_inverse=True)
    a, b, cc, dd = np.split(inverse, 4)
    tris = np.concatenate([np.stack([a, cc, b], 1), np.stack([b, cc, dd], 1)])
    world = scene.cameras[view - 1].apply(X[used])
    if colour == "image":
        colours = sample_image(scene.images[view - 1], px[used], (W, H))
    else:
        colours = np.tile(np.asarray(rgb, np.uint8), (len(used), 1))
    towards_camera = -np.sign(d) * scene.normals[k] if d != 0 else -scene.normals[k]
    return world, tris, colours, np.tile(towards_camera, (len(used), 1))


def _splats(scene: PlanarScene, k: int, view: int, colour: str, rgb):
    """Square splats (side ``SPLAT_M``) on scene plane k at the view's 3D points (its extent), or None."""
    ext = scene.extent(k)
    sel = ext.views == view
    if not sel.any():
        return None
    n = scene.normals[k]
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    corners = np.array([-e1 - e2, e1 - e2, -e1 + e2, e1 + e2]) * (SPLAT_M / 2)
    V = (ext.points[sel][:, None, :] + corners[None]).reshape(-1, 3)
    base = 4 * np.arange(int(sel.sum()))[:, None]
    T = np.concatenate([base + [0, 2, 1], base + [1, 2, 3]])
    if colour == "image":
        colours = np.repeat(ext.colours[sel], 4, axis=0)
    else:
        colours = np.tile(np.asarray(rgb, np.uint8), (len(V), 1))
    return V, T, colours, np.tile(-n, (len(V), 1))


def _frustum(scene: PlanarScene, view: int, depth: float):
    """Vertices (64, 3) and triangles (96, 3) of camera ``view``'s frustum edges as thin boxes."""
    W, H = scene.image_size
    corners_px = np.array([[-0.5, -0.5, 1.0], [W - 0.5, -0.5, 1.0], [W - 0.5, H - 0.5, 1.0], [-0.5, H - 0.5, 1.0]])
    corners = depth * (corners_px @ np.linalg.inv(scene.K).T)
    cam = scene.cameras[view - 1]
    apex = cam.t
    base = cam.apply(corners)
    edges = [(apex, base[i]) for i in range(4)] + [(base[i], base[(i + 1) % 4]) for i in range(4)]
    Vs, Ts = [], []
    for e, (p, q) in enumerate(edges):
        V, T = _edge_box(p, q, FRUSTUM_EDGE_M)
        Vs.append(V)
        Ts.append(T + 8 * e)
    return np.concatenate(Vs), np.concatenate(Ts)


_BOX_FACES = np.array([[0, 1, 2], [1, 3, 2], [4, 6, 5], [5, 6, 7], [0, 4, 1], [1, 4, 5],
                       [2, 3, 6], [3, 7, 6], [0, 2, 4], [2, 6, 4], [1, 5, 3], [3, 5, 7]])


def _edge_box(p: np.ndarray, q: np.ndarray, width: float):
    """A closed box (8 vertices, 12 triangles) of square cross-section ``width`` around segment p-q."""
    axis = q - p
    length = np.linalg.norm(axis)
    u = axis / length if length > 0 else np.array([0.0, 0.0, 1.0])
    a = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    h = width / 2
    ring = np.array([-a - b, a - b, -a + b, a + b]) * h
    V = np.concatenate([p + ring, q + ring])
    T = _BOX_FACES.copy()
    normal = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    inward = np.einsum("ki,ki->k", normal, V[T].mean(axis=1) - V.mean(axis=0)) < 0
    T[inward] = T[inward][:, [0, 2, 1]]        # counter-clockwise seen from outside
    return V, T


def _box_normals(V: np.ndarray) -> np.ndarray:
    """Outward-ish unit normals of box vertices (from each box's centre), for viewers' shading."""
    out = np.empty_like(V)
    for s in range(0, len(V), 8):
        box = V[s:s + 8]
        r = box - box.mean(axis=0)
        out[s:s + 8] = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
    return out
