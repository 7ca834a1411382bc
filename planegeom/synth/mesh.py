"""Mesh assembly of a room: plane instances and their triangles, welded so that ray tests are watertight.

Each wall is cut on one grid through its openings' edges, so that neighbouring faces share whole edges
(no T-junctions inside a wall), and coincident vertices are welded: float32 ray tests are watertight
only along shared edges. Convention: ``planegeom.synth.scene``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .scene import _CEILING, _FLOOR, _FURNITURE, _WALL, _polygon_area

if TYPE_CHECKING:
    from .layout import _Opening, _Wall

__all__ = ["room_mesh"]

_WELD_M = 1e-7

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


def room_mesh(ring, H: float, walls, boxes, heights, floor_s: int, ceiling_s: int, wall_surface: list[int],
              window_s: int, corridor_s: tuple[int, int, int], furniture_s: list[int]):
    """The planes and welded triangles of a room (``generate_scene``'s layout and surfaces):
    (builder with the plane lists, vertices (V, 3), triangles (T, 3))."""
    mb = _MeshBuilder()
    tris = _fan_triangles(ring)
    floor = mb.plane(_UP, 0.0, floor_s, _FLOOR)
    mb.mesh(floor, np.column_stack([ring, np.zeros(len(ring))]), tris)
    ceiling = mb.plane(-_UP, -H, ceiling_s, _CEILING)
    mb.mesh(ceiling, np.column_stack([ring, np.full(len(ring), H)]), tris[:, ::-1])
    _build_walls(mb, walls, H, wall_surface, window_s, corridor_s)
    _build_furniture(mb, boxes, heights, furniture_s)

    vertices, triangles = mb.welded()
    return mb, vertices, triangles
