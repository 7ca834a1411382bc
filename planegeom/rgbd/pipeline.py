"""The RGB-D path end to end: planes from depth, appearance, an initial pose, matches, the problem.

``rgbd_problem(frame1, frame2)`` gives the ``PairProblem`` any refiner reads: the planes of each
frame (``extract_planes``) with colour-histogram embeddings (``colour_histograms``), the initial pose
(``initial_pose``, or the one given), and the matches of the core's Sinkhorn on geometric plus
appearance affinity under that pose (``match_planes``) with their probabilities as match scores; the
images go along for the pixel-based refiners. ``reconstruct_pair`` builds the planar scene from a
refined pose (``planegeom.reconstruct``).

Convention: OpenCV camera frames, metres, ``cam2_from_cam1``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem
from .appearance import HistogramOptions, colour_histograms
from .extraction import PlaneExtraction, PlaneExtractionOptions, extract_planes
from .frames import RGBDFrame
from .initial import InitialPose, InitialPoseOptions, initial_pose
from .matching import PlaneMatchingOptions, match_planes

__all__ = ["RGBDOptions", "ObservedFrame", "RGBDPairResult", "observe_frame", "rgbd_problem", "reconstruct_pair"]


@dataclass(frozen=True)
class RGBDOptions:
    """The options of each stage (their classes give the defaults and why)."""

    extraction: PlaneExtractionOptions = field(default_factory=PlaneExtractionOptions)
    histograms: HistogramOptions = field(default_factory=HistogramOptions)
    initial: InitialPoseOptions = field(default_factory=InitialPoseOptions)
    matching: PlaneMatchingOptions = field(default_factory=PlaneMatchingOptions)

    def __post_init__(self):
        for name, cls in (("extraction", PlaneExtractionOptions), ("histograms", HistogramOptions),
                          ("initial", InitialPoseOptions), ("matching", PlaneMatchingOptions)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name}: expected {cls.__name__}, got {type(getattr(self, name)).__name__}")


@dataclass(frozen=True, eq=False)
class ObservedFrame:
    """frame: the ``RGBDFrame``; planes: its ``PlaneSet`` with masks and (when the frame has an image)
    colour-histogram embeddings; extraction: the extraction's diagnostics; seconds: the time it took."""

    frame: RGBDFrame
    planes: PlaneSet
    extraction: PlaneExtraction
    seconds: float


@dataclass(frozen=True, eq=False)
class RGBDPairResult:
    """problem: the ``PairProblem``; view1, view2: the ``ObservedFrame``s; initial: the ``InitialPose``
    (agreement -1 when the pose was given); seconds: per stage ("planes1", "planes2", "initial", "matching")."""

    problem: PairProblem
    view1: ObservedFrame
    view2: ObservedFrame
    initial: InitialPose
    seconds: dict


def observe_frame(frame: RGBDFrame, options: RGBDOptions = RGBDOptions()) -> ObservedFrame:
    """The planes of one frame with their colour histograms."""
    start = time.perf_counter()
    ext = extract_planes(frame, options.extraction)
    planes = ext.planes
    if frame.image is not None:
        planes = PlaneSet(planes.normals, planes.offsets, planes.masks,
                          colour_histograms(frame.image, planes.masks, options.histograms))
    return ObservedFrame(frame, planes, ext, time.perf_counter() - start)


def rgbd_problem(frame1, frame2, options: RGBDOptions = RGBDOptions(), *, initial: Pose | None = None,
                 threads: int = 1) -> RGBDPairResult:
    """The ``PairProblem`` of two RGB-D frames (or ``ObservedFrame``s, to reuse a frame's planes).

    initial: a ``cam2_from_cam1`` to start from instead of ``initial_pose``'s; threads: 2 extracts the
    two frames' planes at once (the same result). Both frames must share the intrinsics (a
    ``PairProblem`` has one K).
    """
    if not isinstance(options, RGBDOptions):
        raise ValueError(f"options: expected RGBDOptions, got {type(options).__name__}")
    validate.integer(threads, "threads", minimum=1)
    for name, f in (("frame1", frame1), ("frame2", frame2)):
        if not isinstance(f, (RGBDFrame, ObservedFrame)):
            raise ValueError(f"{name}: expected an RGBDFrame or an ObservedFrame, got {type(f).__name__}")
    todo = [f for f in (frame1, frame2) if isinstance(f, RGBDFrame)]
    if len(todo) == 2 and threads > 1:
        # Open3D and numpy release the GIL in their loops: the two frames' planes in two threads
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(2) as pool:
            done = dict(zip((id(f) for f in todo), pool.map(lambda f: observe_frame(f, options), todo)))
    else:
        done = {id(f): observe_frame(f, options) for f in todo}
    v1, v2 = (done[id(f)] if isinstance(f, RGBDFrame) else f for f in (frame1, frame2))
    if not np.array_equal(v1.frame.K, v2.frame.K):
        raise ValueError("frame1, frame2: the frames have different intrinsics K")
    seconds = {"planes1": v1.seconds, "planes2": v2.seconds}
    start = time.perf_counter()
    if initial is None:
        init = initial_pose(v1.planes, v2.planes, v1.frame.depth, v2.frame.depth, v1.frame.K, options.initial)
    elif isinstance(initial, Pose) and initial.shape == ():
        init = InitialPose(initial, -1, 0, 0, "given")
    else:
        raise ValueError("initial: expected an unbatched Pose or None")
    seconds["initial"] = time.perf_counter() - start
    start = time.perf_counter()
    matches, probabilities = match_planes(v1.planes, v2.planes, init.pose, options.matching)
    seconds["matching"] = time.perf_counter() - start
    problem = PairProblem(v1.planes, v2.planes, matches, init.pose, v1.frame.K, image1=v1.frame.image,
                          image2=v2.frame.image, match_scores=np.clip(probabilities, 0.0, 1.0))
    return RGBDPairResult(problem, v1, v2, init, seconds)


def reconstruct_pair(problem: PairProblem, pose: Pose, options: PlaneMatchingOptions = PlaneMatchingOptions()):
    """The planar scene of an RGB-D problem under ``pose`` (e.g. a refiner's): the planes matched again
    under that pose (``match_planes``), merged and lifted by ``planegeom.reconstruct.reconstruct`` with
    the images' colours. Returns its ``PlanarScene`` (``.save(path)`` writes PLY / OBJ / GLB / PNG)."""
    try:
        from ..reconstruct import reconstruct
    except ImportError as exc:
        raise ImportError("reconstruct_pair needs planegeom.reconstruct (the planar reconstruction package)") from exc
    if not isinstance(problem, PairProblem):
        raise ValueError(f"problem: expected a PairProblem, got {type(problem).__name__}")
    matches, _ = match_planes(problem.planes1, problem.planes2, pose, options)
    images = None if problem.image1 is None or problem.image2 is None else (problem.image1, problem.image2)
    H, W = problem.planes1.masks.shape[1:] if problem.planes1.masks is not None else (480, 640)
    return reconstruct(problem.planes1, problem.planes2, matches, pose, problem.K, images=images, image_size=(W, H))
