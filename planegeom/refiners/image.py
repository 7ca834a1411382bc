"""The core's pixel-based refiners: Homo-Ref and Nume-Ref-I (paper section "NOPE-SAC VS. Other Pose
Refinement Methods", Eq. (21) ``eq:nume_ref_I``).

Both need the two images and full-resolution plane masks (``PairProblem.image1/image2``,
``planes1.masks/planes2.masks``; ValueError naming the missing one). Keypoint matches of each plane
correspondence come from ``planegeom.keypoints.plane_matches`` (SIFT inside the matched masks, ratio
test, MAGSAC++ homography); SIFT features are detected once per image through a ``FeatureCache``:
pass ``cache=`` to share one between refiners, otherwise each ``refine_batch`` call uses its own.

Convention: OpenCV camera frames, metres, poses ``cam2_from_cam1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..costs import plane_costs
from ..homography import SCALES, pose_from_homography
from ..keypoints import SiftOptions, FeatureCache, PlaneMatchOptions, plane_matches
from ..nume_ref_1 import NumeRef1Options, nume_ref_1
from ..pose import Pose
from ..problem import RefineResult
from ..rotations import project_to_so3
from . import Refiner, register

__all__ = ["ImageRefiner", "HomoRefOptions", "HomoRefRefiner", "NumeRef1RefinerOptions", "NumeRef1Refiner"]


class ImageRefiner(Refiner):
    """Base of the refiners that read pixels (and, by default, plane masks): ``cache`` (a
    ``FeatureCache`` or None, then one per ``refine_batch``) holds the SIFT features; subclasses
    implement ``_solve_one(problem, cache)``."""

    requires = frozenset({"images", "masks"})

    def __init__(self, options=None, *, cache: FeatureCache | None = None):
        super().__init__(options)
        if cache is not None and not isinstance(cache, FeatureCache):
            raise ValueError(f"cache: expected a FeatureCache or None, got {type(cache).__name__}")
        self.cache = cache

    def _solve(self, problems):
        cache = self.cache if self.cache is not None else FeatureCache()
        return [self._solve_one(p, cache) for p in problems]

    def _solve_one(self, problem, cache: FeatureCache) -> RefineResult:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class HomoRefOptions:
    """Options of Homo-Ref: keypoints: how each correspondence's matches and homography are found;
    scale: "initial" (translation length of the initial pose, the paper's protocol) or "offset"
    (the detected view-1 plane offset times the decomposed t / d)."""

    keypoints: PlaneMatchOptions = field(default_factory=PlaneMatchOptions)
    scale: str = "initial"

    def __post_init__(self):
        if not isinstance(self.keypoints, PlaneMatchOptions):
            raise ValueError(f"keypoints: expected PlaneMatchOptions, got {type(self.keypoints).__name__}")
        validate.option(self.scale, "scale", SCALES)


@register
class HomoRefRefiner(ImageRefiner):
    """Homo-Ref: one pose hypothesis per plane correspondence from its keypoint homography.

    For each correspondence with a homography (enough MAGSAC++ inliers), ``pose_from_homography``
    decomposes it and picks the solution by visibility and the detected normals; the hypothesis with
    the smallest summed plane-parameter distance over all correspondences (the translation cost of
    ``plane_costs``, the paper's d_par) is returned, with all hypotheses (in the order of the
    correspondences that had a homography). Without any homography the initial pose is returned with
    status "no-homography" ("no-matches" when M = 0). The translation's length is the initial one
    (scale "initial") or comes from the detected plane offset (scale "offset").
    """

    name = "homo-ref"
    Options = HomoRefOptions

    def _solve_one(self, problem, cache):
        matches = plane_matches(problem, self.options.keypoints, cache, refiner=self.name)
        if problem.num_matches == 0:
            return RefineResult(problem.initial, status="no-matches")
        n1, d1, n2, d2 = problem.correspondences()
        Rs, ts = [], []
        for j, m in enumerate(matches):
            if m.homography is None:
                continue
            R, t = pose_from_homography(m.homography, m.points1, problem.K, n1[j], d1[j], problem.initial.t,
                                        n2=n2[j], scale=self.options.scale)
            Rs.append(project_to_so3(R))
            ts.append(t)
        if not Rs:
            return RefineResult(problem.initial, status="no-homography")
        Rs, ts = np.stack(Rs), np.stack(ts)
        _, cost_t = plane_costs(Rs, ts, n1, d1, n2, d2)
        best = int(np.argmin(cost_t.sum(axis=1)))
        return RefineResult(Pose.trusted(Rs[best], ts[best]), hypotheses=Pose.trusted(Rs, ts), status="ok")


@dataclass(frozen=True)
class NumeRef1RefinerOptions:
    """Options of the Nume-Ref-I refiner: solver: the least-squares problem (``NumeRef1Options``);
    keypoints: how each correspondence's keypoint matches are found (by default SIFT runs on the images
    halved, ``SiftOptions(image_scale=0.5)``: detection dominates the refiner's time and is about four
    times faster there, at about the same accuracy on the synthetic pairs); max_keypoints_per_plane: at
    most this many of a correspondence's matches enter the pixel term (evenly spaced over them; 0 keeps
    all), which bounds the optimisation time."""

    solver: NumeRef1Options = field(default_factory=NumeRef1Options)
    keypoints: PlaneMatchOptions = field(default_factory=lambda: PlaneMatchOptions(sift=SiftOptions(image_scale=0.5)))
    max_keypoints_per_plane: int = 200

    def __post_init__(self):
        if not isinstance(self.solver, NumeRef1Options):
            raise ValueError(f"solver: expected NumeRef1Options, got {type(self.solver).__name__}")
        if not isinstance(self.keypoints, PlaneMatchOptions):
            raise ValueError(f"keypoints: expected PlaneMatchOptions, got {type(self.keypoints).__name__}")
        validate.integer(self.max_keypoints_per_plane, "max_keypoints_per_plane")


_NUME_STATUS = {-1: "no-matches", 0: "max-evaluations", 1: "ok", 2: "ok", 3: "ok", 4: "ok"}


def _evenly_spaced(count: int, at_most: int) -> np.ndarray:
    if at_most == 0 or count <= at_most:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, at_most).round().astype(np.int64))


@register
class NumeRef1Refiner(ImageRefiner):
    """Nume-Ref-I (paper Eq. (21)): robust least squares on the plane-parameter distance, the
    reprojection error of plane-lifted keypoint matches and a geodesic prior towards the initial
    rotation (``nume_ref_1``); one ``least_squares`` call with an analytic Jacobian per problem
    (iterations: its Jacobian evaluations). Status "ok", "max-evaluations" (stopped by the cap),
    "no-matches" (M = 0: the initial pose), or "no-keypoints": no correspondence had keypoint matches,
    so it refined from the planes alone (the same answer as Nume-Ref-II)."""

    name = "nume-ref-1"
    Options = NumeRef1RefinerOptions

    def _solve_one(self, problem, cache):
        matches = plane_matches(problem, self.options.keypoints, cache, refiner=self.name)
        keep = [_evenly_spaced(m.num_inliers, self.options.max_keypoints_per_plane) for m in matches]
        points1 = np.concatenate([m.points1[k] for m, k in zip(matches, keep)] or [np.zeros((0, 2))])
        points2 = np.concatenate([m.points2[k] for m, k in zip(matches, keep)] or [np.zeros((0, 2))])
        index = np.concatenate([np.full(len(k), j) for j, k in enumerate(keep)] or [np.zeros(0, np.int64)])
        res = nume_ref_1(problem.initial.R, problem.initial.t, *problem.correspondences(), problem.K,
                         points1, points2, index.astype(np.int64), options=self.options.solver)
        status = _NUME_STATUS[res.status]
        if status != "no-matches" and res.num_keypoints == 0:
            status = "no-keypoints"
        return RefineResult(Pose.trusted(res.R, res.t), iterations=res.njev, status=status)
