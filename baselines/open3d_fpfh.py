"""open3d-fpfh: the registration a user would otherwise pick for an RGB-D pair, Open3D's own.

Open3D's global registration pipeline (its "Global registration" tutorial): each frame's point cloud
(``PointCloud.create_from_rgbd_image``) is voxel-downsampled (``voxel_m`` = 5 cm), given normals (radius
2 voxels, at most 30 neighbours) and FPFH features (radius 5 voxels, at most 100 neighbours);
``registration_ransac_based_on_feature_matching`` (mutual filter, point-to-point estimation on 3
correspondences, edge-length 0.9 and distance 1.5-voxel checkers, up to 100,000 iterations with
confidence 0.999) gives a global pose, and point-to-plane ICP (``registration_icp`` with a
correspondence distance of 0.4 voxels) refines it. Not a refiner: it reads the depth, not the planes.
Open3D's RANSAC draws from its global generator, seeded with ``seed`` before each pair.

Convention: the returned pose is ``cam2_from_cam1`` (source frame 1, target frame 2), OpenCV axes, metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planegeom import validate
from planegeom.pose import Pose
from planegeom.rgbd import RGBDFrame

__all__ = ["FpfhOptions", "FpfhResult", "fpfh_registration"]


@dataclass(frozen=True)
class FpfhOptions:
    """voxel_m: the downsampling voxel (5 cm, the tutorial's); max_depth_m: farther depth is dropped (10 m);
    ransac_iterations, ransac_confidence: the global RANSAC's stopping rule; seed: Open3D's generator."""

    voxel_m: float = 0.05
    max_depth_m: float = 10.0
    ransac_iterations: int = 100000
    ransac_confidence: float = 0.999
    seed: int = 0

    def __post_init__(self):
        validate.finite_scalar(self.voxel_m, "voxel_m", positive_only=True)
        validate.finite_scalar(self.max_depth_m, "max_depth_m", positive_only=True)
        validate.integer(self.ransac_iterations, "ransac_iterations", minimum=1)
        c = validate.finite_scalar(self.ransac_confidence, "ransac_confidence", positive_only=True)
        if c >= 1:
            raise ValueError(f"ransac_confidence: expected a probability below 1, got {c}")
        validate.integer(self.seed, "seed", minimum=0)


@dataclass(frozen=True, eq=False)
class FpfhResult:
    """pose: ``cam2_from_cam1``; fitness, inlier_rmse: ICP's; seconds: wall time of the whole pair."""

    pose: Pose
    fitness: float
    inlier_rmse: float
    seconds: float


def _features(o3d, frame: RGBDFrame, o: FpfhOptions):
    H, W = frame.depth.shape
    K = frame.K
    intrinsic = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    depth = o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
    colour = o3d.geometry.Image(frame.image if frame.image is not None else np.zeros((H, W, 3), np.uint8))
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(colour, depth, depth_scale=1.0, depth_trunc=o.max_depth_m,
                                                              convert_rgb_to_intensity=False)
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intrinsic).voxel_down_sample(o.voxel_m)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * o.voxel_m, max_nn=30))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * o.voxel_m, max_nn=100))
    return cloud, fpfh


def fpfh_registration(frame1: RGBDFrame, frame2: RGBDFrame, options: FpfhOptions = FpfhOptions()) -> FpfhResult:
    """FPFH + RANSAC + point-to-plane ICP between two RGB-D frames (module docstring)."""
    import open3d as o3d

    for name, f in (("frame1", frame1), ("frame2", frame2)):
        if not isinstance(f, RGBDFrame):
            raise ValueError(f"{name}: expected an RGBDFrame, got {type(f).__name__}")
    o = options
    start = time.perf_counter()
    source, fs = _features(o3d, frame1, o)
    target, ft = _features(o3d, frame2, o)
    reg = o3d.pipelines.registration
    o3d.utility.random.seed(o.seed)
    dist = 1.5 * o.voxel_m
    coarse = reg.registration_ransac_based_on_feature_matching(
        source, target, fs, ft, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(o.ransac_iterations, o.ransac_confidence))
    fine = reg.registration_icp(source, target, 0.4 * o.voxel_m, coarse.transformation,
                                reg.TransformationEstimationPointToPlane())
    T = np.asarray(fine.transformation)
    from planegeom.rotations import project_to_so3

    pose = Pose(project_to_so3(T[:3, :3]), T[:3, 3])
    return FpfhResult(pose, float(fine.fitness), float(fine.inlier_rmse), time.perf_counter() - start)
