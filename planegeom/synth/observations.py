"""Observation assembly: a room's camera pairs in, the ``PairItem``s a refiner and a benchmark see out.

Per room, from the streams of its first pair (``planegeom.synth.seeds``): the detections of all its
first views, those of all its second views, the key of its appearance codes, the initial poses and
the classifier outputs; per pair: its embeddings and (for a per-pair matcher) its candidate matches;
a Sinkhorn matcher matches the room's pairs in one batch. With one pair per room, each pair draws
exactly its own.

Convention: OpenCV cameras, metres, ``cam2_from_cam1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import MP3D_K
from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem
from .camera_search import _render_pairs, room_camera_pairs
from .dataset import GroundTruth, PairItem
from .observe import CandidateMatches, CorruptedMatcher, PlaneLabels, SinkhornMatcher, TemplateInit
from .observe.candidates import _true_matches
from .presets import SyntheticPreset
from .seeds import APPEARANCE, CLASSIFIER, DETECT1, DETECT2, INITIAL, MATCHING, PAIR, stream_rng

__all__ = ["room_items"]


def room_items(preset: SyntheticPreset, seed: int, room: int) -> list[PairItem]:
    """The ``pairs_per_room`` pairs of room ``room``: its camera pairs (``room_camera_pairs``), then the room's
    detections (first views, then second views, each side in one draw), appearance codes, initial
    poses and classifier outputs, each pair's embeddings from its own generator; a ``SinkhornMatcher``
    matches the room's pairs in one batch. Room-wide draws come from the streams of its first pair
    (with one pair per room, exactly that pair's own)."""
    scene, renderer, gts = room_camera_pairs(preset, seed, room)
    first = room * preset.pairs_per_room
    views = [_gt_views(preset, renderer, gt) for gt in gts]
    dets = [preset.detection.detect_many([v[0][side] for v in views], stream_rng(seed, PAIR, first, stream))
            for side, stream in ((0, DETECT1), (1, DETECT2))]
    poses = Pose.trusted(np.stack([g.pose.R for g in gts]), np.stack([g.pose.t for g in gts]))
    init = preset.initial.sample(poses, stream_rng(seed, PAIR, first, INITIAL))
    cls = init if isinstance(preset.initial, TemplateInit) else \
        preset.classifier.sample(poses, stream_rng(seed, PAIR, first, CLASSIFIER))
    # The appearance codes are keyed by the first draw of the first pair's appearance stream: a plane
    # looks alike in all the room's pairs.
    rngs = [stream_rng(seed, PAIR, first + k, APPEARANCE) for k in range(len(gts))]
    codes = preset.appearance.scene_codes(rngs[0])
    seen = [_observe(preset, seed, first + k, scene, gt, views[k], (dets[0][k], dets[1][k]), init.pose[k],
                     tuple(p[k] for p in cls.template_probs), codes, rngs[k])
            for k, gt in enumerate(gts)]
    if isinstance(preset.matcher, SinkhornMatcher):
        candidates = preset.matcher.match_many([(o.planes1, o.planes2, o.initial) for o in seen])
    else:
        candidates = [o.candidates for o in seen]
    K = MP3D_K.copy()   # one read-only copy per room
    return [PairItem(PairProblem.trusted(planes1=o.planes1, planes2=o.planes2, matches=c.matches,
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
    batch = lambda w: Pose.trusted(w.R[None], w.t[None])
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
    """Observations of pair ``index`` (ground truth ``gt`` of ``room_camera_pairs``, the GT planes and images
    of ``_gt_views``; its detections, initial pose, classifier probabilities and appearance codes drawn
    per room), its embeddings from ``appearance_rng``."""
    gt_planes, images = views
    det1, det2 = dets
    # The scene's own plane ids and surfaces: no checks
    labels = [PlaneLabels._of(d, ids, scene.plane_surface[ids]) for d, ids in ((det1, gt.ids1), (det2, gt.ids2))]
    emb1, emb2 = preset.appearance.embed(labels[0], labels[1], appearance_rng, codes=codes)
    # The detected planes with the appearance model's float64 (M, dim) embeddings.
    p1 = PlaneSet.trusted(det1.planes.normals, det1.planes.offsets, det1.planes.masks, emb1)
    p2 = PlaneSet.trusted(det2.planes.normals, det2.planes.offsets, det2.planes.masks, emb2)
    matches = _true_matches(det1.source, det2.source, gt.matches)   # the detector's own sources: no checks
    cand = None
    if preset.matcher == "oracle":   # ``oracle_matches``: the true matches, score 1
        cand = CandidateMatches(matches, np.ones(matches.shape[0]))
    elif isinstance(preset.matcher, CorruptedMatcher):
        cand = preset.matcher.match(det1.source, det2.source, gt.matches, stream_rng(seed, PAIR, index, MATCHING),
                                    embeddings1=emb1, embeddings2=emb2)
    truth = GroundTruth(pose=gt.pose, matches=matches,
                        planes1=gt_planes[0], planes2=gt_planes[1], gt_matches=gt.matches,
                        source1=det1.source, source2=det2.source, overlap=gt.overlap, rank=gt.rank,
                        world_from_cam1=gt.world_from_cam1, world_from_cam2=gt.world_from_cam2)
    return _Observed(p1, p2, initial, template_probs, images, truth, cand)

