"""Pose solvers from plane correspondences (pure functions, batched over leading dimensions)."""

from .closed_form import PlanePoseFit, relpose_3pl, relpose_closed_form
from .one_plane import one_plane_hypothesis
from .rotation import RotationFit, relpose_rotation_from_normals
from .translation import TranslationFit, relpose_translation_from_offsets

__all__ = [
    "PlanePoseFit",
    "RotationFit",
    "TranslationFit",
    "one_plane_hypothesis",
    "relpose_3pl",
    "relpose_closed_form",
    "relpose_rotation_from_normals",
    "relpose_translation_from_offsets",
]
