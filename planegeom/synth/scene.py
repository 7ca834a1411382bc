"""Procedural indoor scenes made of planar polygons: box and L-shaped rooms with doors, windows and
box furniture, as one triangle mesh in which every triangle belongs to one plane instance.

Convention: world frame z up, floor at z = 0, metres. A plane instance is ``{X : n . X = offset}``
with a unit normal n pointing into the free space, towards any camera that can see the face: the
signed distance ``n . X - offset`` is positive on the visible side (inside the room for walls, floor
and ceiling, outside the box for furniture), so a camera C sees a face only if ``n . C > offset``.
In a camera's OpenCV frame (``world_from_cam = (R, C)``) the same plane is ``n_cam = -R^T n``,
``d_cam = n . C - offset``, which is the project's camera convention (n from the camera towards the
plane, d > 0 for every face the camera sees); ``Scene.planes_in_camera`` does this conversion.

``Scene`` and ``RoomConfig`` live here; ``planegeom.synth.layout.generate_scene`` draws a room and
``planegeom.synth.mesh`` builds its triangles. Layout of a room (all of it drawn from the rng only, so a
seed gives the same bytes):

* footprint: a W x D rectangle centred on the origin, or an L (the rectangle minus a corner notch);
  walls are the footprint edges, floor and ceiling the footprint polygon at z = 0 and z = H;
* doors sit on the outer walls (at most one per wall) and are gaps in the wall; behind a door there
  is either a closed corridor box (floor, ceiling, back wall, two end walls) or nothing (rays escape,
  the renderer reports no hit); windows are openings closed by a recessed pane with four reveal faces;
  openings cut a wall into coplanar but distinct instances (one more than the openings on it, cut at
  the middle of each opening);
* furniture: tables, cabinets, beds and sofas as yaw-rotated boxes standing on the floor, most of the
  cabinets, beds and sofas against a wall; each box gives a top and four side instances (no bottom);
* appearance: ``plane_surface`` groups instances that look alike (the pieces of a wall and its
  reveals, all walls painted alike unless one is an accent wall, the faces of one piece of furniture
  or of pieces of the same material); each surface is plain paint (richness 0) or textured with
  probability ``textured_share`` (half that for ceilings), with a texture pattern of
  ``planegeom.textures.PATTERNS`` suited to its kind;
* mesh: each wall is cut on one grid through its openings' edges, so that neighbouring faces share
  whole edges (no T-junctions inside a wall), and coincident vertices are welded: float32 ray tests
  are watertight only along shared edges.

Reference: DESIGN.md, "Synthetic sparse-view data"; the benchmark issue "Synthetic sparse-view scenes
and benchmark presets calibrated to Matterport3D and ScanNet".
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .. import validate
from ..pose import Pose
from .textures import PATTERNS

__all__ = ["FURNITURE_KINDS", "PLANE_KINDS", "RoomConfig", "Scene"]

#: Codes of ``Scene.plane_kind``.
PLANE_KINDS = ("floor", "ceiling", "wall", "furniture")
#: Codes of ``Scene.furniture_kind``.
FURNITURE_KINDS = ("table", "cabinet", "bed", "sofa")

_FLOOR, _CEILING, _WALL, _FURNITURE = range(4)
_ON_PLANE_TOL = 1e-9


def _range(value, name: str, *, low: float, high: float, integer: bool = False) -> tuple:
    """A (lo, hi) pair with low <= lo <= hi <= high (integers when asked)."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"{name}: expected a pair (low, high), got {value!r}")
    if integer:
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name}: expected integers, got {value!r}")
        lo, hi = int(value[0]), int(value[1])
    else:
        lo, hi = (validate.finite_scalar(v, name) for v in value)
    if not low <= lo <= hi <= high:
        raise ValueError(f"{name}: expected {low} <= low <= high <= {high}, got {value!r}")
    return lo, hi


def _probability(value, name: str) -> float:
    p = validate.finite_scalar(value, name, nonneg=True)
    if p > 1:
        raise ValueError(f"{name}: expected a probability in [0, 1], got {p}")
    return p


@dataclass(frozen=True)
class RoomConfig:
    """Knobs of ``generate_scene``. Lengths in metres; ranges are (low, high), inclusive for counts.

    width_range_m, depth_range_m: room extent along world x and y (2 to 30 m);
    ceiling_height_range_m: 2.2 to 6 m; l_shape_probability: chance of an L-shaped room;
    l_notch_fraction_range: the L's missing corner takes this fraction of the width and of the depth;
    furniture_count_range: pieces attempted (0 to 20; a piece that finds no free spot in 30 draws,
    or would push the furniture over 35 % of the floor, is left out);
    door_count_range: doors attempted (0 to 4, at most one per outer wall, left out when no outer wall
    has room); window_count_range: windows attempted (0 to 12, left out when no wall has room);
    corridor_probability: chance that a door opens onto a closed corridor rather than onto nothing;
    textured_share: chance that a surface is textured rather than plain paint (the richness knob;
    ceilings use half of it; 0.75: of 0.25 / 0.5 / 0.65 / 0.75 / 1 on mp3d-train, it brings correct SIFT
    matches per matched plane closest to the real frames', ``planegeom siftrealism``);
    richness_range: texture richness of a textured surface, in (0, 1];
    shared_wall_paint_probability: chance that all walls share one paint (else one is an accent wall).
    """

    width_range_m: tuple[float, float] = (3.0, 8.0)
    depth_range_m: tuple[float, float] = (3.0, 8.0)
    ceiling_height_range_m: tuple[float, float] = (2.4, 3.0)
    l_shape_probability: float = 0.3
    l_notch_fraction_range: tuple[float, float] = (0.3, 0.6)
    furniture_count_range: tuple[int, int] = (0, 5)
    door_count_range: tuple[int, int] = (0, 2)
    window_count_range: tuple[int, int] = (0, 3)
    corridor_probability: float = 0.8
    textured_share: float = 0.75
    richness_range: tuple[float, float] = (0.4, 1.0)
    shared_wall_paint_probability: float = 0.7

    def __post_init__(self):
        _range(self.width_range_m, "width_range_m", low=2.0, high=30.0)
        _range(self.depth_range_m, "depth_range_m", low=2.0, high=30.0)
        _range(self.ceiling_height_range_m, "ceiling_height_range_m", low=2.2, high=6.0)
        _range(self.l_notch_fraction_range, "l_notch_fraction_range", low=0.2, high=0.7)
        _range(self.furniture_count_range, "furniture_count_range", low=0, high=20, integer=True)
        _range(self.door_count_range, "door_count_range", low=0, high=4, integer=True)
        _range(self.window_count_range, "window_count_range", low=0, high=12, integer=True)
        lo, _ = _range(self.richness_range, "richness_range", low=0.0, high=1.0)
        if lo <= 0:
            raise ValueError(f"richness_range: a textured surface needs richness > 0, got {self.richness_range!r}")
        for name in ("l_shape_probability", "corridor_probability", "textured_share", "shared_wall_paint_probability"):
            _probability(getattr(self, name), name)


def _frozen(a, dtype) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


def _int_array(x, name: str, shape: tuple, low: int, high: int | None = None) -> np.ndarray:
    arr = np.asarray(x)
    if arr.dtype.kind not in "iu" or arr.shape != shape:
        raise ValueError(f"{name}: expected an integer array of shape {shape}, got {arr.dtype} {arr.shape}")
    if arr.size and (arr.min() < low or (high is not None and arr.max() >= high)):
        bound = f"[{low}, {high})" if high is not None else f">= {low}"
        raise ValueError(f"{name}: values must lie in {bound}, got range [{arr.min()}, {arr.max()}]")
    return arr


def _polygon_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@dataclass(frozen=True, eq=False)
class Scene:
    """A room as plane instances and the triangle mesh that carries them (see the module docstring).

    plane_normals (P, 3) world unit normals, pointing into the free space; plane_offsets (P,) signed
    offsets, plane = {X : n . X = offset}; plane_surface (P,) appearance group; plane_kind (P,) codes
    of ``PLANE_KINDS``; plane_richness (P,) texture richness in [0, 1] (0 = plain paint);
    plane_texture_seed (P,) seeds of the procedural textures; plane_pattern (P,) codes of
    ``planegeom.textures.PATTERNS``; vertices (V, 3) float64 metres; triangles (T, 3) int32 vertex
    indices, wound counter-clockwise seen from the free side; triangle_plane (T,) plane instance of
    each triangle; footprint (K, 2) floor outline, counter-clockwise; ceiling_height H (m);
    furniture_boxes (F, 4, 2) counter-clockwise box footprints, furniture_heights (F,) box heights
    (each box spans z in [0, height]); furniture_kind (F,) codes of ``FURNITURE_KINDS``;
    light_position (3,) the point light of the RGB renderer's shading.
    Arrays are stored as read-only copies; construction checks shapes, ranges and that every vertex
    lies on the plane of each of its triangles to 1e-9 m.
    """

    plane_normals: np.ndarray
    plane_offsets: np.ndarray
    plane_surface: np.ndarray
    plane_kind: np.ndarray
    plane_richness: np.ndarray
    plane_texture_seed: np.ndarray
    plane_pattern: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray
    triangle_plane: np.ndarray
    footprint: np.ndarray
    ceiling_height: float
    furniture_boxes: np.ndarray
    furniture_heights: np.ndarray
    furniture_kind: np.ndarray
    light_position: np.ndarray

    def __post_init__(self):
        n = validate.unit_vectors(self.plane_normals, "plane_normals")
        if n.ndim != 2 or n.shape[0] == 0:
            raise ValueError(f"plane_normals: expected a non-empty (P, 3) array, got shape {n.shape}")
        P = n.shape[0]
        o = validate.as_float(self.plane_offsets, "plane_offsets")
        if o.shape != (P,):
            raise ValueError(f"plane_offsets: expected shape ({P},), got {o.shape}")
        surface = _int_array(self.plane_surface, "plane_surface", (P,), 0)
        kind = _int_array(self.plane_kind, "plane_kind", (P,), 0, len(PLANE_KINDS))
        seed = _int_array(self.plane_texture_seed, "plane_texture_seed", (P,), 0)
        pattern = _int_array(self.plane_pattern, "plane_pattern", (P,), 0, len(PATTERNS))
        rich = validate.as_float(self.plane_richness, "plane_richness")
        if rich.shape != (P,) or np.any((rich < 0) | (rich > 1)):
            raise ValueError(f"plane_richness: expected {P} values in [0, 1], got shape {rich.shape}")
        V = validate.as_float(self.vertices, "vertices", trailing=(3,))
        if V.ndim != 2:
            raise ValueError(f"vertices: expected shape (V, 3), got {V.shape}")
        tri = np.asarray(self.triangles)
        if tri.ndim != 2 or tri.shape[1:] != (3,) or tri.shape[0] == 0:
            raise ValueError(f"triangles: expected a non-empty (T, 3) integer array, got shape {tri.shape}")
        tri = _int_array(tri, "triangles", tri.shape, 0, V.shape[0])
        tp = _int_array(self.triangle_plane, "triangle_plane", (tri.shape[0],), 0, P)
        missing = np.setdiff1d(np.arange(P), tp)
        if missing.size:
            raise ValueError(f"triangle_plane: plane {int(missing[0])} has no triangle")
        residual = np.abs(np.einsum("tki,ti->tk", V[tri], n[tp]) - o[tp, None])
        if residual.max() > _ON_PLANE_TOL:
            t = int(np.argmax(residual.max(axis=1)))
            raise ValueError(f"vertices: triangle {t} is off its plane {int(tp[t])} by {residual[t].max():.3g} m")
        fp = validate.as_float(self.footprint, "footprint", trailing=(2,))
        if fp.ndim != 2 or fp.shape[0] < 3 or _polygon_area(fp) <= 0:
            raise ValueError(f"footprint: expected a counter-clockwise polygon (K >= 3, 2), got shape {fp.shape}")
        H = validate.finite_scalar(self.ceiling_height, "ceiling_height", positive_only=True)
        boxes = validate.as_float(self.furniture_boxes, "furniture_boxes", trailing=(4, 2))
        if boxes.ndim != 3:
            raise ValueError(f"furniture_boxes: expected shape (F, 4, 2), got {boxes.shape}")
        F = boxes.shape[0]
        heights = validate.as_float(self.furniture_heights, "furniture_heights")
        if heights.shape != (F,) or np.any(heights <= 0):
            raise ValueError(f"furniture_heights: expected {F} positive heights, got shape {heights.shape}")
        fkind = _int_array(self.furniture_kind, "furniture_kind", (F,), 0, len(FURNITURE_KINDS))
        light = validate.as_float(self.light_position, "light_position")
        if light.shape != (3,):
            raise ValueError(f"light_position: expected shape (3,), got {light.shape}")
        for name, value, dtype in (
            ("plane_normals", n, np.float64), ("plane_offsets", o, np.float64), ("plane_surface", surface, np.int32),
            ("plane_kind", kind, np.int32), ("plane_richness", rich, np.float64), ("plane_texture_seed", seed, np.int64),
            ("plane_pattern", pattern, np.int32), ("vertices", V, np.float64), ("triangles", tri, np.int32),
            ("triangle_plane", tp, np.int32), ("footprint", fp, np.float64), ("furniture_boxes", boxes, np.float64),
            ("furniture_heights", heights, np.float64), ("furniture_kind", fkind, np.int32),
            ("light_position", light, np.float64),
        ):
            object.__setattr__(self, name, _frozen(value, dtype))
        object.__setattr__(self, "ceiling_height", H)
        # The furniture boxes' frames for ``free_space`` (derived, not a field).
        object.__setattr__(self, "_furniture_frames", _box_frames(self.furniture_boxes, self.furniture_heights))

    @property
    def num_planes(self) -> int:
        """Number of plane instances P."""
        return int(self.plane_normals.shape[0])

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) read-only lowest and highest corner (metres) of the axis-aligned box holding every
        vertex (computed once)."""
        return _frozen(np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)]), np.float64)

    def plane_areas(self) -> np.ndarray:
        """(P,) area of each plane instance in square metres (sum of its triangles)."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)
        return np.bincount(self.triangle_plane, weights=area, minlength=self.num_planes)

    def planes_in_camera(self, world_from_cam: Pose) -> tuple[np.ndarray, np.ndarray]:
        """Every plane instance in the OpenCV frame of the camera(s) ``world_from_cam`` (X_w = R X_c + C).

        Returns normals (..., P, 3) and signed offsets (..., P) with ``n_cam = -R^T n``,
        ``d_cam = n . C - offset``: d_cam > 0 exactly for the planes whose visible side holds the camera,
        and then n_cam points from the camera towards the plane (the project's camera convention).
        """
        if not isinstance(world_from_cam, Pose):
            raise ValueError(f"world_from_cam: expected a Pose, got {type(world_from_cam).__name__}")
        n_cam = -np.einsum("...ji,pj->...pi", world_from_cam.R, self.plane_normals)
        d_cam = np.einsum("...i,pi->...p", world_from_cam.t, self.plane_normals) - self.plane_offsets
        return n_cam, d_cam

    def free_space(self, points, margin: float = 0.3) -> np.ndarray:
        """(...,) bool: the points (..., 3) that lie inside the room polygon at least ``margin`` metres
        from every wall line, with margin <= z <= ceiling_height - margin, and at least ``margin`` from
        every furniture box (Euclidean distance to the solid box). Corridors are not free space."""
        from . import _compiled  # imports numba on first use
        X = validate.as_float(points, "points", trailing=(3,))
        m = validate.finite_scalar(margin, "margin", nonneg=True)
        free = np.empty(X.shape[:-1], dtype=bool)
        _compiled.free_points(np.ascontiguousarray(X.reshape(-1, 3)), self.footprint, self.ceiling_height, m,
                              *self._furniture_frames, free.reshape(-1))
        return free


def _box_frames(corners: np.ndarray, heights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames of solid boxes over rectangles corners (F, 4, 2) with heights (F,) (z from 0 to height):
    footprint centres (F, 2), unit footprint axes (F, 2, 2) along edges 0-1 and 0-3, and half extents
    (F, 3), as ``_compiled.free_points`` takes them."""
    c = corners.reshape(-1, 4, 2)
    ex, ey = c[:, 1] - c[:, 0], c[:, 3] - c[:, 0]
    lx, ly = np.linalg.norm(ex, axis=-1), np.linalg.norm(ey, axis=-1)
    axes = np.stack([ex / lx[:, None], ey / ly[:, None]], axis=1)
    half = np.stack([lx / 2, ly / 2, heights / 2], axis=-1)
    return np.ascontiguousarray(c.mean(axis=1)), np.ascontiguousarray(axes), np.ascontiguousarray(half)
