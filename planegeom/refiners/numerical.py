"""The core's numerical refiners: robust least squares on plane parameters (``planegeom.nume_ref_2``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..nume_ref_2 import NumeRef2Options, nume_ref_2
from ..pose import Pose
from ..problem import RefineResult
from . import Refiner, register

__all__ = ["NumeRef2RefinerOptions", "NumeRef2Refiner"]

_STATUS = {-1: "no-matches", 0: "max-evaluations", 1: "ok", 2: "ok", 3: "ok", 4: "ok"}


@dataclass(frozen=True)
class NumeRef2RefinerOptions(NumeRef2Options):
    """``NumeRef2Options`` with the refiner's defaults, Huber scale 0.2 m and rotation-prior weight 3 per
    radian: chosen by ``planegeom tune`` on 300 pairs of ``mp3d-realistic-train`` (seed 1)."""

    huber_delta_m: float = 0.2
    rot_prior_weight: float = 3.0


@register
class NumeRef2Refiner(Refiner):
    """Nume-Ref-II (paper Eq. (21) without the SIFT term): robust least squares on the plane-parameter
    distance with a geodesic prior towards the initial rotation; one ``least_squares`` call per problem."""

    name = "nume-ref-2"
    Options = NumeRef2RefinerOptions

    def _solve(self, problems):
        out = []
        for p in problems:
            res = nume_ref_2(p.initial.R, p.initial.t, *p.correspondences(), options=self.options)
            out.append(RefineResult(Pose.trusted(res.R, res.t), iterations=res.njev, status=_STATUS[res.status]))
        return out
