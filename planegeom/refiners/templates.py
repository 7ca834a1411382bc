"""The pose classifier's top-1 template as a refiner (the paper's "Cls. Top-1" row, tab:cam_pose_detail)."""

from __future__ import annotations

from ..problem import RefineResult
from ..templates import top1_poses
from . import Refiner, register

__all__ = ["TemplateTop1Refiner"]


@register
class TemplateTop1Refiner(Refiner):
    """The pose of the k-means templates with the largest classifier probabilities
    (``PairProblem.template_probs``: the rotation and the translation centre chosen independently, as
    SparsePlanes' classification head does); the initial pose and the planes are not used."""

    name = "template-top1"
    requires = frozenset({"template_probs"})

    def _solve(self, problems):
        poses = top1_poses(problems)
        return [RefineResult(poses[i]) for i in range(len(problems))]
