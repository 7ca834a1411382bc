"""The synthetic sparse-view benchmark: presets, and pairs generated from them (serial or parallel).

A preset is a frozen bundle of knobs: the room generator, the camera-pair sampler, the renderer's
resolutions, the visibility threshold, the overlap window and the observation models (detection,
appearance, matching, initial pose, template classifier). Pair i of ``generate(preset, n, seed)``
depends only on (preset, seed, i): it is pair ``i % preset.pairs_per_room`` of room
``i // preset.pairs_per_room``, whose scene comes from ``SeedSequence([seed, 2, room, attempt])`` and
whose camera pairs from ``SeedSequence([seed, 3, room, attempt])``; its observations come from
``SeedSequence([seed, 1, i, stream])``, except what is drawn for a whole room from the streams of its
first pair: the detections of all its first views, those of all its second views, the key of its
appearance codes, the initial poses and the classifier outputs (with one pair per room, each pair's
own draws). Pairs are made a room at a time, so the same preset and seed give the same bytes in any
order, serial or in parallel.

Per room: draw the scene; draw relative poses ``cam2_from_cam1`` from the templates, each tried at
random camera-1 placements in free space; reject a candidate when camera 2 is outside the room or
inside furniture, when the image overlap is outside ``overlap_range`` or when fewer than
``min_matches`` planes are visible in both views (over ``min_area_fraction`` of each image). Per pair:
appearance embeddings (codes shared by the room's pairs) and candidate matches (a Sinkhorn matcher
batches a room's pairs); per room: the detections, the initial poses and the template classifier.

Convention: OpenCV cameras, metres, ``cam2_from_cam1``; K is the 640 x 480 MP3D intrinsics for every
preset (masks at a lower resolution cover the same field of view, see ``render.scale_intrinsics``).
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import weakref
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from . import _blocks, _checks, _version
from .camera_pairs import CAMERA_PRESETS, CameraPairConfig, first_camera_candidates, sample_relative_poses
from .dataset import GroundTruth, PairItem
from .observe import (
    AppearanceModel,
    CandidateMatches,
    CorruptedMatcher,
    DetectionModel,
    IdentityInit,
    PlaneLabels,
    RegressionInit,
    SinkhornMatcher,
    TemplateInit,
)
from .observe.matching import _true_matches
from .planes import PlaneSet
from .pose import Pose
from .problem import MP3D_K, PairProblem
from .scenes import RoomConfig, generate_scene
from .render import scale_intrinsics
from .views import _views_cannot_overlap, image_overlap, pair_ground_truth, shared_planes

__all__ = ["SyntheticPreset", "PRESETS", "get_preset", "generate", "generate_pair", "stream", "preset_meta"]

# Random streams: SeedSequence([seed, _PAIR, pair, stream]), SeedSequence([seed, _ROOM, room, attempt + 1])
# and SeedSequence([seed, _ROOM_CAMERAS, room, attempt + 1]). Every key has four entries and a non-zero
# last one: SeedSequence pads with zeros, so keys that differ only by trailing zeros would give the same
# stream.
_PAIR, _ROOM, _ROOM_CAMERAS = 1, 2, 3
_DETECT1, _DETECT2, _APPEARANCE, _INITIAL, _CLASSIFIER, _MATCHING = range(2, 8)
_BLOCK_PER_PAIR = 2  # relative poses screened together per pair still missing from a room
_MAX_BLOCK = 32  # at most this many (bounds the memory of one block's renders)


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
    scans with a bias towards wide baselines; this knob models that selection).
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

    def __post_init__(self):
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
            _checks.integer(getattr(self, name), name, minimum=0 if name == "min_matches" else 1)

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
            PRESETS[f"{family}-noise-{level}"] = make(f"{family}-noise-{level}", detection=DetectionModel.preset(level))
        PRESETS[f"{family}-realistic"] = make(f"{family}-realistic", detection=_realistic_detection(),
                                              appearance=_REALISTIC_APPEARANCE[family], matcher=_REALISTIC_MATCHER)
        # Training streams: plane sets for the pose head (which reads no masks) at 32 x 24, consecutive
        # pairs sharing a room. Their plane statistics (visible and matched planes, normal ranks, overlap)
        # stay close to the test sets' (README, Performance).
        train = dict(_TRAIN, pairs_per_room=_TRAIN_PAIRS_PER_ROOM[family])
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
#: their bytes).
DATA_VERSION = 2


def preset_meta(preset: SyntheticPreset, seed: int, n: int) -> dict:
    """JSON-serialisable description of a generated set (stored in its file)."""
    return {"preset": preset.name, "seed": int(seed), "n": int(n), "planegeom": _version.__version__,
            "data_version": DATA_VERSION, "config": json.loads(json.dumps(dataclasses.asdict(preset), default=repr))}


def _rng(seed: int, domain: int, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), domain, int(index), stream]))


class _RoomCache:
    """The last room's pairs (``_room_items``): consecutive pairs of one room reuse them."""

    def __init__(self):
        self.key = None
        self.value = None

    def get(self, preset: SyntheticPreset, seed: int, room: int) -> list[PairItem]:
        if self.key is None or self.key[0] is not preset or self.key[1:] != (seed, room):
            self.key, self.value = (preset, seed, room), _room_items(preset, seed, room)
        return self.value


def _render_pairs(renderer, w1: Pose, w2: Pose, size):
    both = Pose._unchecked(np.concatenate([w1.R, w2.R]), np.concatenate([w1.t, w2.t]))
    ids, depth = renderer.render(both, MP3D_K, size=size)
    m = len(w1)
    return ids[:m], depth[:m], ids[m:], depth[m:]


def _room_pairs(preset: SyntheticPreset, seed: int, room: int):
    """(scene, renderer, ground truths) of room ``room``: its ``pairs_per_room`` accepted camera pairs.

    Relative poses are drawn in blocks; each is tried at ``placements`` random camera-1 placements, so
    that a large but plausible motion is rejected only when no placement in the room fits it. A
    candidate is screened at ``screen_resolution`` (shared planes, overlap window, the low-overlap
    selection); each relative pose keeps its first candidate that passes, rendered at the preset's
    resolution and checked again there, so every stored pair meets every criterion. The pairs of a
    block are its first successful relative poses in draw order. When ``max_attempts`` relative poses
    per pair give too few pairs, the room is redrawn (and its pairs drawn anew).
    """
    from .render import SceneRenderer

    P, margin, need = preset.placements, preset.camera_margin_m, preset.pairs_per_room
    for redraw in range(1000):
        scene = generate_scene(_rng(seed, _ROOM, room, redraw + 1), preset.room)
        renderer = SceneRenderer(scene, threads=_ray_threads)
        rng = _rng(seed, _ROOM_CAMERAS, room, redraw + 1)
        found, budget = [], preset.max_attempts * need
        while budget > 0 and len(found) < need:
            A = min(budget, _BLOCK_PER_PAIR * (need - len(found)), _MAX_BLOCK)
            budget -= A
            rel, _, _ = sample_relative_poses(rng, preset.cameras, A)
            w1, free = first_camera_candidates(rng, scene, preset.cameras, A * P, margin=margin)
            w2 = w1.compose(Pose._unchecked(np.repeat(rel.R, P, axis=0), np.repeat(rel.t, P, axis=0)).inverse())
            free &= scene.free_space(w2.t, margin=margin)
            keep_draw = rng.random(A * P)
            cand = np.flatnonzero(free)
            found.extend(_screen_block(preset, scene, renderer, w1[cand], w2[cand], keep_draw[cand], cand // P, A,
                                       need - len(found)))
        if len(found) == need:
            return scene, renderer, found
    raise RuntimeError(f"room {room}: no {need} acceptable camera pairs in 1000 rooms; the preset's knobs "
                       "exclude every pair")


_SCREEN_ROUND = 3  # candidates per relative pose screened in one round of ``_screen_block``


def _screen_block(preset: SyntheticPreset, scene, renderer, w1: Pose, w2: Pose, keep_draw: np.ndarray,
                  attempt: np.ndarray, A: int, want: int) -> list:
    """Ground truths of the first ``want`` relative poses of a block (0 .. A - 1, in draw order) that
    have a candidate passing every criterion, each with its first such candidate.

    w1, w2: the free-space candidates (C,) in draw order, keep_draw (C,) their selection uniforms,
    attempt (C,) non-decreasing, their relative pose. Only candidates whose outcome can change the result
    are rendered: a relative pose is screened while it can still be among the first ``want`` successes,
    ``_SCREEN_ROUND`` candidates at a time. Every candidate's outcome depends on that candidate alone, so
    this gives the pairs that screening every candidate would.
    """
    K_fine = scale_intrinsics(MP3D_K, preset.resolution)
    K_screen = scale_intrinsics(MP3D_K, preset.screen_resolution)
    lo, hi = preset.overlap_range
    # Candidates whose overlap must be 0 fail the window (when it excludes 0): they need no render.
    blind = np.zeros(len(w1), dtype=bool)
    if lo > 0 and len(w1):
        blind = _views_cannot_overlap(w1.R, w1.t, w2.R, w2.t, K_screen, preset.screen_resolution, scene.bounds)
    first = np.searchsorted(attempt, np.arange(A + 1))       # candidates of pose a: first[a] .. first[a + 1] - 1
    nxt = first[:-1].copy()                                   # next unscreened candidate of each pose
    passed = [[] for _ in range(A)]                           # screened candidates that passed, not yet fine-checked
    result: dict[int, object] = {}                            # pose -> ground truth, or None when it failed
    screens: dict[int, tuple] = {}                            # screen renders and overlaps kept when they are final
    while True:
        # Poses still open, in order, while they can be among the first ``want`` successes.
        active, wins = [], 0
        for a in range(A):
            if wins + len(active) >= want:
                break
            if a in result:
                wins += result[a] is not None
            else:
                active.append(a)
        if not active:
            break
        # Fine-check the candidates that passed the screen; screen more for poses without any.
        fine, to_screen = [], []
        for a in active:
            if passed[a]:
                fine.append((a, passed[a].pop(0)))
            elif nxt[a] < first[a + 1]:
                stop = min(nxt[a] + _SCREEN_ROUND, first[a + 1])
                to_screen.extend(range(nxt[a], stop))
                nxt[a] = stop
            else:
                result[a] = None
        if fine:
            k = np.array([c for _, c in fine])
            if preset.resolution != preset.screen_resolution:
                renders = _render_pairs(renderer, w1[k], w2[k], preset.resolution)
                overlaps = image_overlap(renders[1], renders[3], w2[k].inverse().compose(w1[k]), K_fine)
                views = [tuple(x[j] for x in renders) for j in range(k.size)]
            else:
                views, overlaps = zip(*(screens.pop(c) for c in k.tolist()))
            for j, (a, c) in enumerate(fine):
                if not lo <= overlaps[j] <= hi:
                    continue
                gt = pair_ground_truth(scene, w1[c], w2[c], *views[j], K_fine, min_area_fraction=preset.min_area_fraction,
                                       overlap=overlaps[j])
                if gt.matches.shape[0] >= preset.min_matches:
                    result[a] = gt
        k = np.array(to_screen, dtype=np.int64)[~blind[to_screen]]
        if k.size:
            ids1, depth1, ids2, depth2 = screen = _render_pairs(renderer, w1[k], w2[k], preset.screen_resolution)
            ok = shared_planes(ids1, ids2, preset.min_area_fraction) >= preset.min_matches
            overlap = np.zeros(k.size)
            sel = np.flatnonzero(ok)
            overlap[sel] = image_overlap(depth1[sel], depth2[sel], w2[k[sel]].inverse().compose(w1[k[sel]]), K_screen)
            ok &= (lo <= overlap) & (overlap <= hi)
            if preset.overlap_decay is not None:
                ok &= keep_draw[k] < np.exp(-overlap / preset.overlap_decay)
            for j in np.flatnonzero(ok):
                passed[attempt[k[j]]].append(int(k[j]))
                if preset.resolution == preset.screen_resolution:   # the screening render is the final one
                    screens[int(k[j])] = tuple(x[j] for x in screen), overlap[j]
    return [result[a] for a in sorted(result) if result[a] is not None][:want]


def _room_items(preset: SyntheticPreset, seed: int, room: int) -> list[PairItem]:
    """The ``pairs_per_room`` pairs of room ``room``: its camera pairs (``_room_pairs``), then the room's
    detections (first views, then second views, each side in one draw), appearance codes, initial
    poses and classifier outputs, each pair's embeddings from its own generator; a ``SinkhornMatcher``
    matches the room's pairs in one batch. Room-wide draws come from the streams of its first pair
    (with one pair per room, exactly that pair's own)."""
    scene, renderer, gts = _room_pairs(preset, seed, room)
    first = room * preset.pairs_per_room
    views = [_gt_views(preset, renderer, gt) for gt in gts]
    dets = [preset.detection.detect_many([v[0][side] for v in views], _rng(seed, _PAIR, first, stream))
            for side, stream in ((0, _DETECT1), (1, _DETECT2))]
    poses = Pose._unchecked(np.stack([g.pose.R for g in gts]), np.stack([g.pose.t for g in gts]))
    init = preset.initial.sample(poses, _rng(seed, _PAIR, first, _INITIAL))
    cls = init if isinstance(preset.initial, TemplateInit) else \
        preset.classifier.sample(poses, _rng(seed, _PAIR, first, _CLASSIFIER))
    # The appearance codes are keyed by the first draw of the first pair's appearance stream: a plane
    # looks alike in all the room's pairs.
    rngs = [_rng(seed, _PAIR, first + k, _APPEARANCE) for k in range(len(gts))]
    codes = preset.appearance.scene_codes(rngs[0])
    seen = [_observe(preset, seed, first + k, scene, gt, views[k], (dets[0][k], dets[1][k]), init.pose[k],
                     tuple(p[k] for p in cls.template_probs), codes, rngs[k])
            for k, gt in enumerate(gts)]
    if isinstance(preset.matcher, SinkhornMatcher):
        candidates = preset.matcher.match_many([(o.planes1, o.planes2, o.initial) for o in seen])
    else:
        candidates = [o.candidates for o in seen]
    K = MP3D_K.copy()   # one read-only copy per room
    return [PairItem(_checks.unchecked(PairProblem, planes1=o.planes1, planes2=o.planes2, matches=c.matches,
                                       initial=o.initial, K=K, image1=o.images[0], image2=o.images[1],
                                       match_scores=c.scores, template_probs=o.template_probs,
                                       template_set=preset.cameras.templates), o.gt)
            for o, c in zip(seen, candidates)]


def _gt_views(preset: SyntheticPreset, renderer, gt) -> tuple[tuple[PlaneSet, PlaneSet], tuple]:
    """The GT plane sets the detector sees in both views of ``gt`` (with full-resolution masks for an
    RGB preset) and the two images (None without RGB)."""
    if not preset.rgb:
        return (gt.planes1, gt.planes2), (None, None)
    images = (renderer.render_rgb(gt.world_from_cam1, MP3D_K), renderer.render_rgb(gt.world_from_cam2, MP3D_K))
    batch = lambda w: Pose._unchecked(w.R[None], w.t[None])
    ids1, _, ids2, _ = _render_pairs(renderer, batch(gt.world_from_cam1), batch(gt.world_from_cam2), (640, 480))
    planes = tuple(PlaneSet(ps.normals, ps.offsets, masks=ids[0][None] == idv[:, None, None])
                   for ps, ids, idv in ((gt.planes1, ids1, gt.ids1), (gt.planes2, ids2, gt.ids2)))
    return planes, images


@dataclass(frozen=True, eq=False)
class _Observed:
    """One pair's observations: detected planes with embeddings, the initial pose, the classifier's
    probabilities, the RGB images (or None), the ground truth and, from a per-pair matcher, the
    candidate matches (None when the matcher works per room)."""

    planes1: PlaneSet
    planes2: PlaneSet
    initial: Pose
    template_probs: tuple
    images: tuple
    gt: GroundTruth
    candidates: object


def _observe(preset: SyntheticPreset, seed: int, index: int, scene, gt, views: tuple, dets: tuple, initial: Pose,
             template_probs: tuple, codes, appearance_rng) -> _Observed:
    """Observations of pair ``index`` (ground truth ``gt`` of ``_room_pairs``, the GT planes and images
    of ``_gt_views``; its detections, initial pose, classifier probabilities and appearance codes drawn
    per room), its embeddings from ``appearance_rng``."""
    gt_planes, images = views
    det1, det2 = dets
    # The scene's own plane ids and surfaces: no checks
    labels = [PlaneLabels._of(d, ids, scene.plane_surface[ids]) for d, ids in ((det1, gt.ids1), (det2, gt.ids2))]
    emb1, emb2 = preset.appearance.embed(labels[0], labels[1], appearance_rng, codes=codes)
    # The detected planes with the appearance model's float64 (M, dim) embeddings.
    p1 = PlaneSet._trusted(det1.planes.normals, det1.planes.offsets, det1.planes.masks, emb1)
    p2 = PlaneSet._trusted(det2.planes.normals, det2.planes.offsets, det2.planes.masks, emb2)
    matches = _true_matches(det1.source, det2.source, gt.matches)   # the detector's own sources: no checks
    cand = None
    if preset.matcher == "oracle":   # ``oracle_matches``: the true matches, score 1
        cand = CandidateMatches(matches, np.ones(matches.shape[0]))
    elif isinstance(preset.matcher, CorruptedMatcher):
        cand = preset.matcher.match(det1.source, det2.source, gt.matches, _rng(seed, _PAIR, index, _MATCHING),
                                    embeddings1=emb1, embeddings2=emb2)
    truth = GroundTruth(pose=gt.pose, matches=matches,
                        planes1=gt_planes[0], planes2=gt_planes[1], gt_matches=gt.matches,
                        source1=det1.source, source2=det2.source, overlap=gt.overlap, rank=gt.rank,
                        world_from_cam1=gt.world_from_cam1, world_from_cam2=gt.world_from_cam2)
    return _Observed(p1, p2, initial, template_probs, images, truth, cand)


def generate_pair(preset: SyntheticPreset, seed: int, index: int, *, cache: _RoomCache | None = None) -> PairItem:
    """Pair ``index`` of the set (preset, seed): the problem and its ground truth."""
    cache = _RoomCache() if cache is None else cache
    return cache.get(preset, seed, index // preset.pairs_per_room)[index % preset.pairs_per_room]


#: Ray-casting threads of this process's renderers (None: as many as its CPUs); 1 in the processes of a
#: parallel run, which share the CPUs one process per CPU (``_init_worker``).
_ray_threads: int | None = None


def _init_worker() -> None:
    """Set up a worker of a parallel run, one process per CPU: one thread for ray casting and for BLAS
    (OpenBLAS otherwise runs the large products of RGB shading on a thread per CPU in every worker: a
    40-pair RGB set took 19 to 21 s with 2 workers against 12 to 15 s serially, and 9 to 11 s with
    this)."""
    global _ray_threads
    from threadpoolctl import threadpool_limits

    _ray_threads = 1
    threadpool_limits(1)   # for this process's lifetime


def _generate_chunk(args) -> list[PairItem]:
    preset, seed, indices = args
    cache = _RoomCache()
    return [generate_pair(preset, seed, i, cache=cache) for i in indices]


def _generate_block(args) -> tuple[str, int]:
    """``_generate_chunk`` in a worker process, its items pickled into a shared-memory block
    (``_blocks.write``; args end with the block the parent offers, or None, and the prefix of new
    blocks' names)."""
    *chunk_args, offer, prefix = args
    return _blocks.write(_generate_chunk(chunk_args), offer, prefix)


def _parallel_chunks(preset: SyntheticPreset, seed: int, chunks: Iterator[list[int]], workers: int) -> Iterator[list[PairItem]]:
    """The items of each index chunk, in order, made by ``workers`` processes. A bounded window of
    chunks is in flight: deep enough that a slow room does not leave the other workers idle, shallow
    with 640 x 480 images. Closing the iterator early waits for the chunks in flight (about a second);
    every shared-memory block is freed on the way out, also after an error."""
    import collections
    import multiprocessing as mp

    blocks = _blocks.BlockPool()
    # An error stops the pool; a block a worker made but had not yet handed over is then freed by
    # multiprocessing's resource tracker when the interpreter exits.
    with mp.get_context("spawn").Pool(workers, _init_worker) as pool:
        window: collections.deque = collections.deque()

        def submit() -> bool:
            chunk = next(chunks, None)
            if chunk is not None:
                offer = blocks.offer()
                window.append((pool.apply_async(_generate_block, ((preset, seed, chunk, offer, blocks.prefix),)), offer))
            return chunk is not None

        try:
            for _ in range((2 if preset.rgb else 8) * workers):
                if not submit():
                    break
            while window:
                task, offer = window.popleft()
                items = blocks.take(task.get(), offer)
                submit()
                yield items
        finally:
            for task, offer in window:
                task.wait()
                if task.successful():
                    blocks.take(task.get(), offer, load=False)
            blocks.close()


def _chunk_step(preset: SyntheticPreset) -> int:
    """Pairs per worker chunk: whole rooms, at least 8 pairs."""
    return preset.pairs_per_room * -(-8 // preset.pairs_per_room)


def _chunks(start: int, stop: int | None, step: int) -> Iterator[range]:
    """Consecutive index ranges from ``start`` (to ``stop``, or without end) split at multiples of
    ``step`` (a ``_chunk_step``, so at room boundaries): no chunk makes a room's pairs twice."""
    lo = start
    while stop is None or lo < stop:
        hi = (lo // step + 1) * step
        yield range(lo, hi if stop is None else min(hi, stop))
        lo = hi


def generate(preset: SyntheticPreset | str, n: int, seed: int = 0, *, workers: int = 1, progress: bool = False,
             start: int = 0) -> list[PairItem]:
    """Pairs ``start .. start + n - 1`` of the set (preset, seed); ``workers`` > 1 uses processes
    (identical output); ``progress`` shows a bar."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    if not isinstance(preset, SyntheticPreset):
        raise ValueError(f"preset: expected a SyntheticPreset or a preset name, got {type(preset).__name__}")
    for name, v, low in (("n", n, 0), ("seed", seed, 0), ("workers", workers, 1), ("start", start, 0)):
        _checks.integer(v, name, minimum=low)
    from tqdm import tqdm

    chunks = [list(c) for c in _chunks(start, start + n, _chunk_step(preset))]
    bar = tqdm(total=n, desc=f"generate {preset.name}", unit="pair", disable=not progress, leave=False)
    out: list[PairItem] = []
    try:
        if workers == 1 or not chunks:   # no chunk: no pool to start
            cache = _RoomCache()
            for chunk in chunks:
                out.extend(generate_pair(preset, seed, i, cache=cache) for i in chunk)
                bar.update(len(chunk))
        else:
            for items in _parallel_chunks(preset, seed, iter(chunks), workers):
                out.extend(items)
                bar.update(len(items))
    finally:
        bar.close()
    return out


def stream(preset: SyntheticPreset | str, seed: int = 0, *, start: int = 0, workers: int = 1) -> Iterator[PairItem]:
    """An endless stream of pairs ``start, start + 1, ...`` of (preset, seed), for training; with
    ``workers`` > 1 the pairs are made by processes, in chunks of whole rooms, and arrive in order
    (the same items as serially). Closing a parallel stream waits for the chunks in flight (about a
    second) and frees the shared-memory blocks that carried them (``_blocks``); a parallel stream still
    open when the interpreter exits is closed then."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    _checks.integer(workers, "workers", minimum=1)
    _checks.integer(start, "start", minimum=0)
    if workers == 1:
        cache = _RoomCache()
        i = start
        while True:
            yield generate_pair(preset, seed, i, cache=cache)
            i += 1
    runs = _closed_at_exit(_parallel_chunks(preset, seed, (list(c) for c in _chunks(start, None, _chunk_step(preset))),
                                            workers))
    for items in runs:
        yield from items


#: Parallel runs of open streams (``_closed_at_exit``).
_open_runs: weakref.WeakSet = weakref.WeakSet()


def _closed_at_exit(run: Iterator) -> Iterator:
    """``run`` (a ``_parallel_chunks`` iterator), to be closed when the interpreter exits with it still
    open. That runs before multiprocessing's own exit handler stops the pool; after it, the run's
    clean-up would wait forever for the chunks in flight."""
    import multiprocessing.util  # noqa: F401  (registers multiprocessing's exit handler; the last registered runs first)

    atexit.unregister(_close_open_runs)
    atexit.register(_close_open_runs)
    _open_runs.add(run)
    return run


def _close_open_runs() -> None:
    for run in list(_open_runs):
        run.close()
