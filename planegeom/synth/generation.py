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

from collections.abc import Iterator

from .. import validate
from . import render
from .dataset import PairItem
from .observations import room_items
from .presets import SyntheticPreset, get_preset
from .workers import WorkerPool

__all__ = ["generate", "generate_pair", "stream"]


class _RoomCache:
    """The last room's pairs (``room_items``): consecutive pairs of one room reuse them."""

    def __init__(self):
        self.key = None
        self.value = None

    def get(self, preset: SyntheticPreset, seed: int, room: int) -> list[PairItem]:
        if self.key is None or self.key[0] is not preset or self.key[1:] != (seed, room):
            self.key, self.value = (preset, seed, room), room_items(preset, seed, room)
        return self.value


def generate_pair(preset: SyntheticPreset, seed: int, index: int, *, cache: _RoomCache | None = None) -> PairItem:
    """Pair ``index`` of the set (preset, seed): the problem and its ground truth."""
    cache = _RoomCache() if cache is None else cache
    return cache.get(preset, seed, index // preset.pairs_per_room)[index % preset.pairs_per_room]


def _init_worker() -> None:
    """Set up a worker of a parallel run, one process per CPU: one thread for ray casting and for BLAS
    (OpenBLAS would run the large products of RGB shading on a thread per CPU in every worker, which
    made parallel RGB sets slower than serial ones)."""
    from threadpoolctl import threadpool_limits

    render.ray_threads = 1
    threadpool_limits(1)   # for this process's lifetime


def _generate_chunk(args) -> list[PairItem]:
    preset, seed, indices = args
    cache = _RoomCache()
    return [generate_pair(preset, seed, i, cache=cache) for i in indices]


def _parallel_chunks(preset: SyntheticPreset, seed: int, chunks: Iterator[list[int]], workers: int) -> Iterator[list[PairItem]]:
    """The items of each index chunk, in order, made by ``workers`` processes. A bounded window of
    chunks is in flight: deep enough that a slow room does not leave the other workers idle, shallow
    with 640 x 480 images. Closing the iterator stops the workers."""
    with WorkerPool(workers, _init_worker) as pool:
        yield from pool.ordered(_generate_chunk, ((preset, seed, chunk) for chunk in chunks),
                                window=(2 if preset.rgb else 8) * workers)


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
        validate.integer(v, name, minimum=low)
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
    (the same items as serially). Closing a parallel stream (or dropping it, or the interpreter
    exiting) stops its workers."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    validate.integer(workers, "workers", minimum=1)
    validate.integer(start, "start", minimum=0)
    if workers == 1:
        cache = _RoomCache()
        i = start
        while True:
            yield generate_pair(preset, seed, i, cache=cache)
            i += 1
    for items in _parallel_chunks(preset, seed, (list(c) for c in _chunks(start, None, _chunk_step(preset))), workers):
        yield from items
