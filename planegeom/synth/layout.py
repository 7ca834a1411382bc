"""Room layout: footprint, walls, doors, windows, furniture and surface appearance, drawn from an rng,
then meshed (``planegeom.synth.mesh``) into a ``Scene``.

Convention and layout rules: ``planegeom.synth.scene``. Lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import room_mesh
from .scene import RoomConfig, Scene, _polygon_area
from .textures import PATTERNS

__all__ = ["generate_scene"]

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

    mb, vertices, triangles = room_mesh(ring, H, walls, boxes, heights, floor_s, ceiling_s, wall_surface, window_s,
                                        corridor_s, furniture_s)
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
