"""Seeded observation models of the synthetic benchmark: ground truth in, what a refiner sees out.

Each model is a frozen dataclass of knobs, validated on construction, with a method that takes a
``numpy.random.Generator`` (the pipeline derives one per pair and per model): the same generator
state and inputs give the same bytes.

* ``detection``: misses, spurious planes (fragments, random planes), plane offset / normal noise,
  and the paper's plane-noise ablation presets;
* ``appearance``: 256-d unit embeddings from group, instance and per-view codes (a scene's codes
  can be shared by its pairs);
* ``matching``: oracle, corrupted (target precision / recall) and the core's Sinkhorn matcher, and
  precision / recall against the ground truth;
* ``initial_pose``: the regression initialiser's heavy-tailed errors, a simulated template
  classifier, the identity.

Convention: OpenCV camera frames, planes ``n . X = d`` with d > 0, poses ``cam2_from_cam1``.
"""

from .appearance import AppearanceCodes, AppearanceModel, PlaneLabels
from .detection import (
    DETECTION_PRESETS,
    NORMAL_NOISE_CONVENTIONS,
    DetectionModel,
    Detections,
    perturb_normals,
    perturb_offsets,
)
from .initial_pose import (
    REGRESSION_PRESETS,
    TEMPLATE_PRESETS,
    IdentityInit,
    InitialPose,
    RegressionInit,
    TemplateInit,
)
from .candidates import (
    CandidateMatches,
    CorruptedMatcher,
    MatchQuality,
    SinkhornMatcher,
    match_quality,
    oracle_matches,
    true_matches,
)

__all__ = [
    "DETECTION_PRESETS",
    "NORMAL_NOISE_CONVENTIONS",
    "REGRESSION_PRESETS",
    "TEMPLATE_PRESETS",
    "AppearanceCodes",
    "AppearanceModel",
    "CandidateMatches",
    "CorruptedMatcher",
    "DetectionModel",
    "Detections",
    "IdentityInit",
    "InitialPose",
    "MatchQuality",
    "PlaneLabels",
    "RegressionInit",
    "SinkhornMatcher",
    "TemplateInit",
    "match_quality",
    "oracle_matches",
    "perturb_normals",
    "perturb_offsets",
    "true_matches",
]
