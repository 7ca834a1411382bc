"""Procedural surface textures and Lambertian shading for the synthetic RGB renderer.

A texture is a function of the 2D coordinates (u, v) of a surface point in its plane's own frame
(``plane_axes``), in metres, so the same surface point has the same colour from every view, and
coplanar instances with the same seed continue each other's texture. Each texture is generated from
its seed as a periodic tile of ``TILE_TEXELS`` x ``TILE_TEXELS`` texels at ``TEXELS_PER_METRE``
(a 5.3 m period), then sampled bilinearly with wrap-around; its richness r in [0, 1] mixes the plain
paint colour (r = 0: a uniform colour, no keypoints) with the full pattern (r = 1):
``colour = paint + r (pattern - paint)``.

Patterns (``PATTERNS``): "noise" (multi-octave value noise: wallpaper, carpet, fabric, the view
through a window), "wood" (planks with grain, seams and butt joints), "tiles" (square tiles with
grout and per-tile shade), "bricks" (running bond with mortar), "posters" (plain paint carrying
framed, high-contrast pictures at 1.3-1.7 m above the floor; meant for walls, whose v is the height).

Shading (``lambert_shading``) is view-independent: ambient light, a hemisphere "sky" light from a
fixed direction and diffuse light from one point light with a soft distance falloff, so plane
boundaries show as steps in brightness while a plain plane stays smooth.

Convention: world frame z up, metres; normals point towards the visible side (``planegeom.scenes``).
Colours are RGB in [0, 1] (uint8 texels / 255). OpenCV is imported only where textures are built or
sampled. Reference: DESIGN.md, "Synthetic sparse-view data".
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from .. import validate

__all__ = [
    "AMBIENT", "DIFFUSE", "FALLOFF_M", "PATTERNS", "SKY", "SKY_DIRECTION", "TEXELS_PER_METRE", "TILE_TEXELS",
    "Texture", "lambert_shading", "make_texture", "plane_axes", "surface_coordinates",
]

PATTERNS = ("noise", "wood", "tiles", "bricks", "posters")
TILE_TEXELS = 512
TEXELS_PER_METRE = 96.0
_REMAP_WIDTH = 4096  # cv2.remap needs both map dimensions below 32767


def plane_axes(normals) -> tuple[np.ndarray, np.ndarray]:
    """In-plane orthonormal axes (e1, e2), each (..., 3), of planes with unit normals (..., 3).

    Non-horizontal planes (|n_z| <= 0.9): e2 is the up direction projected into the plane and
    e1 = e2 x n (to the right, seen from the visible side); horizontal planes: e1 = x and e2 = n x e1.
    (e1, e2, n) is right-handed.
    """
    n = validate.unit_vectors(normals, "normals")
    horizontal = np.abs(n[..., 2]) > 0.9
    up = np.array([0.0, 0.0, 1.0])
    e2_wall = up - n * n[..., 2:3]
    e2_wall /= np.maximum(np.linalg.norm(e2_wall, axis=-1, keepdims=True), 1e-12)
    e1_wall = np.cross(e2_wall, n)
    e1_flat = np.broadcast_to(np.array([1.0, 0.0, 0.0]), n.shape) - n * n[..., 0:1]
    e1_flat /= np.maximum(np.linalg.norm(e1_flat, axis=-1, keepdims=True), 1e-12)
    e2_flat = np.cross(n, e1_flat)
    e1 = np.where(horizontal[..., None], e1_flat, e1_wall)
    e2 = np.where(horizontal[..., None], e2_flat, e2_wall)
    return e1, e2


def surface_coordinates(points, normals) -> np.ndarray:
    """(..., 2) coordinates (u, v) = (X . e1, X . e2) in metres of points (..., 3) on planes with unit
    normals (..., 3), in the axes of ``plane_axes``; coplanar planes share them."""
    X = validate.as_float(points, "points", trailing=(3,))
    e1, e2 = plane_axes(normals)
    return np.stack([np.einsum("...i,...i->...", X, e1), np.einsum("...i,...i->...", X, e2)], axis=-1)


@dataclass(frozen=True, eq=False)
class Texture:
    """A periodic texture: tile (S, S, 3) uint8 RGB texels (S = 1 for plain paint) at
    ``texels_per_metre``; texel (i, j) is centred at (u, v) = ((j + 0.5), (i + 0.5)) / texels_per_metre."""

    tile: np.ndarray
    texels_per_metre: float = TEXELS_PER_METRE

    def __post_init__(self):
        tile = np.asarray(self.tile)
        if tile.dtype != np.uint8 or tile.ndim != 3 or tile.shape[2] != 3 or tile.shape[0] != tile.shape[1]:
            raise ValueError(f"tile: expected a square uint8 RGB tile (S, S, 3), got {tile.dtype} {tile.shape}")
        validate.finite_scalar(self.texels_per_metre, "texels_per_metre", positive_only=True)
        tile = tile.copy()
        tile.flags.writeable = False
        object.__setattr__(self, "tile", tile)

    def sample(self, uv) -> np.ndarray:
        """Colours (..., 3) in [0, 1] at surface coordinates uv (..., 2) in metres (bilinear, wrapping)."""
        uv = validate.as_float(uv, "uv", trailing=(2,))
        flat = uv.reshape(-1, 2)
        return (self.texels(flat[:, 0], flat[:, 1]) / 255.0).reshape(uv.shape[:-1] + (3,))

    def texels(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 interpolated texels at coordinates u, v (N,) float64 metres; the renderer's fast
        path, inputs are not checked (``sample`` checks them)."""
        N, S = len(u), self.tile.shape[0]
        if S == 1:
            return np.broadcast_to(self.tile[0, 0], (N, 3))
        import cv2

        rows = max(1, -(-N // _REMAP_WIDTH))
        maps = np.zeros((2, rows * _REMAP_WIDTH), dtype=np.float32)
        # Reduce modulo the period in float64 first, so float32 keeps sub-texel precision far from the origin.
        scale = self.texels_per_metre
        maps[0, :N] = np.mod(u * scale - 0.5, S)
        maps[1, :N] = np.mod(v * scale - 0.5, S)
        out = cv2.remap(self.tile, maps[0].reshape(rows, -1), maps[1].reshape(rows, -1), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP)
        return out.reshape(-1, 3)[:N]


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0)), dtype=np.float32)


def _periodic_resize(grid: np.ndarray, height: int, width: int) -> np.ndarray:
    """Cubic upsampling of a periodic grid (h, w) to (height, width), integer factors; the result is periodic."""
    import cv2

    h, w = grid.shape
    ky, kx = height // h, width // w
    up = cv2.resize(np.pad(grid, 2, mode="wrap"), ((w + 4) * kx, (h + 4) * ky), interpolation=cv2.INTER_CUBIC)
    # Pixel centres map exactly, so this crop sees only wrapped copies of the grid and tiles seamlessly.
    return up[2 * ky: 2 * ky + height, 2 * kx: 2 * kx + width]


def _fbm(rng, size: int, cells: int, octaves: int, *, persistence: float, stretch: int = 1) -> np.ndarray:
    """(size, size) float32 periodic noise with zero mean and unit std: ``octaves`` layers of random
    values on grids from ``cells`` cells per period, doubling, weighted ``persistence**octave`` and
    summed coarse to fine by repeated cubic upsampling; ``stretch`` > 1 makes features that many times
    longer along x than along y."""
    cy, cx = cells, max(1, cells // stretch)
    total = rng.standard_normal((cy, cx)).astype(np.float32)
    for o in range(1, octaves):
        ny, nx = min(2 * cy, size), min(2 * cx, size)
        total = _periodic_resize(total, ny, nx) + np.float32(persistence**o) * rng.standard_normal((ny, nx)).astype(np.float32)
        cy, cx = ny, nx
    total = _periodic_resize(total, size, size)
    return (total - total.mean()) / max(float(total.std()), 1e-6)


def _lerp(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    return a + (b - a) * p[..., None]


# Each pattern is a paint colour (drawn first, from the texture's rng) and a pattern image (S, S, 3) built
# on it; c (S,) are the texel-centre coordinates of the rows and of the columns.

def _noise_paint(rng):
    return _hsv(rng.random(), rng.uniform(0.05, 0.35), rng.uniform(0.65, 0.95))


def _luma(rgb: np.ndarray) -> float:
    return float(rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32))


def _noise(rng, paint, S, c):
    h = colorsys.rgb_to_hsv(*paint)[0]
    other = _hsv(h + rng.uniform(0.05, 0.5), rng.uniform(0.2, 0.6), 1.0)
    other *= np.float32(_luma(paint) * rng.uniform(0.25, 0.45) / _luma(other))  # a clear brightness contrast
    # Nearly equal octave weights and a soft threshold give blob-like detail at every scale (SIFT's food).
    p = 0.5 + 0.5 * np.tanh(1.2 * _fbm(rng, S, 8, 6, persistence=0.8))
    return _lerp(paint, other, p)


def _wood_paint(rng):
    return _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.7), rng.uniform(0.45, 0.8))


def _wood(rng, paint, S, c):
    dark = paint * np.float32(rng.uniform(0.45, 0.7))
    n_rows = int(rng.choice([24, 32, 40]))
    pos = c * np.float32(n_rows / S)                       # plank rows along v, as a 1-D function of the row
    row = np.floor(pos).astype(np.int64) % n_rows
    jitter = rng.uniform(0.85, 1.15, n_rows).astype(np.float32)
    phase = rng.random(n_rows).astype(np.float32)
    warp = _fbm(rng, S, 16, 3, persistence=0.6, stretch=8)
    grain = 0.5 + 0.5 * np.sin(np.float32(2 * np.pi) * ((pos * 3.0 + phase[row])[:, None] + 0.8 * warp))
    fine = 0.5 + 0.5 * np.tanh(1.2 * _fbm(rng, S, 32, 4, persistence=0.8, stretch=8))
    colour = _lerp(dark, paint, 0.6 * grain + 0.4 * fine) * jitter[row][:, None, None]
    plank = S / int(rng.choice([2, 3, 4]))
    joint_offset = rng.uniform(0, S, n_rows).astype(np.float32)
    seam = ((pos % 1.0) * (S / n_rows) < 1.2)[:, None] | (np.mod(c[None, :] + joint_offset[row][:, None], plank) < 1.5)
    colour[seam] = dark * 0.6
    return colour


def _tiles_paint(rng):
    return _hsv(rng.random(), rng.uniform(0.0, 0.3), rng.uniform(0.5, 0.9))


def _tiles(rng, paint, S, c):
    n = int(rng.choice([8, 16]))
    cell = S // n
    grout = rng.uniform(1.5, 3.0)
    grout_colour = paint * 0.55 if rng.random() < 0.5 else np.minimum(paint + 0.3, 1.0)
    shade = np.kron(rng.uniform(0.8, 1.2, (n, n)).astype(np.float32), np.ones((cell, cell), np.float32))
    marble = 1.0 + 0.15 * np.tanh(_fbm(rng, S, 16, 5, persistence=0.8))
    colour = paint * (shade * marble)[..., None]
    in_grout = np.mod(c, cell) < grout
    colour[in_grout[:, None] | in_grout[None, :]] = grout_colour
    return colour


def _bricks_paint(rng):
    if rng.random() < 0.7:
        return _hsv(rng.uniform(0.0, 0.07), rng.uniform(0.45, 0.7), rng.uniform(0.45, 0.7))
    return _hsv(rng.random(), rng.uniform(0.0, 0.15), rng.uniform(0.75, 0.95))  # painted brick


def _bricks(rng, paint, S, c):
    n_rows, n_per_row = 64, 24
    height, length = S / n_rows, S / n_per_row
    row = np.floor(c / height).astype(np.int64) % n_rows
    shifted = c[None, :] + ((row % 2) * np.float32(length / 2))[:, None]   # running bond: odd rows shifted
    col = np.floor(shifted / length).astype(np.int64) % n_per_row
    shade = rng.uniform(0.75, 1.2, (n_rows, n_per_row)).astype(np.float32)
    colour = paint * (shade[row[:, None], col] * (1.0 + 0.1 * _fbm(rng, S, 32, 4, persistence=0.6)))[..., None]
    mortar = (np.mod(c, height) < 1.2)[:, None] | (np.mod(shifted, length) < 1.2)
    colour[mortar] = _hsv(0.1, 0.05, rng.uniform(0.6, 0.85))
    return colour


def _posters_paint(rng):
    return _hsv(rng.random(), rng.uniform(0.0, 0.25), rng.uniform(0.6, 0.92))


def _posters(rng, paint, S, c):
    import cv2

    colour = np.broadcast_to(paint, (S, S, 3)).copy()
    detail = 0.5 + 0.5 * np.tanh(1.5 * _fbm(rng, S, 8, 6, persistence=0.85))
    slots = int(rng.integers(2, 5))
    slot, rho = S / slots, TEXELS_PER_METRE
    for k in range(slots):
        w = min(rng.uniform(0.5, 1.2) * rho, slot - 0.3 * rho)
        h = rng.uniform(0.6, 1.1) * rho
        cx = k * slot + rng.uniform(w / 2 + 0.1 * rho, slot - w / 2 - 0.1 * rho)
        cy = rng.uniform(1.3, 1.7) * rho
        c1 = _hsv(rng.random(), rng.uniform(0.5, 1.0), rng.uniform(0.6, 1.0))
        c2 = _hsv(rng.random(), rng.uniform(0.3, 1.0), rng.uniform(0.05, 0.5))
        # The poster's texel box (posters never wrap: slots split the period, rows stay below S).
        x0, x1 = int(np.ceil(cx - w / 2 - 0.5)), int(np.floor(cx + w / 2 - 0.5)) + 1
        y0, y1 = int(np.ceil(cy - h / 2 - 0.5)), int(np.floor(cy + h / 2 - 0.5)) + 1
        picture = _lerp(c1, c2, detail[y0:y1, x0:x1])
        for _ in range(12):  # a few bold shapes, as in a photograph or a print
            centre = (int(rng.uniform(0, x1 - x0)), int(rng.uniform(0, y1 - y0)))
            radius = int(rng.uniform(0.02, 0.12) * rho)
            cv2.circle(picture, centre, radius, _hsv(rng.random(), rng.uniform(0.3, 1.0), rng.uniform(0.1, 1.0)).tolist(), -1)
        frame = _hsv(rng.random(), 0.1, rng.uniform(0.05, 0.3))
        for edge in (np.s_[:3], np.s_[-3:], np.s_[:, :3], np.s_[:, -3:]):  # a 3-texel (3 cm) frame
            picture[edge] = frame
        colour[y0:y1, x0:x1] = picture
    return colour


_GENERATORS = {
    "noise": (_noise_paint, _noise), "wood": (_wood_paint, _wood), "tiles": (_tiles_paint, _tiles),
    "bricks": (_bricks_paint, _bricks), "posters": (_posters_paint, _posters),
}


def _to_uint8(colour: np.ndarray) -> np.ndarray:
    return np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)


def make_texture(pattern: int, seed: int, richness: float) -> Texture:
    """The texture of pattern code ``pattern`` (index into ``PATTERNS``), seed ``seed`` (>= 0) and
    richness in [0, 1]; deterministic (same arguments, same bytes). The paint colour depends on the
    pattern and seed only, so richness 0 gives the same colour as the pattern's paint. Plain textures
    are a single texel; others take about 10 ms to generate."""
    if isinstance(pattern, bool) or not isinstance(pattern, (int, np.integer)) or not 0 <= pattern < len(PATTERNS):
        raise ValueError(f"pattern: expected a code in [0, {len(PATTERNS)}), got {pattern!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    r = validate.finite_scalar(richness, "richness", nonneg=True)
    if r > 1:
        raise ValueError(f"richness: expected a value in [0, 1], got {r}")
    rng = np.random.default_rng([int(seed), int(pattern)])
    draw_paint, draw_pattern = _GENERATORS[PATTERNS[pattern]]
    paint = draw_paint(rng)
    if r == 0:
        return Texture(_to_uint8(paint).reshape(1, 1, 3))
    centres = np.arange(TILE_TEXELS, dtype=np.float32) + np.float32(0.5)  # texel centres, in texels
    colour = draw_pattern(rng, paint, TILE_TEXELS, centres)
    if r < 1:
        colour = paint + np.float32(r) * (colour - paint)
    return Texture(_to_uint8(colour))


#: Default shading: ambient term, sky term (a hemisphere light from ``SKY_DIRECTION``, which gives
#: differently oriented planes different brightness), diffuse gain of the point light, and the
#: distance (m) at which the point light's term halves.
AMBIENT, SKY, DIFFUSE, FALLOFF_M = 0.3, 0.3, 0.6, 5.0
SKY_DIRECTION = np.array([0.3, 0.55, 0.78]) / np.linalg.norm([0.3, 0.55, 0.78])


def lambert_shading(points, normals, light, *, ambient: float = AMBIENT, sky: float = SKY, diffuse: float = DIFFUSE,
                    falloff_m: float = FALLOFF_M) -> np.ndarray:
    """(...,) brightness factor of surface points (..., 3) with unit normals (..., 3) (towards the
    visible side) lit by a point light (3,): ``ambient + sky (1 + n . s) / 2 + diffuse max(0, n . l) /
    (1 + (dist / falloff_m)^2)``, s = ``SKY_DIRECTION``, l the unit direction to the light and dist its
    distance. Independent of the viewer."""
    X = validate.as_float(points, "points", trailing=(3,))
    n = validate.unit_vectors(normals, "normals")
    L = validate.as_float(light, "light")
    if L.shape != (3,):
        raise ValueError(f"light: expected shape (3,), got {L.shape}")
    n = np.broadcast_to(n, np.broadcast_shapes(n.shape, X.shape))
    return _shading(X, n, L, ambient, sky, diffuse, falloff_m)


def _shading(X: np.ndarray, n: np.ndarray, light: np.ndarray, ambient: float = AMBIENT, sky: float = SKY,
            diffuse: float = DIFFUSE, falloff_m: float = FALLOFF_M) -> np.ndarray:
    """``lambert_shading`` without input checks: X (..., 3) float64, n (3,) one normal or (..., 3)."""
    to_light = light - X
    dist = np.sqrt(np.einsum("...i,...i->...", to_light, to_light))
    np.maximum(dist, 1e-9, out=dist)
    cosine = (to_light @ n if n.ndim == 1 else np.einsum("...i,...i->...", to_light, n)) / dist
    np.maximum(cosine, 0.0, out=cosine)
    dist /= falloff_m
    return ambient + sky * 0.5 * (1.0 + n @ SKY_DIRECTION) + diffuse * cosine / (1.0 + dist * dist)
