"""The core's numerical refiners: robust least squares on plane parameters (``planegeom.nume_ref``)."""

from __future__ import annotations

from ..nume_ref import NumeRefOptions, nume_ref
from ..pose import Pose
from ..problem import RefineResult
from . import Refiner, register

__all__ = ["NumeRef2Refiner"]

_STATUS = {-1: "no-matches", 0: "max-evaluations", 1: "ok", 2: "ok", 3: "ok", 4: "ok"}


@register
class NumeRef2Refiner(Refiner):
    """Nume-Ref-II (paper Eq. (21) without the SIFT term): robust least squares on the plane-parameter
    distance with a geodesic prior towards the initial rotation; one ``least_squares`` call per problem."""

    name = "nume-ref-2"
    Options = NumeRefOptions

    def _solve(self, problems):
        out = []
        for p in problems:
            res = nume_ref(p.initial.R, p.initial.t, *p.correspondences(), options=self.options)
            out.append(RefineResult(Pose._unchecked(res.R, res.t), iterations=res.njev, status=_STATUS[res.status]))
        return out
