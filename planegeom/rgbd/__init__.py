"""planegeom.rgbd: relative pose and planar reconstruction of real RGB-D pairs.

Planes from depth with Open3D (``extract_planes``: ``detect_planar_patches`` or iterative
``segment_plane`` with connected components), colour-histogram descriptors inside each plane's mask
(``colour_histograms``), an initial pose from plane hypotheses verified against the depth
(``initial_pose``), matching without ground truth by the core's Sinkhorn on geometric plus appearance
affinity (``match_planes``), all assembled into the ``PairProblem`` any refiner reads
(``rgbd_problem``), and the planar scene of a refined pose (``reconstruct_pair``). Readers of the
Redwood / ICL-NUIM and TUM layouts give pairs with ground truth (``load_rgbd_pairs``).

Open3D is imported only inside the functions that use it; ``import planegeom.rgbd`` needs numpy,
scipy and OpenCV only.

Convention: OpenCV camera frames (x right, y down, z forward), metres, depth as z-depth, planes
``n . X = d`` with d > 0, poses ``cam2_from_cam1``.
"""

from .appearance import HistogramOptions, appearance_affinity, colour_histograms
from .datasets import RGBDPair, load_rgbd_pairs, read_trajectory_log, read_tum_trajectory
from .extraction import EXTRACTION_METHODS, PlaneExtraction, PlaneExtractionOptions, extract_planes
from .frames import RGBDFrame, read_colour, read_depth_png, read_frame
from .geometry import depth_agreement, fit_labelled_planes, lift_depth
from .initial import InitialPose, InitialPoseOptions, initial_pose
from .matching import PlaneMatchingOptions, match_planes
from .pipeline import ObservedFrame, RGBDOptions, RGBDPairResult, observe_frame, reconstruct_pair, rgbd_problem

__all__ = [
    "HistogramOptions", "appearance_affinity", "colour_histograms",
    "RGBDPair", "load_rgbd_pairs", "read_trajectory_log", "read_tum_trajectory",
    "EXTRACTION_METHODS", "PlaneExtraction", "PlaneExtractionOptions", "extract_planes",
    "RGBDFrame", "read_colour", "read_depth_png", "read_frame",
    "depth_agreement", "fit_labelled_planes", "lift_depth",
    "InitialPose", "InitialPoseOptions", "initial_pose",
    "PlaneMatchingOptions", "match_planes",
    "ObservedFrame", "RGBDOptions", "RGBDPairResult", "observe_frame", "reconstruct_pair", "rgbd_problem",
]
