"""The named presets of the synthetic benchmark: every knob of a pair set, and the registry.

A preset is a frozen bundle of knobs: the room generator, the camera-pair sampler, the renderer's
resolutions, the visibility threshold, the overlap window and the observation models (detection,
appearance, matching, initial pose, template classifier). The same preset and seed always give the
same pairs (``planegeom.synth.generate``).

Convention: OpenCV cameras, metres, ``cam2_from_cam1``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from .. import __version__, validate
from .camera_pairs import CAMERA_PRESETS, CameraPairConfig
from .observe import (
    AppearanceModel,
    CorruptedMatcher,
    DetectionModel,
    IdentityInit,
    RegressionInit,
    SinkhornMatcher,
    TemplateInit,
)
from .scene import RoomConfig

__all__ = ["KINDS", "SPLITS", "SyntheticPreset", "PRESETS", "get_preset", "preset_meta", "DATA_VERSION", "MP3D_ROOMS", "SCANNET_ROOMS"]


#: What a preset's observations are (``SyntheticPreset.kind``) and which split it belongs to.
KINDS = ("like", "noise", "realistic")
SPLITS = ("test", "train")


@dataclass(frozen=True)
class SyntheticPreset:
    """Every knob of a synthetic pair set.

    matcher: "oracle", a ``CorruptedMatcher`` or a ``SinkhornMatcher``; initial: the initial-pose
    model; classifier: the template classifier whose probabilities go into
    ``PairProblem.template_probs`` (when ``initial`` is a ``TemplateInit`` its own result is used);
    resolution: (W, H) of the plane-id / depth renders and of the masks; screen_resolution: (W, H) of
    the coarse render that screens candidate pairs (at most ``resolution``); rgb: also render 640 x 480
    textured images (masks then come at 640 x 480); min_area_fraction: share of the image a plane must
    cover to count as visible; overlap_range: accepted image overlap; min_matches: least number of
    planes visible in both views; pairs_per_room: consecutive pairs sharing a room; max_attempts:
    relative poses tried per pair before the room is redrawn; placements: camera-1 placements tried per
    relative pose; camera_margin_m: least distance of both cameras from walls, floor, ceiling and
    furniture; overlap_decay: None, or a selection preference for low overlap: a candidate pair with
    overlap o is kept with probability exp(-o / overlap_decay) (real pair sets were selected from
    scans with a bias towards wide baselines; this knob models that selection); kind: what its
    observations are, one of ``KINDS`` ("like": exact planes with oracle matching, "noise": the paper's
    plane-noise ablation with oracle matching, "realistic": detection noise, misses, spurious planes
    and a matcher); split: "test" or "train" (training streams, other rooms; options are tuned there).
    The family ("mp3d" or "scannet") is that of the camera templates, ``family``.
    """

    name: str
    room: RoomConfig = field(default_factory=RoomConfig)
    cameras: CameraPairConfig = field(default_factory=CameraPairConfig)
    detection: DetectionModel = field(default_factory=DetectionModel)
    appearance: AppearanceModel = field(default_factory=AppearanceModel)
    matcher: object = "oracle"
    initial: object = field(default_factory=lambda: RegressionInit.preset("mp3d"))
    classifier: TemplateInit = field(default_factory=lambda: TemplateInit.preset("mp3d"))
    resolution: tuple[int, int] = (160, 120)
    screen_resolution: tuple[int, int] = (64, 48)
    rgb: bool = False
    min_area_fraction: float = 0.01
    overlap_range: tuple[float, float] = (0.005, 0.70)
    min_matches: int = 1
    pairs_per_room: int = 1
    max_attempts: int = 60
    placements: int = 16
    camera_margin_m: float = 0.4
    overlap_decay: float | None = None
    kind: str = "like"
    split: str = "test"

    def __post_init__(self):
        validate.option(self.kind, "kind", KINDS)
        validate.option(self.split, "split", SPLITS)
        if not (self.matcher == "oracle" or isinstance(self.matcher, (CorruptedMatcher, SinkhornMatcher))):
            raise ValueError(f"matcher: expected 'oracle', a CorruptedMatcher or a SinkhornMatcher, got {self.matcher!r}")
        if not isinstance(self.initial, (RegressionInit, TemplateInit, IdentityInit)):
            raise ValueError(f"initial: expected a RegressionInit, TemplateInit or IdentityInit, got {self.initial!r}")
        if self.classifier.template_set != self.cameras.templates:
            raise ValueError(f"classifier: its template set {self.classifier.template_set!r} differs from the "
                             f"cameras' {self.cameras.templates!r}")
        for name in ("resolution", "screen_resolution"):
            W, H = getattr(self, name)
            if not (isinstance(W, int) and isinstance(H, int) and 8 <= W <= 640 and 8 <= H <= 480 and W * 3 == H * 4):
                raise ValueError(f"{name}: expected (W, H) integers with a 4:3 aspect, at most 640 x 480, got {(W, H)}")
        if self.screen_resolution[0] > self.resolution[0]:
            raise ValueError(f"screen_resolution: expected at most resolution {self.resolution}, got {self.screen_resolution}")
        if not 0 < self.min_area_fraction < 1:
            raise ValueError(f"min_area_fraction: expected a value in (0, 1), got {self.min_area_fraction}")
        if not (isinstance(self.camera_margin_m, (int, float)) and 0 < self.camera_margin_m < 2):
            raise ValueError(f"camera_margin_m: expected a distance in (0, 2) m, got {self.camera_margin_m!r}")
        if self.overlap_decay is not None and not (isinstance(self.overlap_decay, (int, float)) and self.overlap_decay > 0):
            raise ValueError(f"overlap_decay: expected None or a positive number, got {self.overlap_decay!r}")
        lo, hi = self.overlap_range
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"overlap_range: expected 0 <= low < high <= 1, got {self.overlap_range}")
        for name in ("min_matches", "pairs_per_room", "max_attempts", "placements"):
            validate.integer(getattr(self, name), name, minimum=0 if name == "min_matches" else 1)

    @property
    def family(self) -> str:
        """The dataset family the preset imitates: "mp3d" or "scannet" (its camera templates)."""
        return self.cameras.templates

    @property
    def mask_size(self) -> tuple[int, int]:
        return (640, 480) if self.rgb else self.resolution

    def replace(self, **changes) -> "SyntheticPreset":
        return dataclasses.replace(self, **changes)


#: Rooms of the MP3D-like presets: Matterport3D houses have large open rooms and many objects; these
#: ranges (with the knobs of ``_MP3D``) meet the realism targets (``planegeom.calibration``) on the
#: test set; see the README's calibration table.
MP3D_ROOMS = RoomConfig(width_range_m=(5.0, 16.0), depth_range_m=(5.0, 16.0), furniture_count_range=(8, 18),
                        window_count_range=(1, 5))
#: ScanNet scenes are single, smaller rooms, scanned hand-held.
SCANNET_ROOMS = RoomConfig(furniture_count_range=(4, 10))
_MP3D = dict(room=MP3D_ROOMS, min_area_fraction=0.003, camera_margin_m=0.8, overlap_decay=0.25)


def _mp3d(name: str, **changes) -> SyntheticPreset:
    return SyntheticPreset(name=name, **{**_MP3D, **changes})


def _scannet(name: str, **changes) -> SyntheticPreset:
    base = dict(cameras=CAMERA_PRESETS["scannet"], initial=RegressionInit.preset("scannet"),
                classifier=TemplateInit.preset("scannet"), room=SCANNET_ROOMS, min_area_fraction=0.003,
                camera_margin_m=0.6, overlap_decay=0.3)
    base.update(changes)
    return SyntheticPreset(name=name, **base)


def _realistic_detection() -> DetectionModel:
    return dataclasses.replace(DetectionModel.preset("0.1m-5deg"), miss_rate=0.15, spurious_rate=2.0)


#: The realistic presets' appearance and matcher: similar paint shares most of a code (group_share
#: 0.8) and views disagree strongly (view_noise 2.9 for MP3D-like rooms, 2.7 for the smaller
#: ScanNet-like ones), and the dustbin is cheap enough (-2) that the matcher rather guesses than
#: abstains; together they give about 50 % precision and 50 % recall.
_REALISTIC_APPEARANCE = {"mp3d": AppearanceModel(group_share=0.8, view_noise=2.9),
                         "scannet": AppearanceModel(group_share=0.8, view_noise=2.7)}
_REALISTIC_MATCHER = SinkhornMatcher(dustbin=-2.0)


#: The named presets. Test sets are ``mp3d-like`` and ``scannet-like`` (oracle matching among exact
#: detections); ``*-noise-*`` are the paper's plane-noise ablation levels with oracle matching;
#: ``*-realistic`` has detection noise, misses, spurious planes and the Sinkhorn matcher; ``*-train``
#: and ``*-realistic-train`` are their training streams (other rooms, coarse masks), on which option
#: defaults are tuned (``planegeom tune``), never on the test sets.
PRESETS: dict[str, SyntheticPreset] = {}
#: Training streams: stored at 32 x 24, candidates screened at 16 x 12. Pairs per room follow the real
#: training splits (paper Sec. 4.1): ScanNet 17237 pairs from 1210 scans, about 14 per room; MP3D
#: 31932 pairs from 61 houses of several rooms each.
_TRAIN = dict(resolution=(32, 24), screen_resolution=(16, 12))
_TRAIN_PAIRS_PER_ROOM = {"mp3d": 32, "scannet": 16}


def _register_presets() -> None:
    for family, make in (("mp3d", _mp3d), ("scannet", _scannet)):
        PRESETS[f"{family}-like"] = make(f"{family}-like")
        for level in ("0.1m-5deg", "0.2m-10deg", "0.3m-15deg"):
            PRESETS[f"{family}-noise-{level}"] = make(f"{family}-noise-{level}", detection=DetectionModel.preset(level),
                                                      kind="noise")
        PRESETS[f"{family}-realistic"] = make(f"{family}-realistic", detection=_realistic_detection(),
                                              appearance=_REALISTIC_APPEARANCE[family], matcher=_REALISTIC_MATCHER,
                                              kind="realistic")
        # Training streams: plane sets for the pose head (which reads no masks) at 32 x 24, consecutive
        # pairs sharing a room. Their plane statistics (visible and matched planes, normal ranks, overlap)
        # stay close to the test sets' (README, Performance).
        train = dict(_TRAIN, pairs_per_room=_TRAIN_PAIRS_PER_ROOM[family], split="train")
        PRESETS[f"{family}-train"] = make(f"{family}-train", **train)
        PRESETS[f"{family}-realistic-train"] = dataclasses.replace(
            PRESETS[f"{family}-realistic"], name=f"{family}-realistic-train", **train)


_register_presets()


def get_preset(name: str) -> SyntheticPreset:
    if name not in PRESETS:
        raise ValueError(f"preset: no preset called {name!r}; available: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]


#: Raised whenever a change of the generator gives other pairs for some (preset, seed): stored with every
#: generated set and cache, so a set made by other code is recognised. 2: rooms with several pairs draw
#: their detections per side at once and share their appearance codes (test sets, one pair per room, kept
#: their bytes). 3: three surfaces in four are textured (``RoomConfig.textured_share`` 0.75, was 0.5), so
#: the RGB images change; everything else keeps its bytes.
DATA_VERSION = 3


def preset_meta(preset: SyntheticPreset, seed: int, n: int) -> dict:
    """JSON-serialisable description of a generated set (stored in its file): the preset's name, family,
    kind and split, the seed, the number of pairs, the versions and every knob."""
    return {"preset": preset.name, "family": preset.family, "kind": preset.kind, "split": preset.split,
            "seed": int(seed), "n": int(n), "planegeom": __version__,
            "data_version": DATA_VERSION, "config": json.loads(json.dumps(dataclasses.asdict(preset), default=repr))}

