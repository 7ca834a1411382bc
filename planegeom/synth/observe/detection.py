"""Seeded plane-detector model: ground-truth planes of one view in, simulated detections out.

Model, per view (every step draws from the caller's generator, in this order):

1. *Misses*: each GT plane is dropped independently with probability ``miss_rate``.
2. *Spurious planes*: their number is Poisson(``spurious_rate``). Each is a random plane with
   probability ``spurious_random_fraction``, otherwise a *fragment* of a GT plane of the view chosen
   uniformly (missed or not: a detector can return a piece of a plane it otherwise missed). A view
   without GT planes only gets random spurious planes.

   * A fragment starts from its parent's GT parameters, perturbed like a detection (step 3) and
     then once more by ``fragment_normal_noise_deg`` / ``fragment_offset_noise_m`` (the piece's own
     fitting error; same normal-noise convention). Its mask is the part of the parent's GT mask on
     one side of a line through a uniformly drawn pixel of that mask, at a uniform angle (the drawn
     pixel is kept, so a non-empty parent mask gives a non-empty piece; the piece overlaps the
     parent's own detection, as duplicate and over-segmented detections do).
   * A random plane has a normal uniform over the half-sphere ``n_z > 0`` (so it crosses the optical
     axis in front of the camera, at depth d / n_z) and an offset uniform in
     ``random_offset_range_m``; its mask is an axis-aligned rectangle with sides uniform in
     [1/8, 1/3] of the image's and a uniform position.

3. *Noise* on every kept GT plane: the normal is rotated about a uniformly random axis orthogonal
   to it (``perturb_normals``) and the offset gets N(0, ``offset_noise_m``^2), then is clipped to at
   least ``min_offset_m`` so that it stays positive.
4. *Order*: detections are shuffled by a uniform permutation when ``shuffle`` (a detector's output
   order says nothing about the GT order); ``source`` follows the permutation. Masks are drawn
   last, so the planes, their order and ``source`` are the same whether or not masks are given.

Normal noise convention (``normal_noise_convention``): "per-axis" (default) draws the tangent
perturbation as a 2-D isotropic Gaussian with std sigma_n per tangent axis (the paper's "Gaussian
noise with standard deviation sigma_n on the normal", tab:plane_noise_ab), so the angular error is
Rayleigh(sigma_n): mean sigma_n sqrt(pi / 2) ~ 1.25 sigma_n, median sigma_n sqrt(2 ln 2) ~ 1.18
sigma_n. "mean-angle" rescales it so that the *mean* angular error equals sigma_n.

Convention: planes in the view's OpenCV camera frame, unit normal n and offset d > 0 with n . X = d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import validate
from ...planes import PlaneSet
from . import _knobs

__all__ = [
    "DETECTION_PRESETS",
    "NORMAL_NOISE_CONVENTIONS",
    "DetectionModel",
    "Detections",
    "perturb_normals",
    "perturb_offsets",
]

NORMAL_NOISE_CONVENTIONS = ("per-axis", "mean-angle")

#: Rayleigh mean / scale: a 2-D isotropic Gaussian with per-axis std s has mean norm s sqrt(pi / 2).
_RAYLEIGH_MEAN = float(np.sqrt(np.pi / 2.0))


def perturb_normals(normals, sigma_deg: float, rng, *, convention: str = "per-axis") -> np.ndarray:
    """Rotate each unit normal (..., 3) about a uniformly random axis orthogonal to it; returns (..., 3).

    With the tangent vector ``v = g - (g . n) n``, ``g ~ N(0, s^2 I_3)`` (two i.i.d. N(0, s^2)
    components in the tangent plane), the result is the exponential map of the sphere at n,
    ``cos|v| n + sin|v| v / |v|``: n rotated by the Rayleigh(s) angle |v| about the axis ``n x v``.
    ``s = sigma_deg`` for convention "per-axis" and ``s = sigma_deg / sqrt(pi / 2)`` for "mean-angle"
    (mean angle sigma_deg). sigma_deg = 0 returns a copy of the input (and draws nothing).
    """
    n = np.asarray(normals, dtype=np.float64)
    sigma = _knobs.nonneg(sigma_deg, "sigma_deg")
    _knobs.generator(rng)
    if convention not in NORMAL_NOISE_CONVENTIONS:
        raise ValueError(f"convention: expected one of {NORMAL_NOISE_CONVENTIONS}, got {convention!r}")
    if sigma == 0.0:
        return n.copy()
    s = np.radians(sigma) / (_RAYLEIGH_MEAN if convention == "mean-angle" else 1.0)
    g = rng.normal(0.0, s, n.shape)
    v = g - np.sum(g * n, axis=-1, keepdims=True) * n
    angle = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return _knobs.unit_normals(np.cos(angle) * n + np.sinc(angle / np.pi) * v)


def perturb_offsets(offsets, sigma_m: float, rng, *, min_offset_m: float) -> np.ndarray:
    """Offsets (...) plus N(0, sigma_m^2) noise, clipped below at ``min_offset_m`` (> 0) metres."""
    d = np.asarray(offsets, dtype=np.float64)
    sigma = _knobs.nonneg(sigma_m, "sigma_m")
    lo = _knobs.positive(min_offset_m, "min_offset_m")
    _knobs.generator(rng)
    if sigma == 0.0:
        return np.maximum(d, lo)
    return np.maximum(d + rng.normal(0.0, sigma, d.shape), lo)


@dataclass(frozen=True, eq=False)
class Detections:
    """What the simulated detector returns for one view.

    planes: the detected ``PlaneSet`` (M' planes; masks (M', H, W) when the GT planes had masks);
    source: (M',) int64, the GT plane index each detection came from, -1 for a spurious plane;
    parent: (M',) int64, the GT plane a detection shows: ``source`` for a true detection, the GT
    plane a fragment was cut from, -1 for a random plane (the appearance model gives a fragment its
    parent's look).
    """

    planes: PlaneSet
    source: np.ndarray
    parent: np.ndarray

    def __post_init__(self):
        if not isinstance(self.planes, PlaneSet) or self.planes.normals.ndim != 2:
            raise ValueError("planes: expected an unbatched PlaneSet")
        M = len(self.planes)
        for name in ("source", "parent"):
            a = _knobs.indices(getattr(self, name), name, low=-1)
            if a.shape != (M,):
                raise ValueError(f"{name}: expected shape ({M},) to match planes, got {a.shape}")
            a = a.copy()
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        true = self.source >= 0
        if np.any(self.parent[true] != self.source[true]):
            raise ValueError("parent: must equal source for every true detection (source >= 0)")
        if np.unique(self.source[true]).size != int(true.sum()):
            raise ValueError("source: a GT plane can give at most one true detection")

    def __len__(self) -> int:
        return len(self.planes)

    @property
    def spurious(self) -> np.ndarray:
        """(M',) bool, True for spurious detections (fragments and random planes)."""
        return self.source < 0


@dataclass(frozen=True)
class DetectionModel:
    """Knobs of the detector model (see the module docstring). Lengths in metres, angles in degrees.

    miss_rate: probability in [0, 1] that a GT plane is not detected; spurious_rate: mean number of
    spurious planes per view (Poisson); spurious_random_fraction: share of spurious planes that are
    random planes rather than fragments; offset_noise_m: sigma_d; normal_noise_deg: sigma_n, read
    according to normal_noise_convention ("per-axis" or "mean-angle"); fragment_normal_noise_deg,
    fragment_offset_noise_m: a fragment's extra perturbation; random_offset_range_m: (low, high)
    offsets of random planes; min_offset_m: the floor that keeps noisy offsets positive; shuffle:
    randomly permute the output.
    """

    miss_rate: float = 0.0
    spurious_rate: float = 0.0
    spurious_random_fraction: float = 0.25
    offset_noise_m: float = 0.0
    normal_noise_deg: float = 0.0
    normal_noise_convention: str = "per-axis"
    fragment_normal_noise_deg: float = 10.0
    fragment_offset_noise_m: float = 0.2
    random_offset_range_m: tuple[float, float] = (0.5, 5.0)
    min_offset_m: float = 0.05
    shuffle: bool = True

    def __post_init__(self):
        _knobs.probability(self.miss_rate, "miss_rate")
        _knobs.nonneg(self.spurious_rate, "spurious_rate")
        _knobs.probability(self.spurious_random_fraction, "spurious_random_fraction")
        for name in ("offset_noise_m", "normal_noise_deg", "fragment_normal_noise_deg", "fragment_offset_noise_m"):
            _knobs.nonneg(getattr(self, name), name)
        if self.normal_noise_convention not in NORMAL_NOISE_CONVENTIONS:
            raise ValueError(f"normal_noise_convention: expected one of {NORMAL_NOISE_CONVENTIONS}, "
                             f"got {self.normal_noise_convention!r}")
        rng_ = self.random_offset_range_m
        if not isinstance(rng_, tuple) or len(rng_) != 2:
            raise ValueError(f"random_offset_range_m: expected a tuple (low, high), got {rng_!r}")
        lo, hi = (_knobs.positive(x, "random_offset_range_m") for x in rng_)
        if lo >= hi:
            raise ValueError(f"random_offset_range_m: expected low < high, got {rng_}")
        _knobs.positive(self.min_offset_m, "min_offset_m")
        if not isinstance(self.shuffle, bool):
            raise ValueError(f"shuffle: expected a bool, got {self.shuffle!r}")

    @classmethod
    def preset(cls, name: str) -> DetectionModel:
        """The paper's plane-noise ablation levels (tab:plane_noise_ab), see ``DETECTION_PRESETS``."""
        if name not in DETECTION_PRESETS:
            raise ValueError(f"name: expected one of {sorted(DETECTION_PRESETS)}, got {name!r}")
        return DETECTION_PRESETS[name]

    def detect(self, planes: PlaneSet, rng) -> Detections:
        """Simulated detections of one view's GT planes (an unbatched ``PlaneSet`` of M planes).

        Masks (M, H, W), when present, are carried by true detections and synthesised for spurious
        ones; embeddings are not carried (the appearance model makes them). Same generator state and
        inputs give the same bytes.
        """
        return self.detect_many([planes], rng)[0]

    def detect_many(self, views, rng) -> list[Detections]:
        """``detect`` of several views [PlaneSet, ...] from one generator: each step of the model draws
        for all views at once, in view order (the permutations of all views, then the masks of all
        views), so a list of one view gives ``detect``'s bytes."""
        views = list(views)
        for i, planes in enumerate(views):
            if not isinstance(planes, PlaneSet) or planes.normals.ndim != 2:
                raise ValueError(f"planes: expected an unbatched PlaneSet, got {type(planes).__name__} (view {i})")
        _knobs.generator(rng)
        V = len(views)
        if V == 0:
            return []
        M = np.array([len(p) for p in views])
        start = np.concatenate([[0], np.cumsum(M)])          # view v's GT planes: start[v] .. start[v + 1] - 1
        gt_view = np.repeat(np.arange(V), M)
        kept = np.flatnonzero(rng.random(start[-1]) >= self.miss_rate)          # indices into all GT planes
        n_spur = rng.poisson(self.spurious_rate, V) if self.spurious_rate > 0 else np.zeros(V, np.int64)
        spur_view = np.repeat(np.arange(V), n_spur)
        is_random = np.ones(spur_view.size, bool)         # a view without GT planes only gets random planes
        with_gt = M[spur_view] > 0
        is_random[with_gt] = rng.random(int(with_gt.sum())) < self.spurious_random_fraction
        frag_view = spur_view[~is_random]
        frag_parent = start[frag_view] + (rng.integers(0, M[frag_view]) if frag_view.size else 0)
        n_frag = np.bincount(frag_view, minlength=V)
        n_rand = n_spur - n_frag

        # True detections then fragments of each view, views in order: they share the detection noise,
        # and fragments get their own on top.
        rows = np.concatenate([kept, frag_parent])
        row_view = np.concatenate([gt_view[kept], frag_view])
        row_frag = np.concatenate([np.zeros(kept.size, bool), np.ones(frag_parent.size, bool)])
        by_view = np.lexsort((row_frag, row_view))     # stable: each group keeps its order
        rows, row_view, row_frag = rows[by_view], row_view[by_view], row_frag[by_view]
        gt_normals = np.concatenate([p.normals for p in views])
        gt_offsets = np.concatenate([p.offsets for p in views])
        normals = perturb_normals(gt_normals[rows], self.normal_noise_deg, rng, convention=self.normal_noise_convention)
        offsets = perturb_offsets(gt_offsets[rows], self.offset_noise_m, rng, min_offset_m=self.min_offset_m)
        if frag_parent.size:
            normals[row_frag] = perturb_normals(normals[row_frag], self.fragment_normal_noise_deg, rng,
                                                convention=self.normal_noise_convention)
            offsets[row_frag] = perturb_offsets(offsets[row_frag], self.fragment_offset_noise_m, rng,
                                                min_offset_m=self.min_offset_m)
        rand_n, rand_d = self._random_planes(int(n_rand.sum()), rng)

        row_start = np.searchsorted(row_view, np.arange(V + 1))
        rand_start = np.concatenate([[0], np.cumsum(n_rand)])
        out = []
        for v in range(V):
            r, q = slice(row_start[v], row_start[v + 1]), slice(rand_start[v], rand_start[v + 1])
            true_v = rows[r][~row_frag[r]] - start[v]
            frag_v = rows[r][row_frag[r]] - start[v]
            out.append((np.concatenate([normals[r], rand_n[q]]), np.concatenate([offsets[r], rand_d[q]]),
                        np.concatenate([true_v, np.full(n_spur[v], -1, np.int64)]),
                        np.concatenate([true_v, frag_v, np.full(n_rand[v], -1, np.int64)]), frag_v))
        # The orders are drawn before the masks, so the planes are the same with or without masks.
        orders = [rng.permutation(o[2].size) if self.shuffle else np.arange(o[2].size) for o in out]
        dets = []
        for planes, (n, d, source, parent, frag_v), order in zip(views, out, orders):
            masks = None if planes.masks is None else self._masks(planes.masks, parent, frag_v.size, rng)[order]
            # Unit normals (perturbed unit normals, renormalised), offsets >= min_offset_m > 0, indices by
            # construction: the outputs need no second check.
            dets.append(validate.unchecked(Detections, planes=PlaneSet.trusted(n[order], d[order], masks),
                                          source=source[order], parent=parent[order]))
        return dets

    @staticmethod
    def _masks(gt_masks: np.ndarray, parent: np.ndarray, n_frag: int, rng) -> np.ndarray:
        """Masks (M', H, W) of one view's detections before shuffling: true detections carry their GT
        mask, fragments cut their parent's, random planes get rectangles (drawn in that order)."""
        H, W = gt_masks.shape[1:]
        n_true = int(np.count_nonzero(parent >= 0)) - n_frag
        masks = np.empty((parent.size, H, W), dtype=bool)
        masks[:n_true] = gt_masks[parent[:n_true]]
        for k in range(n_true, n_true + n_frag):
            masks[k] = _fragment_mask(gt_masks[parent[k]], rng)
        for k in range(n_true + n_frag, parent.size):
            masks[k] = _rectangle_mask(H, W, rng)
        return masks

    def _random_planes(self, k: int, rng) -> tuple[np.ndarray, np.ndarray]:
        if k == 0:
            return np.zeros((0, 3)), np.zeros(0)
        n = _knobs.unit_normals(rng.standard_normal((k, 3)))
        n[:, 2] = np.abs(n[:, 2])
        lo, hi = self.random_offset_range_m
        return n, rng.uniform(lo, hi, k)


def _fragment_mask(parent: np.ndarray, rng) -> np.ndarray:
    """The part of ``parent`` (H, W) bool on one side of a random line through one of its pixels (the
    k-th in row-major order, k uniform)."""
    from .. import _compiled  # imports numba on first use
    count = int(np.count_nonzero(parent))
    if count == 0:
        return np.zeros_like(parent)
    k = rng.integers(count)
    phi = rng.uniform(0.0, 2.0 * np.pi)
    out = np.empty_like(parent)
    _compiled.fragment_mask(np.ascontiguousarray(parent), int(k), float(np.cos(phi)), float(np.sin(phi)), out)
    return out


def _rectangle_mask(H: int, W: int, rng) -> np.ndarray:
    h = max(1, round(rng.uniform(1 / 8, 1 / 3) * H))
    w = max(1, round(rng.uniform(1 / 8, 1 / 3) * W))
    y = rng.integers(0, H - h + 1)
    x = rng.integers(0, W - w + 1)
    out = np.zeros((H, W), dtype=bool)
    out[y : y + h, x : x + w] = True
    return out


#: The plane-noise levels of the paper's ablation (tab:plane_noise_ab): Gaussian offset noise 0 / 0.1 /
#: 0.2 / 0.3 m and normal noise 0 / 5 / 10 / 15 degrees (per tangent axis), on GT planes (no misses,
#: no spurious planes), as the paper perturbs GT plane parameters of both views.
DETECTION_PRESETS = {
    "gt": DetectionModel(),
    "0.1m-5deg": DetectionModel(offset_noise_m=0.1, normal_noise_deg=5.0),
    "0.2m-10deg": DetectionModel(offset_noise_m=0.2, normal_noise_deg=10.0),
    "0.3m-15deg": DetectionModel(offset_noise_m=0.3, normal_noise_deg=15.0),
}
