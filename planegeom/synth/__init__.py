"""planegeom.synth: the synthetic sparse-view benchmark, the data wing of planegeom.

Indoor rooms built from planar polygons, rendered with Open3D's ray caster into per-pixel plane ids
and depth (and RGB on request), camera pairs with the relative-pose statistics of Matterport3D and
ScanNet, seeded observation models (detections, appearance embeddings, candidate matches, initial
poses), the named presets, generation (serial or in worker processes, the same bytes either way), the
set file format and the realism statistics. Imported only when asked for: ``import planegeom`` never
loads it. Needs the ``render`` extra (Open3D, numba) to render; presets, files and random pairs do not.

Modules, one job each: ``presets`` (the named presets), ``scene`` (``Scene``, ``RoomConfig``),
``layout`` (drawing a room), ``mesh`` (its triangles), ``render`` (ray casting, RGB), ``textures``,
``camera_pairs`` (relative poses and first cameras), ``camera_search`` (screening a room's pairs),
``views`` (visibility, overlap, per-pair ground truth), ``observe`` (the observation models),
``observations`` (assembling a room's ``PairItem``s), ``seeds`` (the keyed random streams),
``generation`` (``generate``, ``stream`` and the worker pool), ``dataset`` (the npz set format),
``realism`` (set statistics against the realism targets), ``random_pairs`` (random plane pairs
without scenes, for the core's benchmarks).

Convention: OpenCV camera frames, metres, planes ``n . X = d`` with d > 0, poses ``cam2_from_cam1``.
"""

from . import observe
from .dataset import FORMAT, Dataset, GroundTruth, PairItem, load_dataset, save_dataset
from .generation import generate, generate_pair, stream
from .layout import generate_scene
from .presets import DATA_VERSION, PRESETS, SyntheticPreset, get_preset, preset_meta
from .random_pairs import RandomPairs, RandomPairsConfig, random_pairs
from .realism import SetStatistics, check_targets, format_report, set_statistics, targets_for
from .scene import FURNITURE_KINDS, PLANE_KINDS, RoomConfig, Scene

__all__ = [
    "observe",
    "FORMAT", "Dataset", "GroundTruth", "PairItem", "load_dataset", "save_dataset",
    "generate", "generate_pair", "stream",
    "generate_scene",
    "DATA_VERSION", "PRESETS", "SyntheticPreset", "get_preset", "preset_meta",
    "RandomPairs", "RandomPairsConfig", "random_pairs",
    "SetStatistics", "check_targets", "format_report", "set_statistics", "targets_for",
    "FURNITURE_KINDS", "PLANE_KINDS", "RoomConfig", "Scene",
]
