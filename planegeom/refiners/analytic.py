"""The core's analytic refiners: the initial pose, the closed form, multi-plane RANSAC, one-plane RANSAC.

Each runs all problems of a batch in one vectorised call (padding to the largest number of matches).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate
from ..oneplane_ransac import OnePlaneOptions, SoftInlierScorer, oneplane_ransac
from ..planes import DEFAULT_RANK_TOL
from ..pose import Pose
from ..camera import MP3D_UP_AXIS
from ..problem import RefineResult, pad_problems
from ..ransac import RansacOptions, ransac_planes
from ..solvers.closed_form import relpose_closed_form
from ..solvers.translation import relpose_translation_from_offsets
from ..solvers.upright import nearest_rotation_about_axis, relpose_rotation_about_axis, upright_axis, upright_hypotheses
from . import Refiner, register

__all__ = ["InitialRefiner", "ClosedFormRefiner", "Ransac3plRefiner", "Ransac2plRefiner", "OnePlaneRefiner"]


@register
class InitialRefiner(Refiner):
    """The initial pose, unchanged: the baseline every refiner must beat."""

    name = "initial"

    def _solve(self, problems):
        return [RefineResult(p.initial, status="ok") for p in problems]


def _check_axis(options) -> None:
    if options.upright_axis is not None:
        upright_axis(options.upright_axis)


@dataclass(frozen=True)
class ClosedFormOptions:
    """rank_tol: normal-rank threshold below which directions keep the initial pose; upright_axis:
    None, or a unit axis (camera coordinates) the rotation is restricted to (an explicit upright
    prior, e.g. ``MP3D_UP_AXIS``; the 1-DOF closed form ``relpose_rotation_about_axis``)."""

    rank_tol: float = DEFAULT_RANK_TOL
    upright_axis: tuple[float, float, float] | None = None

    def __post_init__(self):
        validate.finite_scalar(self.rank_tol, "rank_tol", positive_only=True)
        _check_axis(self)


@dataclass(frozen=True)
class UprightClosedFormOptions(ClosedFormOptions):
    """``ClosedFormOptions`` with the MP3D upright axis."""

    upright_axis: tuple[float, float, float] | None = MP3D_UP_AXIS


@register
class ClosedFormRefiner(Refiner):
    """Kabsch on all matched normals and least squares on their offsets, anchored at the initial pose
    along unobservable directions (``relpose_closed_form``). Not robust to wrong matches."""

    name = "closed-form"
    Options = ClosedFormOptions

    def _solve(self, problems):
        R0, t0, n1, d1, n2, d2, valid = pad_problems(problems)
        o = self.options
        if o.upright_axis is None:
            fit = relpose_closed_form(n1, d1, n2, d2, valid=valid, R0=R0, t0=t0, rank_tol=o.rank_tol)
            R, t, degenerate = fit.R, fit.t, fit.degenerate
        else:
            R, uninformed = relpose_rotation_about_axis(n1, n2, o.upright_axis, valid=valid, R0=R0, rank_tol=o.rank_tol)
            tf = relpose_translation_from_offsets(n2, d1, d2, valid=valid, t0=t0, rank_tol=o.rank_tol)
            R, t, degenerate = R, tf.t, uninformed | (tf.rank < 3)
        out = []
        for b, p in enumerate(problems):
            status = "no-matches" if p.num_matches == 0 else ("degenerate" if degenerate[b] else "ok")
            out.append(RefineResult(Pose.trusted(R[b], t[b]), status=status))
        return out


@register
class UprightClosedFormRefiner(ClosedFormRefiner):
    """The closed form with the rotation restricted to a yaw about the MP3D up axis (explicit prior)."""

    name = "closed-form-upright"
    Options = UprightClosedFormOptions


@dataclass(frozen=True)
class Ransac3plOptions(RansacOptions):
    """``RansacOptions`` with the refiner's inlier thresholds, 45° and 0.8 m: chosen by ``planegeom tune``
    on 300 pairs of ``mp3d-realistic-train`` (seed 1)."""

    angle_threshold_deg: float = 45.0
    offset_threshold_m: float = 0.8


@dataclass(frozen=True)
class Ransac2plOptions(Ransac3plOptions):
    """``Ransac3plOptions`` with minimal sets of two correspondences; thresholds 20° and 0.3 m, chosen by
    the same command."""

    sample_size: int = 2
    angle_threshold_deg: float = 20.0
    offset_threshold_m: float = 0.3


class _RansacRefiner(Refiner):
    Options = Ransac3plOptions

    def __init__(self, options=None):
        super().__init__(options)
        expected = self.Options().sample_size
        if self.options.sample_size != expected:
            raise ValueError(f"sample_size: fixed at {expected} for the refiner {self.name!r}")

    def _solve(self, problems):
        R0, t0, n1, d1, n2, d2, valid = pad_problems(problems)
        res = ransac_planes(R0, t0, n1, d1, n2, d2, valid, options=self.options)
        out = []
        for b, p in enumerate(problems):
            m = p.num_matches
            status = "no-matches" if m == 0 else ("no-samples" if res.num_samples[b] == 0 else "ok")
            out.append(RefineResult(Pose.trusted(res.R[b], res.t[b]), inliers=res.inliers[b, :m].copy(), status=status))
        return out


@register
class Ransac3plRefiner(_RansacRefiner):
    """Multi-plane RANSAC over minimal sets of three correspondences (``ransac_planes``)."""

    name = "ransac-3pl"


@register
class Ransac2plRefiner(_RansacRefiner):
    """Multi-plane RANSAC over pairs of correspondences, the initial pose fixing the free direction."""

    name = "ransac-2pl"
    Options = Ransac2plOptions


@dataclass(frozen=True)
class OnePlaneRefinerOptions:
    """Scorer widths of the analytic one-plane refiners (see ``SoftInlierScorer``): rot_scale in
    unit-normal distance, trans_scale in metres, temperature of the score softmax (Avg and Min-Cost
    ignore the scorer). Defaults 0.2, 0.5 m and 1.0: chosen by ``planegeom tune`` on 300 pairs of
    ``mp3d-realistic-train`` (seed 1) for the Soft fusion, where a wider scorer scored alike but lost most
    of the rotation gain on random pairs with 40 % outliers. Max-Score has
    its own (``MaxScoreRefinerOptions``)."""

    rot_scale: float = 0.2
    trans_scale: float = 0.5
    temperature: float = 1.0
    upright_axis: tuple[float, float, float] | None = None

    def __post_init__(self):
        SoftInlierScorer(self.rot_scale, self.trans_scale, self.temperature)  # validates
        _check_axis(self)


@dataclass(frozen=True)
class MaxScoreRefinerOptions(OnePlaneRefinerOptions):
    """``OnePlaneRefinerOptions`` for the Max-Score fusion, 0.4 and 0.25 m: chosen by the same command
    (the temperature does not matter to a maximum)."""

    rot_scale: float = 0.4
    trans_scale: float = 0.25


@dataclass(frozen=True)
class UprightOnePlaneRefinerOptions(OnePlaneRefinerOptions):
    """``OnePlaneRefinerOptions`` with the MP3D upright axis: the initial rotation is projected onto
    the yaws about it and every hypothesis is a yaw (``upright_hypotheses``)."""

    upright_axis: tuple[float, float, float] | None = MP3D_UP_AXIS


@dataclass(frozen=True)
class UprightMaxScoreRefinerOptions(MaxScoreRefinerOptions):
    """``MaxScoreRefinerOptions`` with the MP3D upright axis."""

    upright_axis: tuple[float, float, float] | None = MP3D_UP_AXIS


class OnePlaneRefiner(Refiner):
    """One-plane RANSAC with analytic hypotheses (``oneplane_ransac``) and a fixed fusion rule."""

    Options = OnePlaneRefinerOptions
    fusion = "soft"

    def _solve(self, problems):
        R0, t0, n1, d1, n2, d2, valid = pad_problems(problems)
        o = self.options
        extra = {}
        if o.upright_axis is not None:
            R0 = nearest_rotation_about_axis(R0, o.upright_axis)
            extra["generator"] = upright_hypotheses(o.upright_axis)
        res = oneplane_ransac(R0, t0, n1, d1, n2, d2, valid, **extra, options=OnePlaneOptions(
            fusion=self.fusion, scorer=SoftInlierScorer(o.rot_scale, o.trans_scale, o.temperature), keep_costs=False))
        out = []
        for b, p in enumerate(problems):
            k = 1 + p.num_matches
            hyps = Pose.trusted(res.hyp_R[b, :k], res.hyp_t[b, :k])
            scores = (np.array(res.score_r[b, :k]), np.array(res.score_t[b, :k]))
            status = "no-matches" if p.num_matches == 0 else "ok"
            out.append(RefineResult(Pose.trusted(res.R[b], res.t[b]), hyps, scores, status=status))
        return out


_MAXSCORE = {"max-score": (MaxScoreRefinerOptions, UprightMaxScoreRefinerOptions)}
for _fusion, _suffix in (("avg", "avg"), ("min-cost", "mincost"), ("max-score", "maxscore"), ("soft", "soft")):
    _free, _upright = _MAXSCORE.get(_fusion, (OnePlaneRefinerOptions, UprightOnePlaneRefinerOptions))
    register(type(f"OnePlane{_suffix.capitalize()}Refiner", (OnePlaneRefiner,), {
        "name": f"oneplane-{_suffix}", "fusion": _fusion, "Options": _free,
        "__doc__": f"One-plane RANSAC, analytic hypotheses, {_fusion} fusion (paper Sec. 4.2).",
        "__module__": __name__,
    }))
    register(type(f"UprightOnePlane{_suffix.capitalize()}Refiner", (OnePlaneRefiner,), {
        "name": f"oneplane-{_suffix}-upright", "fusion": _fusion, "Options": _upright,
        "__doc__": f"One-plane RANSAC with yaw-only hypotheses about the MP3D up axis, {_fusion} fusion.",
        "__module__": __name__,
    }))
