"""``nopesac-map`` (beyond the paper): the learned one-plane head's pose as the prior of the noise-aware MAP.

Two stages per problem, each batch independent:

1. ``nopesac-pi``'s refinement (permutation-invariant scoring, Soft fusion; ``learned.refiners``) with the
   head ``HEAD_WEIGHTS[problem.template_set]`` refines the problem's initial pose from its matches: learned
   hypotheses and scores, where plain geometry has no notion of which planes a real layout holds.
2. ``planegeom.plane_map`` starts from that pose, with the Student-t priors of the MAP centred on it
   and sized for the learned head's error, not the initial pose's: the planes' likelihood (with the
   noise level estimated per pair and wrong matches as a mixture) polishes it, the one-plane and
   closed-form starts of ``plane_map`` recover exact planes exactly, and the directions the planes leave
   free stay where the head put them.

The MAP options of each family are ``MAP_OPTIONS[problem.template_set]``: ``plane-map``'s own options
with the four prior values (dof and scale, rotation and translation) chosen on training presets only by
``planegeom tune --nopesac-map`` (``bench.plane_map_tune.run_nopesac_map_tune``); ``Options.map``
replaces them for every family. A problem whose family has no head weights keeps its initial
pose with the status "no-weights" (no MAP without the head the priors were sized for). Statuses
otherwise: "no-matches" (the head's start is the pose), "worse-than-initial" (``worse_than_start``
against the problem's initial pose) or "ok"; inliers are the correspondences with MAP posterior
probability above one half; hypotheses and scores are the head's.

Frames as everywhere in the toolkit: OpenCV ``cam2_from_cam1``, unit normals and offsets in metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from planegeom.camera import MP3D_UP_AXIS
from planegeom.plane_map import PlaneMapOptions, plane_map
from planegeom.pose import Pose
from planegeom.problem import pad_problems
from planegeom.refiners import register
from planegeom.solvers.upright import upright_axis

from .checkpoint import SHIPPED_WEIGHTS
from .refiners import PI_WEIGHTS, NopeSACOptions, NopeSACPiRefiner, worse_than_start

__all__ = ["HEAD_WEIGHTS", "MAP_OPTIONS", "NopeSACMapOptions", "NopeSACMapRefiner", "UprightNopeSACMapOptions",
           "UprightNopeSACMapRefiner"]

#: family -> the head of the first stage: for MP3D a ``medium-pi`` run (chosen over nopesac-pi's ``small-pi``
#: head on training sets: ``planegeom tune --nopesac-map mp3d`` scores 5.052 against 5.067), for ScanNet
#: nopesac-pi's own ``small-pi`` head (learned/weights/README.md)
HEAD_WEIGHTS = {"mp3d": SHIPPED_WEIGHTS["mp3d"].parent / "nopesac-pi-medium-mp3d.pt", "scannet": PI_WEIGHTS["scannet"]}

#: family -> the MAP options of ``nopesac-map`` (module docstring; values from ``planegeom tune --nopesac-map``)
MAP_OPTIONS = {
    "mp3d": PlaneMapOptions(rotation_prior_dof=1.078, rotation_prior_scale_deg=1.662,
                            translation_prior_dof=2.776, translation_prior_scale_m=0.2218),
    "scannet": PlaneMapOptions(rotation_prior_dof=1.933, rotation_prior_scale_deg=6.961,
                               translation_prior_dof=4.505, translation_prior_scale_m=0.2039),
}


@dataclass(frozen=True)
class NopeSACMapOptions(NopeSACOptions):
    """``NopeSACOptions`` of the learned stage; map: the ``PlaneMapOptions`` of the MAP stage for every
    family (None: ``MAP_OPTIONS`` of each problem's family); upright_axis: None, or a unit (3,) axis in
    camera coordinates that replaces the MAP options' own (the MAP rotation is a yaw about it: an explicit
    prior, ``nopesac-map-upright``)."""

    map: PlaneMapOptions | None = None
    upright_axis: tuple[float, float, float] | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.map is not None and not isinstance(self.map, PlaneMapOptions):
            raise ValueError(f"map: expected PlaneMapOptions or None, got {type(self.map).__name__}")
        if self.upright_axis is not None:
            object.__setattr__(self, "upright_axis", tuple(float(x) for x in upright_axis(self.upright_axis)))


@register
class NopeSACMapRefiner(NopeSACPiRefiner):
    """A permutation-invariant head's pose polished by ``plane_map`` with priors centred on it (module docstring)."""

    name = "nopesac-map"
    Options = NopeSACMapOptions

    @classmethod
    def shipped_weights(cls) -> dict:
        return HEAD_WEIGHTS

    def map_options(self, family: str) -> PlaneMapOptions:
        """The MAP options used for ``family``'s problems."""
        options = self.options.map
        if options is None:
            if family not in MAP_OPTIONS:
                raise ValueError(f"problems: no {self.name} options for the family {family!r}; pass map=PlaneMapOptions(...)")
            options = MAP_OPTIONS[family]
        if self.options.upright_axis is not None:
            options = dataclasses.replace(options, upright_axis=self.options.upright_axis)
        return options

    def _solve(self, problems):
        learned = super()._solve(problems)
        out = list(learned)
        families = {}
        for i, (p, r) in enumerate(zip(problems, learned)):
            if r.status != "no-weights":
                families.setdefault(p.template_set, []).append(i)
        for family, index in sorted(families.items()):
            R0, t0, n1, d1, n2, d2, valid = pad_problems([problems[i] for i in index])
            R_head = np.stack([learned[i].pose.R for i in index])
            t_head = np.stack([learned[i].pose.t for i in index])
            options = self.map_options(family)
            res = plane_map(R_head, t_head, n1, d1, n2, d2, valid, options=options)
            worse = worse_than_start(R0, t0, res.R, res.t, n1, d1, n2, d2, valid)
            for b, i in enumerate(index):
                m = problems[i].num_matches
                status = "no-matches" if m == 0 else ("worse-than-initial" if worse[b] else "ok")
                out[i] = dataclasses.replace(learned[i], pose=Pose.trusted(res.R[b], res.t[b]),
                                             inliers=res.inlier_prob[b, :m] > 0.5,
                                             iterations=options.iterations if m else 0, status=status)
        return out


@dataclass(frozen=True)
class UprightNopeSACMapOptions(NopeSACMapOptions):
    """``NopeSACMapOptions`` with the MP3D upright axis."""

    upright_axis: tuple[float, float, float] | None = MP3D_UP_AXIS


@register
class UprightNopeSACMapRefiner(NopeSACMapRefiner):
    """``nopesac-map`` with the MAP rotation restricted to a yaw about the MP3D up axis (explicit prior)."""

    name = "nopesac-map-upright"
    Options = UprightNopeSACMapOptions
