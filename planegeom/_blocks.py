"""Reused POSIX shared-memory blocks that carry a parallel run's pickled chunks from its worker
processes to the parent.

A block made for each chunk costs a page fault per 4 kB page on both sides, the worker's with the page
zeroed: making and filling one for a 2.3 MB ``mp3d-realistic-train`` chunk took 2.3 to 2.7 ms against
0.8 to 0.9 ms to reopen and fill a block made before, and the parent spent 0.5 ms mapping and freeing
a new block against nothing for one it keeps mapped (timed in one process on one core). So the
parent keeps the blocks it has read mapped and offers each new task a free one (``BlockPool.offer``);
a worker writes into the offered block when the chunk fits and makes a larger one when it does not
(``write``), and the parent then frees the smaller one. Workers keep no mapping between tasks, so a
freed block is gone from every process. Python's pool passes the parent only the block's name and
the chunk's size (through its result pipe the parent would spend about twice the CPU time per pair
receiving the pickle itself).

A worker writes a chunk into its block with one ``pwrite`` on the block's file in ``/dev/shm`` where
there is one (Linux), not through a new mapping, which would fault in every page of it again: 0.25
ms for a 2.4 MB chunk against 1.1 to 2.1 ms (one process on one core). Chunks are pickled by ``dumps``,
which stores a plain array as its raw bytes beside its dtype and shape (``_array_reduce``): numpy's own
reduction costs about 2 us per array and a pair holds about 30 small ones, so a chunk's pickling and
unpickling took about half as long (``mp3d-realistic-train``, one core).
"""

from __future__ import annotations

import copyreg
import io
import os
import pickle
from multiprocessing import shared_memory

import numpy as np

#: A new block holds its chunk plus this share of headroom (chunks of one preset vary by about 1.5x),
#: rounded up to whole 64 kB.
_HEADROOM = 1.25
_ROUND = 1 << 16


def _block_size(nbytes: int) -> int:
    return max(1, -(-int(nbytes * _HEADROOM) // _ROUND)) * _ROUND


def _array_from_bytes(data, dtype: np.dtype, shape: tuple) -> np.ndarray:
    """The array ``_array_reduce`` stored: read-only when ``data`` is bytes, writeable for a bytearray
    (as numpy's own pickling gives it back)."""
    out = np.frombuffer(data, dtype)
    out.shape = shape
    return out


def _array_reduce(a: np.ndarray):
    """Pickle reduction of a C-contiguous plain array without Python objects as (raw bytes, dtype,
    shape); other arrays reduce as numpy does."""
    flags, dtype = a.flags, a.dtype
    if type(a) is np.ndarray and flags.c_contiguous and not dtype.hasobject:
        return _array_from_bytes, (bytearray(a) if flags.writeable else a.tobytes(), dtype, a.shape)
    return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)


class _ChunkPickler(pickle.Pickler):
    dispatch_table = {**copyreg.dispatch_table, np.ndarray: _array_reduce}


def dumps(obj) -> bytes:
    """``obj`` pickled for ``write`` (``pickle.loads`` reads it back, with equal arrays: the same
    dtype, shape, bytes and writeability)."""
    out = io.BytesIO()
    _ChunkPickler(out, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return out.getvalue()


#: Where POSIX shared-memory blocks are files (Linux), so that ``write`` can write to the file.
_SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else None


def write(data: bytes, offer: tuple[str, int] | None) -> tuple[str, int]:
    """In a worker: put ``data`` into the offered block (name, size in bytes) when it fits, else into a
    new block (which outlives this process's handle until the parent frees it). Returns (name of the
    block used, len(data))."""
    fits = offer is not None and len(data) <= offer[1]
    block = None if fits else shared_memory.SharedMemory(create=True, size=_block_size(len(data)))
    name = offer[0] if fits else block.name
    if _SHM_DIR is not None:   # through the file: no mapping to fault in
        if block is not None:
            block.close()
        fd = os.open(os.path.join(_SHM_DIR, name.lstrip("/")), os.O_WRONLY)
        try:
            view, done = memoryview(data), 0
            while done < len(data):
                done += os.pwrite(fd, view[done:], done)
        finally:
            os.close(fd)
        return name, len(data)
    block = block or shared_memory.SharedMemory(name=name)
    try:
        block.buf[:len(data)] = data
    finally:
        block.close()
    return name, len(data)


class BlockPool:
    """The parent's side: the blocks it has read (kept mapped) and which of them are free."""

    def __init__(self):
        self._mapped: dict[str, shared_memory.SharedMemory] = {}
        self._free: list[str] = []

    def offer(self) -> tuple[str, int] | None:
        """A free block for the next task, as (name, size in bytes), or None when there is none."""
        if not self._free:
            return None
        name = self._free.pop()
        return name, self._mapped[name].size

    def take(self, handle: tuple[str, int], offer: tuple[str, int] | None, *, load: bool = True):
        """The object pickled in ``handle`` (a ``write`` result for a task given ``offer``), or None
        when not ``load``; the block is then free again. An offered block the task did not use (too
        small) is freed for good."""
        name, size = handle
        if offer is not None and offer[0] != name:
            self._release(offer[0])
        if name not in self._mapped:
            self._mapped[name] = shared_memory.SharedMemory(name=name)
        try:
            if load:
                with self._mapped[name].buf[:size] as view:
                    return pickle.loads(view)
            return None
        finally:
            self._free.append(name)

    def _release(self, name: str) -> None:
        block = self._mapped.pop(name)
        block.close()
        block.unlink()

    def close(self) -> None:
        """Free every block (call once no task holds one)."""
        self._free.clear()
        for name in list(self._mapped):
            self._release(name)
