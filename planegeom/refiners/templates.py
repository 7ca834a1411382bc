"""The pose classifier's top-1 template as a refiner (the paper's "Cls. Top-1" row, tab:cam_pose_detail)."""

from __future__ import annotations

import numpy as np

from ..pose import Pose
from ..problem import RefineResult
from ..templates import load_templates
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
        out = []
        for p in problems:
            rot, trans = p.template_probs
            pose = load_templates(p.template_set).pose(int(np.argmax(rot)), int(np.argmax(trans)))
            out.append(RefineResult(Pose.trusted(pose.R, pose.t)))
        return out
