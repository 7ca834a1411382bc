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
import weakref
from collections.abc import Iterator

from .. import validate
from . import _blocks, render
from .dataset import PairItem
from .observations import room_items
from .presets import SyntheticPreset, get_preset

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
    (OpenBLAS otherwise runs the large products of RGB shading on a thread per CPU in every worker: a
    40-pair RGB set took 19 to 21 s with 2 workers against 12 to 15 s serially, and 9 to 11 s with
    this)."""
    from threadpoolctl import threadpool_limits

    render.ray_threads = 1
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
    (the same items as serially). Closing a parallel stream waits for the chunks in flight (about a
    second) and frees the shared-memory blocks that carried them (``_blocks``); a parallel stream still
    open when the interpreter exits is closed then."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    validate.integer(workers, "workers", minimum=1)
    validate.integer(start, "start", minimum=0)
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
