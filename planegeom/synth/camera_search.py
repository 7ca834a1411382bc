"""Camera pairs of a room: relative poses from the templates, placed in free space and screened.

Per room: draw the scene; draw relative poses ``cam2_from_cam1`` from the templates in blocks, each
tried at random camera-1 placements in free space; reject a candidate when camera 2 is outside the
room or inside furniture, when the image overlap is outside ``overlap_range`` or when fewer than
``min_matches`` planes are visible in both views (over ``min_area_fraction`` of each image). Only
the candidates whose outcome can change the result are rendered (``_screen_block``).

Convention: OpenCV cameras, metres, ``cam2_from_cam1``; K is the 640 x 480 MP3D intrinsics (masks at
a lower resolution cover the same field of view, ``planegeom.scale_intrinsics``).
"""

from __future__ import annotations

import numpy as np

from ..camera import MP3D_K, scale_intrinsics
from ..pose import Pose
from . import render
from .camera_pairs import first_camera_candidates, sample_relative_poses
from .presets import SyntheticPreset
from .layout import generate_scene
from .seeds import ROOM, ROOM_CAMERAS, stream_rng
from .views import _views_cannot_overlap, image_overlap, pair_ground_truth, shared_planes

__all__ = ["room_camera_pairs"]

_BLOCK_PER_PAIR = 2  # relative poses screened together per pair still missing from a room
_MAX_BLOCK = 32  # at most this many (bounds the memory of one block's renders)


def _render_pairs(renderer, w1: Pose, w2: Pose, size):
    both = Pose.trusted(np.concatenate([w1.R, w2.R]), np.concatenate([w1.t, w2.t]))
    ids, depth = renderer.render(both, MP3D_K, size=size)
    m = len(w1)
    return ids[:m], depth[:m], ids[m:], depth[m:]


def room_camera_pairs(preset: SyntheticPreset, seed: int, room: int):
    """(scene, renderer, ground truths) of room ``room``: its ``pairs_per_room`` accepted camera pairs.

    Relative poses are drawn in blocks; each is tried at ``placements`` random camera-1 placements, so
    that a large but plausible motion is rejected only when no placement in the room fits it. A
    candidate is screened at ``screen_resolution`` (shared planes, overlap window, the low-overlap
    selection); each relative pose keeps its first candidate that passes, rendered at the preset's
    resolution and checked again there, so every stored pair meets every criterion. The pairs of a
    block are its first successful relative poses in draw order. When ``max_attempts`` relative poses
    per pair give too few pairs, the room is redrawn (and its pairs drawn anew).
    """
    P, margin, need = preset.placements, preset.camera_margin_m, preset.pairs_per_room
    for redraw in range(1000):
        scene = generate_scene(stream_rng(seed, ROOM, room, redraw + 1), preset.room)
        renderer = render.SceneRenderer(scene, threads=render.ray_threads)
        rng = stream_rng(seed, ROOM_CAMERAS, room, redraw + 1)
        found, budget = [], preset.max_attempts * need
        while budget > 0 and len(found) < need:
            A = min(budget, _BLOCK_PER_PAIR * (need - len(found)), _MAX_BLOCK)
            budget -= A
            rel, _, _ = sample_relative_poses(rng, preset.cameras, A)
            w1, free = first_camera_candidates(rng, scene, preset.cameras, A * P, margin=margin)
            w2 = w1.compose(Pose.trusted(np.repeat(rel.R, P, axis=0), np.repeat(rel.t, P, axis=0)).inverse())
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

