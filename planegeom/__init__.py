"""planegeom: two-view relative pose and planar reconstruction from 3D plane correspondences.

The geometry-first core (numpy / scipy; never torch). Conventions, used everywhere:

* camera frames: OpenCV (x right, y down, z forward), metres;
* a plane is a unit normal n and an offset d > 0 with ``n . X = d``, n pointing from the camera
  towards the plane; batched as normals (..., M, 3) and offsets (..., M);
* the relative pose is ``cam2_from_cam1 = (R, t)``: ``X2 = R X1 + t``; warping a view-1 plane into
  view 2 gives ``n' = R n`` and the signed offset ``d' = d + n' . t``;
* quaternions are (w, x, y, z); the official / SparsePlanes Habitat frames are converted only in
  ``planegeom.adapters``.

``import planegeom`` loads the geometry core only (numpy, scipy, OpenCV): no torch, Open3D, numba or
synthetic-data module. The synthetic benchmark lives in ``planegeom.synth`` (imported when asked for),
learned refiners in ``learned``, competitors in ``baselines``; ``planegeom.refiners.get(name)`` finds
them all by name.
"""

import importlib as _importlib
import warnings as _warnings

from ._version import __version__
from .adapters import (
    HABITAT_FLIP,
    planes_from_nd,
    planes_to_nd,
    pose_from_habitat,
    pose_from_official,
    pose_to_habitat,
    pose_to_official,
)
from .costs import plane_costs
from .fusion import fuse_avg, fuse_max_score, fuse_min_cost, fuse_soft
from .matching import assignment_pairs, geometric_affinity, geometric_distances, mutual_matches, sinkhorn
from .nume_ref_1 import NumeRef1Options, NumeRef1Result, nume_ref_1
from .nume_ref_2 import NumeRef2Options, NumeRef2Result, nume_ref_2
from .metrics import (
    PoseSummary,
    format_pose_table,
    pose_summary,
    quaternion_error_deg,
    rotation_error_deg,
    translation_error_m,
)
from .oneplane_ransac import (
    FUSIONS,
    HypothesisGenerator,
    HypothesisScorer,
    OnePlaneOptions,
    OnePlaneResult,
    SoftInlierScorer,
    analytic_hypotheses,
    oneplane_ransac,
)
from .planes import DEFAULT_RANK_TOL, PlaneSet, canonical_planes, normal_rank, warp_planes
from .pose import Pose
from .camera import MP3D_IMAGE_SIZE, MP3D_K, MP3D_UP_AXIS, pixel_rays, scale_intrinsics
from .problem import PairProblem, RefineResult, pad_problems
from .ransac import RansacOptions, RansacResult, ransac_planes
from .rotations import (
    left_jacobian,
    matrix_to_quat_wxyz,
    project_to_so3,
    quat_wxyz_to_matrix,
    rotation_angle_deg,
    rotation_between,
    rotation_mean,
)
from . import refiners, validate
from .templates import PoseTemplates, load_templates
from .solvers import (
    PlanePoseFit,
    RotationFit,
    TranslationFit,
    one_plane_hypothesis,
    relpose_3pl,
    relpose_closed_form,
    relpose_rotation_from_normals,
    relpose_translation_from_offsets,
)

__all__ = [
    "__version__",
    "refiners",
    "reconstruct",
    "metrics_planes",
    "metrics_matching",
    "PoseTemplates",
    "load_templates",
    "MP3D_IMAGE_SIZE",
    "MP3D_K",
    "pixel_rays",
    "scale_intrinsics",
    "validate",
    "MP3D_UP_AXIS",
    "PairProblem",
    "RefineResult",
    "pad_problems",
    "analytic_hypotheses",
    "assignment_pairs",
    "canonical_planes",
    "DEFAULT_RANK_TOL",
    "format_pose_table",
    "fuse_avg",
    "fuse_max_score",
    "fuse_min_cost",
    "fuse_soft",
    "FUSIONS",
    "geometric_affinity",
    "geometric_distances",
    "HABITAT_FLIP",
    "HypothesisGenerator",
    "HypothesisScorer",
    "matrix_to_quat_wxyz",
    "mutual_matches",
    "normal_rank",
    "nume_ref_1",
    "nume_ref_2",
    "NumeRef1Options",
    "NumeRef1Result",
    "NumeRef2Options",
    "NumeRef2Result",
    "one_plane_hypothesis",
    "oneplane_ransac",
    "OnePlaneOptions",
    "OnePlaneResult",
    "plane_costs",
    "PlanePoseFit",
    "planes_from_nd",
    "planes_to_nd",
    "PlaneSet",
    "Pose",
    "pose_from_habitat",
    "pose_from_official",
    "pose_summary",
    "pose_to_habitat",
    "pose_to_official",
    "PoseSummary",
    "project_to_so3",
    "quat_wxyz_to_matrix",
    "quaternion_error_deg",
    "ransac_planes",
    "RansacOptions",
    "RansacResult",
    "relpose_3pl",
    "relpose_closed_form",
    "relpose_rotation_from_normals",
    "relpose_translation_from_offsets",
    "rotation_angle_deg",
    "rotation_between",
    "rotation_error_deg",
    "rotation_mean",
    "left_jacobian",
    "RotationFit",
    "sinkhorn",
    "SoftInlierScorer",
    "translation_error_m",
    "TranslationFit",
    "warp_planes",
]


#: Old names (the data wing's, Nume-Ref-II's), importable from ``planegeom`` for one more release: name -> new home.
_MOVED = {name: f"planegeom.synth.{name}" for name in (
    "PLANE_KINDS", "RoomConfig", "Scene", "generate_scene", "Dataset", "GroundTruth", "PairItem", "load_dataset",
    "save_dataset", "random_pairs", "RandomPairs", "RandomPairsConfig", "generate", "stream", "PRESETS", "get_preset")}
_MOVED.update(synthetic="planegeom.synth", observe="planegeom.synth.observe", nume_ref="planegeom.nume_ref_2.nume_ref_2",
              NumeRefOptions="planegeom.nume_ref_2.NumeRef2Options", NumeRefResult="planegeom.nume_ref_2.NumeRef2Result")


#: Core subpackages and modules imported on first use (not needed to solve poses): name -> module.
_LAZY = {"synth": "planegeom.synth", "reconstruct": "planegeom.reconstruct",
         "metrics_planes": "planegeom.metrics_planes", "metrics_matching": "planegeom.metrics_matching"}


def __getattr__(name):
    # PEP 562: the data wing, the reconstruction and its metrics are imported on first use (and the
    # data wing's old names warn).
    if name in _LAZY:
        return _importlib.import_module(_LAZY[name])
    if name not in _MOVED:
        raise AttributeError(f"module 'planegeom' has no attribute {name!r}")
    new = _MOVED[name]
    _warnings.warn(f"planegeom.{name} is now {new}; the old name goes in the next release", DeprecationWarning,
                   stacklevel=2)
    if name in ("synthetic", "observe"):
        return _importlib.import_module(new)
    module, _, attr = new.rpartition(".")
    return getattr(_importlib.import_module(module), attr)
