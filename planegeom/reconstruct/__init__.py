"""Planar 3D reconstruction of a view pair: the merged scene, its 3D extents and its export.

``reconstruct(planes1, planes2, matches, pose, K)`` merges two views' planes into a ``PlanarScene`` in
camera 2's frame exactly as SparsePlanes and the paper do for the plane AP (view-1 planes in no match,
view-2 planes in no match, then the matches merged: principal eigenvector of the two normals, mean
offset, max score); ``ground_truth_scene`` builds the GT side (merged pairs take view 1's plane).
Each plane's extent is its masks' pixels lifted onto it through K; ``PlanarScene.save(path)`` writes a
coloured mesh with camera frustums (PLY / OBJ / GLB, Open3D) or a PNG render. The AP and matching
metrics are in ``planegeom.metrics_planes`` and ``planegeom.metrics_matching``.

Convention: OpenCV camera frames, metres, planes ``n . X = d``, pose ``cam2_from_cam1``; pixel
coordinates of the image K describes, integer coordinates at pixel centres.
"""

from .export import MESH_FORMATS, SaveSummary, render_scene, save_scene
from .lift import lift_pixels, mask_cells, mask_pixels
from .merge import merge_plane_pairs, merged_layout, pose_consistent_matches
from .mesh import FRUSTUM_COLOURS, SceneMesh, plane_colours, scene_mesh
from .scene import MAX_DEPTH_M, MIN_OFFSET_M, PlanarScene, PlaneExtent, ground_truth_scene, reconstruct

__all__ = [
    "FRUSTUM_COLOURS",
    "MAX_DEPTH_M",
    "MESH_FORMATS",
    "MIN_OFFSET_M",
    "PlanarScene",
    "PlaneExtent",
    "SaveSummary",
    "SceneMesh",
    "ground_truth_scene",
    "lift_pixels",
    "mask_cells",
    "mask_pixels",
    "merge_plane_pairs",
    "merged_layout",
    "plane_colours",
    "pose_consistent_matches",
    "reconstruct",
    "render_scene",
    "save_scene",
    "scene_mesh",
]
