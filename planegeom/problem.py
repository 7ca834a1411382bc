"""What a refiner sees and what it returns: ``PairProblem`` and ``RefineResult``.

Convention: OpenCV camera frames, metres; the initial and the returned poses are ``cam2_from_cam1``.
Ground truth never travels inside a ``PairProblem``; benchmarks keep it beside the problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import validate
from .camera import MP3D_K
from .planes import PlaneSet
from .pose import Pose
from .templates import TEMPLATE_SETS

__all__ = ["PairProblem", "RefineResult", "pad_problems"]

@dataclass(frozen=True, eq=False)
class PairProblem:
    """One view pair as a refiner sees it.

    planes1, planes2: the detected planes of views 1 and 2 (unbatched ``PlaneSet``s, M1 and M2 planes);
    matches: (M, 2) int candidate correspondences (row i pairs planes1[matches[i, 0]] with
    planes2[matches[i, 1]]), possibly wrong, possibly none; initial: the initial pose
    ``cam2_from_cam1``; K: (3, 3) intrinsics of both views (default ``MP3D_K``); image1, image2:
    optional (H, W) or (H, W, 3) uint8 images for pixel-based refiners; match_scores: optional (M,)
    matcher confidences in [0, 1]; template_probs: optional (rotation (32,), translation (32,))
    probabilities of a pose classifier over the k-means templates ``planegeom.load_templates(
    template_set)`` (SparsePlanes' camera head; each sums to 1); template_set: "mp3d" or "scannet".
    """

    planes1: PlaneSet
    planes2: PlaneSet
    matches: np.ndarray
    initial: Pose
    K: np.ndarray = field(default_factory=lambda: MP3D_K.copy())
    image1: np.ndarray | None = None
    image2: np.ndarray | None = None
    match_scores: np.ndarray | None = None
    template_probs: tuple[np.ndarray, np.ndarray] | None = None
    template_set: str = "mp3d"

    def __post_init__(self):
        for name in ("planes1", "planes2"):
            ps = getattr(self, name)
            if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
                raise ValueError(f"{name}: expected an unbatched PlaneSet, got {type(ps).__name__}")
        if not isinstance(self.initial, Pose) or self.initial.shape != ():
            raise ValueError("initial: expected an unbatched Pose")
        m = np.asarray(self.matches)
        if m.size == 0:
            m = np.zeros((0, 2), dtype=np.int64)
        if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2:
            raise ValueError(f"matches: expected an integer array (M, 2), got {m.dtype} {m.shape}")
        for col, name in ((0, "planes1"), (1, "planes2")):
            n = len(getattr(self, name))
            if m.size and (m[:, col].min() < 0 or m[:, col].max() >= n):
                raise ValueError(f"matches: column {col} indexes {name} ({n} planes) out of range")
        m = np.array(m, dtype=np.int64)
        m.flags.writeable = False
        object.__setattr__(self, "matches", m)
        K = validate.intrinsics(self.K, "K")
        object.__setattr__(self, "K", K)
        for name in ("image1", "image2"):
            img = getattr(self, name)
            if img is not None:
                img = np.asarray(img)
                if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
                    raise ValueError(f"{name}: expected a uint8 image (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
        if self.match_scores is not None:
            s = validate.as_float(self.match_scores, "match_scores")
            if s.shape != (m.shape[0],) or np.any((s < 0) | (s > 1)):
                raise ValueError(f"match_scores: expected {m.shape[0]} values in [0, 1], got shape {s.shape}")
            object.__setattr__(self, "match_scores", s)
        if self.template_set not in TEMPLATE_SETS:
            raise ValueError(f"template_set: expected one of {TEMPLATE_SETS}, got {self.template_set!r}")
        if self.template_probs is not None:
            if not isinstance(self.template_probs, tuple) or len(self.template_probs) != 2:
                raise ValueError("template_probs: expected a tuple (rotation_probs, translation_probs)")
            probs = []
            for p, part in zip(self.template_probs, ("rotation", "translation")):
                p = validate.as_float(p, "template_probs")
                if p.shape != (32,) or np.any(p < 0) or abs(p.sum() - 1.0) > 1e-6:
                    raise ValueError(f"template_probs: the {part} probabilities must be 32 non-negative values summing to 1, "
                                     f"got shape {p.shape}, sum {p.sum():.6g}")
                probs.append(p)
            object.__setattr__(self, "template_probs", tuple(probs))

    @classmethod
    def trusted(cls, **fields) -> "PairProblem":
        """A PairProblem from fields the caller computed and guarantees valid (every field given, arrays
        of the documented dtypes and shapes), made read-only in place: no checks, no copies. For
        generators of many problems (``planegeom.synth``); anything read from outside goes through the
        checked constructor."""
        missing = [f for f in cls.__dataclass_fields__ if f not in fields]
        if missing:
            raise ValueError(f"fields: PairProblem.trusted needs every field, missing {missing}")
        return validate.unchecked(cls, **fields)

    @property
    def num_matches(self) -> int:
        return int(self.matches.shape[0])

    def correspondences(self):
        """(n1 (M, 3), d1 (M,), n2 (M, 3), d2 (M,)) of the candidate matches, in match order."""
        i, j = self.matches[:, 0], self.matches[:, 1]
        return self.planes1.normals[i], self.planes1.offsets[i], self.planes2.normals[j], self.planes2.offsets[j]


def pad_problems(problems):
    """Stack the correspondences of several problems, padded to the largest M.

    Returns (R0 (B, 3, 3), t0 (B, 3), n1 (B, M, 3), d1 (B, M), n2, d2, valid (B, M)); padding rows
    hold the plane z = 1 and are marked invalid.
    """
    problems = list(problems)
    for i, p in enumerate(problems):
        if not isinstance(p, PairProblem):
            raise ValueError(f"problems: item {i} is a {type(p).__name__}, not a PairProblem")
    B = len(problems)
    M = max((p.num_matches for p in problems), default=0)
    n1 = np.tile(validate.PLANE_FILL["normal"], (B, M, 1))
    n2 = n1.copy()
    d1 = np.full((B, M), validate.PLANE_FILL["offset"])
    d2 = d1.copy()
    valid = np.zeros((B, M), bool)
    for b, p in enumerate(problems):
        m = p.num_matches
        n1[b, :m], d1[b, :m], n2[b, :m], d2[b, :m] = p.correspondences()
        valid[b, :m] = True
    R0 = np.stack([p.initial.R for p in problems]) if B else np.zeros((0, 3, 3))
    t0 = np.stack([p.initial.t for p in problems]) if B else np.zeros((0, 3))
    return R0, t0, n1, d1, n2, d2, valid


@dataclass(frozen=True, eq=False)
class RefineResult:
    """A refiner's answer for one problem.

    pose: the estimated ``cam2_from_cam1``; hypotheses: the candidate poses (batched ``Pose``) when
    the method has them; scores: (rotation scores, translation scores) of the hypotheses, or None;
    inliers: (M,) bool over the problem's matches, or None; matches: (K, 2) int correspondences the
    method chose itself (e.g. SparsePlanes' Hungarian assignment), or None; iterations: solver iterations (0 for
    closed forms); status: "ok" or a short reason (e.g. "no-matches", "degenerate"); wall_time_s:
    this problem's share of the batch time.
    """

    pose: Pose
    hypotheses: Pose | None = None
    scores: tuple[np.ndarray, np.ndarray] | None = None
    inliers: np.ndarray | None = None
    matches: np.ndarray | None = None
    iterations: int = 0
    status: str = "ok"
    wall_time_s: float = 0.0
