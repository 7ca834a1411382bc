"""Procedural indoor scenes made of planar polygons: box and L-shaped rooms with doors, windows and
box furniture, as one triangle mesh in which every triangle belongs to one plane instance.

Convention: world frame z up, floor at z = 0, metres. A plane instance is ``{X : n . X = offset}``
with a unit normal n pointing into the free space, towards any camera that can see the face: the
signed distance ``n . X - offset`` is positive on the visible side (inside the room for walls, floor
and ceiling, outside the box for furniture), so a camera C sees a face only if ``n . C > offset``.
In a camera's OpenCV frame (``world_from_cam = (R, C)``) the same plane is ``n_cam = -R^T n``,
``d_cam = n . C - offset``, which is the project's camera convention (n from the camera towards the
plane, d > 0 for every face the camera sees); ``Scene.planes_in_camera`` does this conversion.

Layout of a room (all of it drawn from the rng only, so a seed gives the same bytes):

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

from . import _checks
from .pose import Pose
from .textures import PATTERNS

__all__ = ["FURNITURE_KINDS", "PLANE_KINDS", "RoomConfig", "Scene", "generate_scene"]

#: Codes of ``Scene.plane_kind``.
PLANE_KINDS = ("floor", "ceiling", "wall", "furniture")
#: Codes of ``Scene.furniture_kind``.
FURNITURE_KINDS = ("table", "cabinet", "bed", "sofa")

_FLOOR, _CEILING, _WALL, _FURNITURE = range(4)
_ON_PLANE_TOL = 1e-9
_WELD_M = 1e-7

# Furniture catalogue: (length, width, height) ranges in metres, probability of standing against a
# wall, whether the long axis is perpendicular to that wall (a bed's head board), draw probability.
_CATALOGUE = {
    "table": ((0.8, 1.8), (0.6, 1.0), (0.70, 0.78), 0.3, False, 0.3),
    "cabinet": ((0.4, 1.6), (0.35, 0.6), (0.8, 2.1), 0.9, False, 0.3),
    "bed": ((1.9, 2.1), (0.9, 1.8), (0.45, 0.65), 0.85, True, 0.2),
    "sofa": ((1.5, 2.4), (0.8, 1.0), (0.70, 0.90), 0.7, False, 0.2),
}
_WALL_GAP = 0.05          # furniture stands this far from the wall it leans on (no coplanar faces)
_FREE_CLEARANCE = 0.35    # free-standing furniture keeps this distance from walls
_FURNITURE_GAP = 0.15     # between two pieces of furniture
_MAX_FURNITURE_AREA = 0.35  # share of the floor area that furniture may cover
_OPENING_GAP = 0.3        # between openings, and between an opening and a wall end
_DOOR_ZONE_DEPTH = 1.0    # kept free of furniture in front of a door
_PLACEMENT_TRIES = 30

# Texture patterns per surface role, with draw probabilities (names of planegeom.textures.PATTERNS).
_PATTERN_CHOICES = {
    "floor": (("wood", 0.4), ("tiles", 0.35), ("noise", 0.25)),
    "wall": (("posters", 0.4), ("noise", 0.3), ("bricks", 0.15), ("tiles", 0.15)),
    "ceiling": (("tiles", 0.5), ("noise", 0.5)),
    "furniture": (("wood", 0.5), ("noise", 0.5)),
    "window": (("noise", 1.0),),
}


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
        lo, hi = (_checks.finite_scalar(v, name) for v in value)
    if not low <= lo <= hi <= high:
        raise ValueError(f"{name}: expected {low} <= low <= high <= {high}, got {value!r}")
    return lo, hi


def _probability(value, name: str) -> float:
    p = _checks.finite_scalar(value, name, nonneg=True)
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
    ceilings use half of it); richness_range: texture richness of a textured surface, in (0, 1];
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
    textured_share: float = 0.5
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
        n = _checks.unit_vectors(self.plane_normals, "plane_normals")
        if n.ndim != 2 or n.shape[0] == 0:
            raise ValueError(f"plane_normals: expected a non-empty (P, 3) array, got shape {n.shape}")
        P = n.shape[0]
        o = _checks.as_float(self.plane_offsets, "plane_offsets")
        if o.shape != (P,):
            raise ValueError(f"plane_offsets: expected shape ({P},), got {o.shape}")
        surface = _int_array(self.plane_surface, "plane_surface", (P,), 0)
        kind = _int_array(self.plane_kind, "plane_kind", (P,), 0, len(PLANE_KINDS))
        seed = _int_array(self.plane_texture_seed, "plane_texture_seed", (P,), 0)
        pattern = _int_array(self.plane_pattern, "plane_pattern", (P,), 0, len(PATTERNS))
        rich = _checks.as_float(self.plane_richness, "plane_richness")
        if rich.shape != (P,) or np.any((rich < 0) | (rich > 1)):
            raise ValueError(f"plane_richness: expected {P} values in [0, 1], got shape {rich.shape}")
        V = _checks.as_float(self.vertices, "vertices", trailing=(3,))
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
        fp = _checks.as_float(self.footprint, "footprint", trailing=(2,))
        if fp.ndim != 2 or fp.shape[0] < 3 or _polygon_area(fp) <= 0:
            raise ValueError(f"footprint: expected a counter-clockwise polygon (K >= 3, 2), got shape {fp.shape}")
        H = _checks.finite_scalar(self.ceiling_height, "ceiling_height", positive_only=True)
        boxes = _checks.as_float(self.furniture_boxes, "furniture_boxes", trailing=(4, 2))
        if boxes.ndim != 3:
            raise ValueError(f"furniture_boxes: expected shape (F, 4, 2), got {boxes.shape}")
        F = boxes.shape[0]
        heights = _checks.as_float(self.furniture_heights, "furniture_heights")
        if heights.shape != (F,) or np.any(heights <= 0):
            raise ValueError(f"furniture_heights: expected {F} positive heights, got shape {heights.shape}")
        fkind = _int_array(self.furniture_kind, "furniture_kind", (F,), 0, len(FURNITURE_KINDS))
        light = _checks.as_float(self.light_position, "light_position")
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
        from . import _compiled   # imports numba on first use
        X = _checks.as_float(points, "points", trailing=(3,))
        m = _checks.finite_scalar(margin, "margin", nonneg=True)
        free = np.empty(X.shape[:-1], dtype=bool)
        _compiled.free_points(np.ascontiguousarray(X.reshape(-1, 3)), self.footprint, self.ceiling_height, m,
                              *self._furniture_frames, free.reshape(-1))
        return free


# Geometry helpers ------------------------------------------------------------------------------------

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


def _overlap(p: np.ndarray, q: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons (k, 2) (touching counts as separate); plain floats,
    as numpy is slow on four corners."""
    P, Q = p.tolist(), q.tolist()
    for poly in (P, Q):
        for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
            nx, ny = y0 - y1, x1 - x0                     # the edge's normal
            pp = [x * nx + y * ny for x, y in P]
            qq = [x * nx + y * ny for x, y in Q]
            if max(pp) <= min(qq) or max(qq) <= min(pp):
                return False
    return True


def _disc(p: np.ndarray) -> tuple[float, float, float]:
    """(x, y, r): a disc around the vertex mean of the polygon p (k, 2) containing it (radius padded
    by 1e-9 relative, so that discs apart guarantee polygons apart despite rounding)."""
    P = p.tolist()
    cx, cy = sum(x for x, _ in P) / len(P), sum(y for _, y in P) / len(P)
    r = max(((x - cx) ** 2 + (y - cy) ** 2) ** 0.5 for x, y in P)
    return cx, cy, r * (1 + 1e-9) + 1e-12


def _overlap_fast(p: np.ndarray, disc_p, q: np.ndarray, disc_q) -> bool:
    """``_overlap`` with the polygons' ``_disc`` first: polygons in discs that are apart are apart."""
    (px, py, pr), (qx, qy, qr) = disc_p, disc_q
    if (px - qx) ** 2 + (py - qy) ** 2 > (pr + qr) ** 2:
        return False
    return _overlap(p, q)


def _rectangle(centre, axis, half_length: float, half_width: float) -> np.ndarray:
    """Counter-clockwise corners (4, 2) of a rectangle with long axis ``axis`` (unit 2-vector); plain
    floats (numpy is slow on four corners), in numpy's order of operations: c -+ l u -+ w v."""
    (cx, cy), (ux, uy) = (float(x) for x in centre), (float(x) for x in axis)
    lx, ly, wx, wy = half_length * ux, half_length * uy, half_width * -uy, half_width * ux
    return np.array([[cx - lx - wx, cy - ly - wy], [cx + lx - wx, cy + ly - wy],
                     [cx + lx + wx, cy + ly + wy], [cx - lx + wx, cy - ly + wy]])


def _fan_triangles(ring: np.ndarray) -> np.ndarray:
    """Triangles (K - 2, 3) of a fan from a vertex that sees the whole polygon (K, 2), counter-clockwise.

    Box and L footprints always have one (any vertex of a convex polygon, the reflex vertex of an L).
    """
    K = len(ring)
    total = _polygon_area(ring)
    for apex in range(K):
        idx = (apex + np.arange(K)) % K
        tris = np.stack([np.full(K - 2, idx[0]), idx[1:-1], idx[2:]], axis=1)
        a, b, c = ring[tris[:, 0]], ring[tris[:, 1]], ring[tris[:, 2]]
        areas = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        if np.all(areas > 1e-9) and abs(areas.sum() - total) <= 1e-9 * max(1.0, total):
            return tris
    raise ValueError("footprint: no vertex sees the whole polygon; only star-shaped footprints are supported")


# Room layout -----------------------------------------------------------------------------------------

@dataclass
class _Wall:
    start: np.ndarray      # (2,) first footprint vertex
    direction: np.ndarray  # (2,) unit, along the counter-clockwise footprint
    length: float
    outer: bool            # on the room's bounding rectangle (nothing of the room lies behind it)
    openings: list         # of _Opening, filled in order of placement
    blocked: list          # (s0, s1) spans where no window may go (corridors, door-without-corridor walls)

    @property
    def inward(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])


@dataclass
class _Opening:
    s0: float
    s1: float
    z0: float
    z1: float
    is_door: bool
    recess: float = 0.0            # windows: pane depth behind the wall
    corridor: tuple | None = None  # doors: (c0, c1, depth) or None for an opening onto nothing


def _room_outline(rng, c: RoomConfig):
    """Footprint (K, 2) counter-clockwise, the L notch rectangle (4, 2) or None, ceiling height, light centre (2,)."""
    W, D = rng.uniform(*c.width_range_m), rng.uniform(*c.depth_range_m)
    H = rng.uniform(*c.ceiling_height_range_m)
    hw, hd = W / 2, D / 2
    if rng.random() >= c.l_shape_probability:
        ring = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
        return ring, None, H, np.zeros(2)
    nx = rng.uniform(*c.l_notch_fraction_range) * W
    ny = rng.uniform(*c.l_notch_fraction_range) * D
    sign = rng.integers(0, 2, size=2) * 2 - 1  # which corner is cut
    ring = np.array([[-hw, -hd], [hw, -hd], [hw, hd - ny], [hw - nx, hd - ny], [hw - nx, hd], [-hw, hd]])
    notch = np.array([[hw - nx, hd - ny], [hw, hd - ny], [hw, hd], [hw - nx, hd]])
    # Light above the centre of the larger arm of the L.
    arm_full_width = (2 * hw) * (2 * hd - ny)
    arm_full_depth = (2 * hw - nx) * (2 * hd)
    centre = np.array([0.0, -ny / 2]) if arm_full_width >= arm_full_depth else np.array([-nx / 2, 0.0])
    ring, notch, centre = ring * sign, notch * sign, centre * sign
    if sign[0] * sign[1] < 0:  # a mirror reverses the orientation
        ring, notch = ring[::-1].copy(), notch[::-1].copy()
    return ring, notch, H, centre


def _walls(ring: np.ndarray) -> list[_Wall]:
    hw, hd = np.abs(ring[:, 0]).max(), np.abs(ring[:, 1]).max()
    walls = []
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        length = float(np.linalg.norm(b - a))
        outer = bool((a[0] == b[0] and abs(a[0]) == hw) or (a[1] == b[1] and abs(a[1]) == hd))
        walls.append(_Wall(a.copy(), (b - a) / length, length, outer, [], []))
    return walls


def _free_span(rng, wall: _Wall, width: float, *, doors: bool) -> tuple[float, float] | None:
    """A span [s0, s0 + width] on the wall clear of its openings (and of its blocked spans for windows)."""
    lo, hi = _OPENING_GAP, wall.length - _OPENING_GAP - width
    if hi < lo:
        return None
    taken = [(o.s0, o.s1) for o in wall.openings] + ([] if doors else wall.blocked)
    for _ in range(10):
        s0 = rng.uniform(lo, hi)
        if all(s0 + width + _OPENING_GAP <= a or s0 >= b + _OPENING_GAP for a, b in taken):
            return s0, s0 + width
    return None


def _place_doors(rng, walls: list[_Wall], H: float, c: RoomConfig) -> None:
    count = int(rng.integers(c.door_count_range[0], c.door_count_range[1] + 1))
    candidates = [w for w in walls if w.outer]
    for wall in [candidates[i] for i in rng.permutation(len(candidates))][:count]:
        width = rng.uniform(0.8, 1.1)
        height = min(rng.uniform(2.0, 2.15), H - 0.25)
        span = _free_span(rng, wall, width, doors=True)
        if span is None:
            continue
        door = _Opening(span[0], span[1], 0.0, height, True)
        if rng.random() < c.corridor_probability:
            c0 = max(0.0, span[0] - rng.uniform(0.4, 1.5))
            c1 = min(wall.length, span[1] + rng.uniform(0.4, 1.5))
            door.corridor = (c0, c1, rng.uniform(1.2, 2.5))
            wall.blocked.append((c0, c1))  # a window recess must not poke into the corridor box
        else:
            # Rays leaving through a door onto nothing must not meet the back of a window recess.
            wall.blocked.append((0.0, wall.length))
        wall.openings.append(door)


def _place_windows(rng, walls: list[_Wall], H: float, c: RoomConfig) -> None:
    count = int(rng.integers(c.window_count_range[0], c.window_count_range[1] + 1))
    lengths = np.array([w.length for w in walls])
    for _ in range(count):
        wall = walls[int(rng.choice(len(walls), p=lengths / lengths.sum()))]
        width = rng.uniform(0.6, 2.0)
        sill = rng.uniform(0.6, 1.0)
        top = min(sill + rng.uniform(0.8, 1.6), H - 0.2)
        recess = rng.uniform(0.08, 0.25)
        span = _free_span(rng, wall, width, doors=False)
        if span is None or top - sill < 0.4:
            continue
        wall.openings.append(_Opening(span[0], span[1], sill, top, False, recess=recess))


def _door_zones(walls: list[_Wall]) -> list[np.ndarray]:
    """Rectangles (4, 2) in front of every door that furniture must leave free."""
    zones = []
    for w in walls:
        for o in w.openings:
            if o.is_door:
                a = w.start + (o.s0 - 0.1) * w.direction
                b = w.start + (o.s1 + 0.1) * w.direction
                zones.append(np.array([a, b, b + _DOOR_ZONE_DEPTH * w.inward, a + _DOOR_ZONE_DEPTH * w.inward]))
    return zones


def _place_furniture(rng, ring, notch, walls, H, c: RoomConfig):
    """Furniture footprints (F, 4, 2), heights (F,), kind codes (F,)."""
    hw, hd = np.abs(ring[:, 0]).max(), np.abs(ring[:, 1]).max()
    count = int(rng.integers(c.furniture_count_range[0], c.furniture_count_range[1] + 1))
    names = list(_CATALOGUE)
    draw_p = np.array([_CATALOGUE[k][5] for k in names])
    lengths = np.array([w.length for w in walls])
    zones = [(z, _disc(z)) for z in _door_zones(walls)]
    budget = _MAX_FURNITURE_AREA * _polygon_area(ring)
    boxes, heights, kinds, inflated = [], [], [], []
    for _ in range(count):
        k = int(rng.choice(len(names), p=draw_p / draw_p.sum()))
        (l_lo, l_hi), (w_lo, w_hi), (h_lo, h_hi), p_wall, across, _ = _CATALOGUE[names[k]]
        half_l, half_w = rng.uniform(l_lo, l_hi) / 2, rng.uniform(w_lo, w_hi) / 2
        height = min(rng.uniform(h_lo, h_hi), H - 0.3)
        if 4 * half_l * half_w > budget:
            continue
        against = rng.random() < p_wall
        for _ in range(_PLACEMENT_TRIES):
            if against:
                wall = walls[int(rng.choice(len(walls), p=lengths / lengths.sum()))]
                along, depth = (half_w, half_l) if across else (half_l, half_w)
                if wall.length < 2 * along + 0.1:
                    continue
                s = rng.uniform(along + 0.05, wall.length - along - 0.05)
                centre = wall.start + s * wall.direction + (depth + _WALL_GAP) * wall.inward
                axis = wall.inward if across else wall.direction
                clearance = _WALL_GAP * 0.8
            else:
                centre = rng.uniform([-hw, -hd], [hw, hd])
                yaw = rng.uniform(0.0, np.pi)
                axis = np.array([np.cos(yaw), np.sin(yaw)])
                clearance = _FREE_CLEARANCE
            box = _rectangle(centre, axis, half_l, half_w)
            corners = box.tolist()
            if max(abs(x) for x, _ in corners) > hw - clearance or max(abs(y) for _, y in corners) > hd - clearance:
                continue
            if notch is not None and _overlap(box, _inflate_axis_aligned(notch, clearance)):
                continue
            disc = _disc(box)
            if any(_overlap_fast(box, disc, *other) for other in zones + inflated):
                continue
            boxes.append(box)
            heights.append(height)
            kinds.append(k)
            grown = _rectangle(centre, axis, half_l + _FURNITURE_GAP, half_w + _FURNITURE_GAP)
            inflated.append((grown, _disc(grown)))
            budget -= 4 * half_l * half_w
            break
    return (np.array(boxes).reshape(-1, 4, 2), np.array(heights, dtype=float), np.array(kinds, dtype=np.int32))


def _inflate_axis_aligned(rect: np.ndarray, margin: float) -> np.ndarray:
    lo, hi = rect.min(axis=0) - margin, rect.max(axis=0) + margin
    return np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]])


# Appearance ------------------------------------------------------------------------------------------

class _Surfaces:
    """Appearance groups: each has a pattern code, a richness and a texture seed, drawn when created."""

    def __init__(self, rng, config: RoomConfig):
        self._rng, self._config = rng, config
        self.pattern, self.richness, self.seed = [], [], []

    def new(self, role: str) -> int:
        rng, c = self._rng, self._config
        share = c.textured_share / 2 if role == "ceiling" else c.textured_share
        textured = rng.random() < share
        richness = rng.uniform(*c.richness_range)
        names, probs = zip(*_PATTERN_CHOICES[role])
        pattern = names[int(rng.choice(len(names), p=np.array(probs) / sum(probs)))]
        self.pattern.append(PATTERNS.index(pattern))
        self.richness.append(richness if textured else 0.0)
        self.seed.append(int(rng.integers(0, 2**31 - 1)))
        return len(self.pattern) - 1


# Mesh assembly ---------------------------------------------------------------------------------------

_UP = np.array([0.0, 0.0, 1.0])


def _lift(v2, z: float = 0.0) -> np.ndarray:
    return np.array([v2[0], v2[1], z], dtype=float)


def _triple(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """(a x b) . c of three 3-vectors (scalar arithmetic: np.cross is slow on single vectors)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = a.tolist(), b.tolist(), c.tolist()
    return (a1 * b2 - a2 * b1) * c0 + (a2 * b0 - a0 * b2) * c1 + (a0 * b1 - a1 * b0) * c2


def _fan(k: int) -> np.ndarray:
    return np.stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)], axis=1)


_FANS = {k: _fan(k) for k in (3, 4)}


class _MeshBuilder:
    """Plane instances and their triangles, appended in order."""

    def __init__(self):
        self.normals, self.offsets, self.surface, self.kind = [], [], [], []
        self.vertices, self.triangles, self.triangle_plane = [], [], []
        self._count = 0

    def plane(self, normal, offset: float, surface: int, kind: int) -> int:
        self.normals.append(np.asarray(normal, float))
        self.offsets.append(float(offset))
        self.surface.append(surface)
        self.kind.append(kind)
        return len(self.normals) - 1

    def mesh(self, plane: int, vertices: np.ndarray, triangles: np.ndarray) -> None:
        self.vertices.append(vertices)
        self.triangles.append(triangles + self._count)
        self.triangle_plane.append(np.full(len(triangles), plane))
        self._count += len(vertices)

    def polygon(self, plane: int, corners: np.ndarray) -> None:
        """A convex polygon (k, 3) given in cyclic order, fanned and wound counter-clockwise about the
        plane normal."""
        corners = np.asarray(corners, float)
        if _triple(corners[1] - corners[0], corners[2] - corners[0], self.normals[plane]) < 0:
            corners = corners[::-1]
        k = len(corners)
        self.mesh(plane, corners, _FANS[k] if k in _FANS else _fan(k))

    def rectangles(self, plane: int, corners: np.ndarray) -> None:
        """Many rectangles (R, 4, 3) with corners in cyclic order and the same orientation, as one mesh."""
        if _triple(corners[0, 1] - corners[0, 0], corners[0, 2] - corners[0, 0], self.normals[plane]) < 0:
            corners = corners[:, ::-1]
        base = 4 * np.arange(len(corners))[:, None, None]
        self.mesh(plane, corners.reshape(-1, 3), (base + _FANS[4]).reshape(-1, 3))

    def quad(self, plane: int, origin, a, b) -> None:
        """The parallelogram origin + [0, 1] a + [0, 1] b."""
        o, a, b = (np.asarray(v, float) for v in (origin, a, b))
        self.polygon(plane, np.array([o, o + a, o + a + b, o + b]))

    def welded(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (V, 3) and triangles (T, 3), with copies of one point (agreeing to 1e-7 m, computed
        along different float paths) merged into its first copy, so that faces meeting there share
        it bit for bit (float32 ray tests are watertight only along shared edges)."""
        V = np.concatenate(self.vertices)
        T = np.concatenate(self.triangles)
        _, first, inverse = np.unique(np.round(V / _WELD_M).astype(np.int64), axis=0, return_index=True,
                                      return_inverse=True)
        order = np.argsort(first)                      # keep vertices in order of first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        return V[first[order]], rank[inverse.ravel()][T]

    def wall_plane(self, wall: _Wall, surface: int) -> int:
        n = _lift(wall.inward)
        return self.plane(n, n @ _lift(wall.start), surface, _WALL)


def _wall_grid(wall: _Wall, H: float) -> tuple[list[float], list[float], list[tuple[int, int, int]]]:
    """The solid cells of a wall on one grid, so that neighbouring cells share whole edges (no
    T-junctions, through which float32 ray tests can leak).

    Returns the breaks along the wall s (every opening edge and the middle of every opening, where
    the wall is cut into instances), the breaks in height z (every opening's bottom and top) and the
    cells (i, j, piece): the rectangle [s_i, s_i+1] x [z_j, z_j+1] belongs to instance ``piece``.
    """
    openings = sorted(wall.openings, key=lambda o: o.s0)
    cuts = [(o.s0 + o.s1) / 2 for o in openings]
    S = sorted({0.0, wall.length, *cuts, *(o.s0 for o in openings), *(o.s1 for o in openings)})
    Z = sorted({0.0, H, *(o.z0 for o in openings), *(o.z1 for o in openings)})
    cells = []
    for i in range(len(S) - 1):
        sm = (S[i] + S[i + 1]) / 2
        piece = int(np.searchsorted(cuts, sm))
        hole = next((o for o in openings if o.s0 < sm < o.s1), None)
        for j in range(len(Z) - 1):
            zm = (Z[j] + Z[j + 1]) / 2
            if hole is None or not hole.z0 < zm < hole.z1:
                cells.append((i, j, piece))
    return S, Z, cells


def _build_walls(mb: _MeshBuilder, walls: list[_Wall], H: float, wall_surface: list[int], window_surface: int,
                 corridor_surfaces: tuple[int, int, int]) -> None:
    for wall, surface in zip(walls, wall_surface):
        e, a = _lift(wall.direction), _lift(wall.start)
        S, Z, cells = _wall_grid(wall, H)
        grid = a + np.asarray(S)[:, None, None] * e + np.asarray(Z)[None, :, None] * _UP  # (len S, len Z, 3)
        cells = np.array(cells).reshape(-1, 3)
        for piece in range(len(wall.openings) + 1):
            i, j = cells[cells[:, 2] == piece, :2].T
            corners = grid[np.stack([i, i + 1, i + 1, i], 1), np.stack([j, j, j + 1, j + 1], 1)]  # (cells, 4, 3)
            mb.rectangles(mb.wall_plane(wall, surface), corners)
        for o in sorted(wall.openings, key=lambda o: o.s0):
            if not o.is_door:
                _build_window(mb, wall, o, surface, window_surface)
            elif o.corridor is not None:
                _build_corridor(mb, wall, o, H, corridor_surfaces)


def _build_window(mb: _MeshBuilder, wall: _Wall, o: _Opening, wall_surface: int, window_surface: int) -> None:
    """Recessed pane and its four reveals, closing the opening behind the wall."""
    e, n, a = _lift(wall.direction), _lift(wall.inward), _lift(wall.start)
    r, ds, dz = o.recess, o.s1 - o.s0, o.z1 - o.z0
    corner = a + o.s0 * e + o.z0 * _UP
    pane = mb.plane(n, n @ a - r, window_surface, _WALL)
    mb.quad(pane, corner - r * n, ds * e, dz * _UP)
    left = mb.plane(e, e @ a + o.s0, wall_surface, _WALL)
    mb.quad(left, corner, -r * n, dz * _UP)
    right = mb.plane(-e, -(e @ a + o.s1), wall_surface, _WALL)
    mb.quad(right, corner + ds * e, -r * n, dz * _UP)
    sill = mb.plane(_UP, o.z0, wall_surface, _WALL)
    mb.quad(sill, corner, ds * e, -r * n)
    head = mb.plane(-_UP, -o.z1, wall_surface, _WALL)
    mb.quad(head, corner + dz * _UP, ds * e, -r * n)


def _build_corridor(mb: _MeshBuilder, wall: _Wall, o: _Opening, H: float, surfaces: tuple[int, int, int]) -> None:
    """The closed box behind a door: floor, ceiling, back wall and two end walls (faces towards its inside)."""
    e, n, a = _lift(wall.direction), _lift(wall.inward), _lift(wall.start)
    c0, c1, q = o.corridor
    start = a + c0 * e
    span = (c1 - c0) * e
    floor_s, wall_s, ceiling_s = surfaces
    floor = mb.plane(_UP, 0.0, floor_s, _FLOOR)
    mb.quad(floor, start, span, -q * n)
    ceiling = mb.plane(-_UP, -H, ceiling_s, _CEILING)
    mb.quad(ceiling, start + H * _UP, span, -q * n)
    back = mb.plane(n, n @ a - q, wall_s, _WALL)
    mb.quad(back, start - q * n, span, H * _UP)
    end0 = mb.plane(e, e @ a + c0, wall_s, _WALL)
    mb.quad(end0, start, -q * n, H * _UP)
    end1 = mb.plane(-e, -(e @ a + c1), wall_s, _WALL)
    mb.quad(end1, start + span, -q * n, H * _UP)


def _build_furniture(mb: _MeshBuilder, boxes, heights, surfaces: list[int]) -> None:
    for corners, h, surface in zip(boxes, heights, surfaces):
        top = mb.plane(_UP, h, surface, _FURNITURE)
        mb.polygon(top, np.column_stack([corners, np.full(4, h)]))
        for k in range(4):
            p, q = corners[k], corners[(k + 1) % 4]
            edge = q - p
            out = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
            side = mb.plane(_lift(out), out @ p, surface, _FURNITURE)
            mb.quad(side, _lift(p), _lift(edge), h * _UP)


def generate_scene(rng: np.random.Generator, config: RoomConfig = RoomConfig()) -> Scene:
    """Draw one room from ``rng`` (see the module docstring); the same generator state and config give
    the same bytes. Takes about a millisecond."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(config, RoomConfig):
        raise ValueError(f"config: expected a RoomConfig, got {type(config).__name__}")
    ring, notch, H, light_xy = _room_outline(rng, config)
    walls = _walls(ring)
    _place_doors(rng, walls, H, config)
    _place_windows(rng, walls, H, config)
    boxes, heights, fkinds = _place_furniture(rng, ring, notch, walls, H, config)

    surfaces = _Surfaces(rng, config)
    floor_s, ceiling_s = surfaces.new("floor"), surfaces.new("ceiling")
    paint = surfaces.new("wall")
    wall_surface = [paint] * len(walls)
    if rng.random() >= config.shared_wall_paint_probability:
        wall_surface[int(rng.integers(len(walls)))] = surfaces.new("wall")
    window_s = surfaces.new("window")
    corridor_s = (surfaces.new("floor"), surfaces.new("wall"), ceiling_s)
    furniture_s = []
    for _ in range(len(boxes)):
        if furniture_s and rng.random() < 0.3:  # same material as an earlier piece
            furniture_s.append(furniture_s[int(rng.integers(len(furniture_s)))])
        else:
            furniture_s.append(surfaces.new("furniture"))

    mb = _MeshBuilder()
    tris = _fan_triangles(ring)
    floor = mb.plane(_UP, 0.0, floor_s, _FLOOR)
    mb.mesh(floor, np.column_stack([ring, np.zeros(len(ring))]), tris)
    ceiling = mb.plane(-_UP, -H, ceiling_s, _CEILING)
    mb.mesh(ceiling, np.column_stack([ring, np.full(len(ring), H)]), tris[:, ::-1])
    _build_walls(mb, walls, H, wall_surface, window_s, corridor_s)
    _build_furniture(mb, boxes, heights, furniture_s)

    vertices, triangles = mb.welded()
    # Number the surfaces that some plane uses 0, 1, ... in order of creation.
    used, plane_surface = np.unique(np.array(mb.surface), return_inverse=True)
    return Scene(
        plane_normals=np.array(mb.normals),
        plane_offsets=np.array(mb.offsets),
        plane_surface=plane_surface,
        plane_kind=np.array(mb.kind),
        plane_richness=np.array(surfaces.richness)[used][plane_surface],
        plane_texture_seed=np.array(surfaces.seed, dtype=np.int64)[used][plane_surface],
        plane_pattern=np.array(surfaces.pattern)[used][plane_surface],
        vertices=vertices,
        triangles=triangles,
        triangle_plane=np.concatenate(mb.triangle_plane),
        footprint=ring,
        ceiling_height=H,
        furniture_boxes=boxes,
        furniture_heights=heights,
        furniture_kind=fkinds,
        light_position=np.array([light_xy[0], light_xy[1], H - 0.3]),
    )
