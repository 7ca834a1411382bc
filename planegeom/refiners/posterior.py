"""The core's posterior refiners: noise-aware MAP pose from plane correspondences (``planegeom.plane_map``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..camera import MP3D_UP_AXIS
from ..plane_map import PlaneMapOptions, plane_map
from ..pose import Pose
from ..problem import RefineResult, pad_problems
from . import Refiner, register

__all__ = ["PlaneMapRefiner", "UprightPlaneMapRefiner", "UprightPlaneMapOptions"]


@dataclass(frozen=True)
class UprightPlaneMapOptions(PlaneMapOptions):
    """``PlaneMapOptions`` with the MP3D upright axis (the rotation is a yaw about it; an explicit prior)."""

    upright_axis: tuple[float, float, float] | None = MP3D_UP_AXIS


@register
class PlaneMapRefiner(Refiner):
    """The MAP pose under plane noise of unknown level, wrong matches and a heavy-tailed initial pose:
    the level estimated per pair, the initial pose as a Student-t prior that holds the directions the
    planes leave free, the best of several starts by Laplace evidence (``plane_map``). Inliers are the
    correspondences with posterior probability above one half."""

    name = "plane-map"
    Options = PlaneMapOptions

    def _solve(self, problems):
        R0, t0, n1, d1, n2, d2, valid = pad_problems(problems)
        res = plane_map(R0, t0, n1, d1, n2, d2, valid, options=self.options)
        out = []
        for b, p in enumerate(problems):
            m = p.num_matches
            out.append(RefineResult(Pose.trusted(res.R[b], res.t[b]), inliers=res.inlier_prob[b, :m] > 0.5,
                                    iterations=self.options.iterations if m else 0,
                                    status="ok" if m else "no-matches"))
        return out


@register
class UprightPlaneMapRefiner(PlaneMapRefiner):
    """``plane-map`` with the rotation restricted to a yaw about the MP3D up axis (explicit prior)."""

    name = "plane-map-upright"
    Options = UprightPlaneMapOptions
