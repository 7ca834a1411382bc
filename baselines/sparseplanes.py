"""The full SparsePlanes pose pipeline (Jin et al., ICCV 2021): discrete template search, then the continuous replica.

Research/baselines.md sections 1.2 and 1.3: the discrete optimiser picks a pose template and its own
plane assignment from the embeddings, the plane geometry and the pose classifier's probabilities
(``sparseplanes_discrete``); the continuous optimiser then refines that template on that assignment,
with the template's rotation as the prior (``sparseplanes_continuous``), using plane-SIFT keypoints
when the problem has images. With an empty assignment the template is returned unchanged, as in the
original. The problem's candidate matches and initial pose are not used.

Convention: OpenCV axes, ``cam2_from_cam1`` (both stages explain why this equals the Habitat-axes original).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planegeom.pose import Pose
from planegeom.problem import RefineResult
from planegeom.refiners import Refiner

from .plane_sift import problem_keypoint_matches
from .sparseplanes_continuous import STATUS, ContinuousOptions, sparseplanes_continuous
from .sparseplanes_discrete import DiscreteOptions, discrete_status, sparseplanes_discrete

__all__ = ["SparsePlanesOptions", "SparsePlanesRefiner"]


@dataclass(frozen=True)
class SparsePlanesOptions:
    """discrete: options of the template search; continuous: options of the continuous replica."""

    discrete: DiscreteOptions = field(default_factory=DiscreteOptions)
    continuous: ContinuousOptions = field(default_factory=ContinuousOptions)

    def __post_init__(self):
        if not isinstance(self.discrete, DiscreteOptions):
            raise ValueError(f"discrete: expected DiscreteOptions, got {type(self.discrete).__name__}")
        if not isinstance(self.continuous, ContinuousOptions):
            raise ValueError(f"continuous: expected ContinuousOptions, got {type(self.continuous).__name__}")


class SparsePlanesRefiner(Refiner):
    """SparsePlanes: the best pose template with its Hungarian assignment (``RefineResult.matches``), refined
    by the continuous replica on that assignment; iterations are the continuous stage's evaluations."""

    name = "sparseplanes"
    Options = SparsePlanesOptions
    requires = frozenset({"embeddings", "template_probs"})
    slow = True

    def _solve(self, problems):
        out = []
        for p in problems:
            disc = sparseplanes_discrete(p, self.options.discrete)
            A = disc.assignment
            if len(A) == 0:
                out.append(RefineResult(disc.pose, matches=A, status=discrete_status(p, A)))
                continue
            cont = self.options.continuous
            keypoints = problem_keypoint_matches(p, A, cont.sift)
            n1, d1 = p.planes1.normals[A[:, 0]], p.planes1.offsets[A[:, 0]]
            n2, d2 = p.planes2.normals[A[:, 1]], p.planes2.offsets[A[:, 1]]
            res = sparseplanes_continuous(disc.pose.R, disc.pose.t, n1, d1, n2, d2, keypoints=keypoints, K=p.K,
                                          options=cont)
            out.append(RefineResult(Pose.trusted(res.R, res.t), matches=A, iterations=res.nfev,
                                    status=STATUS[res.status]))
        return out
