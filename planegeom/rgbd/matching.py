"""Matching two views' RGB-D planes without ground truth: Sinkhorn on geometric plus appearance affinity.

Paper Sec. 3.2's matcher with hand-set affinities: ``S = S_g + appearance_weight * (A - 1)``, with S_g
the core's geometric affinity under a pose (``planegeom.geometric_affinity``: minus the angle between
the warped view-1 normal and the view-2 normal times ``normal_weight``, minus the offset difference
times ``offset_weight``) and A the appearance affinity in [0, 1] (``appearance_affinity``); Sinkhorn
with a dustbin (``planegeom.sinkhorn``) and mutual maxima above ``threshold`` (``mutual_matches``).
The paper's weights (1/8 per degree, 1/4 per metre) suit planes predicted from single images; planes
fitted to depth are far more precise, so the defaults here are in units of their noise.

Convention: OpenCV camera frames, metres, ``cam2_from_cam1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate
from ..matching import assignment_pairs, geometric_affinity, mutual_matches, sinkhorn
from ..planes import PlaneSet
from ..pose import Pose
from .appearance import appearance_affinity

__all__ = ["PlaneMatchingOptions", "match_planes"]


@dataclass(frozen=True)
class PlaneMatchingOptions:
    """normal_weight: affinity per degree (0.5: a pair 2 degrees apart, about the normal noise of small
    depth planes, loses 1); offset_weight: per metre (20: 5 cm, about their offset noise, loses 1);
    appearance_weight: the affinity lost by a pair with no colour in common (2); dustbin: Sinkhorn's
    dustbin score (-3: a pair must be better than 3 noise units in all); threshold: the assignment a
    mutual maximum needs (0.2, the paper's); iterations: Sinkhorn's (100)."""

    normal_weight: float = 0.5
    offset_weight: float = 20.0
    appearance_weight: float = 2.0
    dustbin: float = -3.0
    threshold: float = 0.2
    iterations: int = 100

    def __post_init__(self):
        for name in ("normal_weight", "offset_weight", "appearance_weight"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        validate.finite_scalar(self.dustbin, "dustbin")
        validate.finite_scalar(self.threshold, "threshold", nonneg=True)
        validate.integer(self.iterations, "iterations", minimum=1)


def match_planes(planes1: PlaneSet, planes2: PlaneSet, pose: Pose,
                 options: PlaneMatchingOptions = PlaneMatchingOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Matches (K, 2) and their assignment probabilities (K,) between two plane sets under ``pose``.

    planes1, planes2: unbatched ``PlaneSet``s; their ``embeddings`` (e.g. ``colour_histograms``) enter
    the affinity when both have them; pose: ``cam2_from_cam1``. Each plane is matched at most once.
    """
    for name, ps in (("planes1", planes1), ("planes2", planes2)):
        if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
            raise ValueError(f"{name}: expected an unbatched PlaneSet")
    if not isinstance(pose, Pose) or pose.shape != ():
        raise ValueError("pose: expected an unbatched Pose")
    if len(planes1) == 0 or len(planes2) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    o = options
    S = geometric_affinity(planes1.normals, planes1.offsets, planes2.normals, planes2.offsets, pose.R, pose.t,
                           normal_weight=o.normal_weight, offset_weight=o.offset_weight)
    if planes1.embeddings is not None and planes2.embeddings is not None:
        S = S + o.appearance_weight * (appearance_affinity(planes1.embeddings, planes2.embeddings) - 1.0)
    log_p = sinkhorn(S, o.dustbin, o.iterations)
    pairs = assignment_pairs(mutual_matches(log_p, o.threshold))
    return pairs, np.exp(log_p[pairs[:, 0], pairs[:, 1]])
