"""Reused POSIX shared-memory blocks that carry a parallel run's pickled chunks from its worker
processes to the parent.

A block made for each chunk costs a page fault per 4 kB page on both sides, the worker's with the page
zeroed: making and filling one for a 2.3 MB ``mp3d-realistic-train`` chunk took 2.3 to 2.7 ms against
0.8 to 0.9 ms to reopen and fill a block made before, and the parent spent 0.5 ms mapping and freeing
a new block against nothing for one it keeps mapped (timed in one process on one core). So the
parent keeps the blocks it has read mapped and offers each new task a free one (``BlockPool.offer``).
Workers keep no mapping between tasks, so a freed block is gone from every process. Python's pool
passes the parent only the block's name and the chunk's size (through its result pipe the parent
would spend about twice the CPU time per pair receiving the pickle itself).

Where blocks are files in ``/dev/shm`` (Linux), a worker pickles its chunk straight into the block's
file (``write``), which grows when the chunk does not fit, and the parent maps a grown block anew: no
mapping to fault in on the worker's side and no pickle held in memory first. Elsewhere it pickles to
bytes and writes them through a mapping of the offered block, or of a new one when they do not fit.
Either way plain arrays are pickled as their raw bytes beside their dtype and shape
(``_array_reduce``): numpy's own reduction costs about 2 us per array, and a pair holds about 30
small ones. Pickling and writing a ``mp3d-realistic-train`` chunk took a median of 104 us per pair
this way against 192 with numpy's reduction, ``pickle.dumps`` and a new mapping, and unpickling it
67 against 109 (21 interleaved rounds, one core).

Blocks are named after the run's parent process, ``pg<pid in hex>_<4 random hex digits>`` (14
characters with the leading slash, the most some BSDs allow), so the blocks of one run can be told
apart from those of other runs on the machine (and found in ``/dev/shm`` if a run is killed).
"""

from __future__ import annotations

import copyreg
import errno
import io
import os
import pickle
import secrets
from multiprocessing import shared_memory

import numpy as np

#: A block made for a pickle in memory holds it plus this share of headroom (chunks of one preset
#: vary by about 1.5x); blocks are whole multiples of 64 kB.
_HEADROOM = 1.25
_ROUND = 1 << 16

#: Where POSIX shared-memory blocks are files (Linux), which ``write`` then writes to directly.
_SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else None


def owner_prefix(pid: int | None = None) -> str:
    """The prefix of the names of the blocks of a run whose parent is process ``pid`` (default: this
    one)."""
    return f"pg{os.getpid() if pid is None else pid:x}_"


def _new_block(prefix: str, size: int) -> shared_memory.SharedMemory:
    """A new block of ``size`` bytes named ``prefix`` plus 4 random hex digits (drawn again on a clash)."""
    while True:
        try:
            return shared_memory.SharedMemory(name=prefix + secrets.token_hex(2), create=True, size=size)
        except FileExistsError:
            continue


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


class _FileWriter:
    """A file-like ``write`` that appends to file descriptor ``fd`` from offset 0 (``pwrite``)."""

    __slots__ = ("fd", "size")

    def __init__(self, fd: int):
        self.fd, self.size = fd, 0

    def write(self, data) -> int:
        view, start = memoryview(data), self.size
        while self.size - start < len(view):   # a short write leaves the rest for the next call
            self.size += os.pwrite(self.fd, view[self.size - start:], self.size)
        return len(view)


def _dump(obj, file) -> None:
    _ChunkPickler(file, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)


def dumps(obj) -> bytes:
    """``obj`` pickled as ``write`` pickles it (``pickle.loads`` reads it back, with equal arrays: the
    same dtype, shape, bytes and writeability)."""
    out = io.BytesIO()
    _dump(obj, out)
    return out.getvalue()


def write(obj, offer: tuple[str, int] | None, prefix: str) -> tuple[str, int]:
    """In a worker: pickle ``obj`` into the offered block (name, size in bytes), or into a new block
    named with the parent's ``prefix`` (``BlockPool.prefix``), which outlives this process's handle until
    the parent frees it. Returns (name of the block used, size of the pickle in bytes)."""
    if _SHM_DIR is not None:
        new = None
        if offer is None:
            new = _new_block(prefix, _ROUND)
            new.close()
        name = offer[0] if new is None else new.name
        out = _FileWriter(-1)
        try:
            out.fd = os.open(os.path.join(_SHM_DIR, name), os.O_WRONLY)   # names carry no leading slash
            try:
                _dump(obj, out)
            finally:
                os.close(out.fd)
        except BaseException as error:
            if new is not None:   # no one else knows its name
                new.unlink()
            if isinstance(error, OSError) and error.errno == errno.ENOSPC:
                raise OSError(errno.ENOSPC, f"{_SHM_DIR} is full: a chunk did not fit after {out.size} bytes; give "
                              "the shared-memory file system more room (docker: --shm-size) or use fewer "
                              "workers") from error
            raise
        return name, out.size
    data = dumps(obj)
    if offer is not None and len(data) <= offer[1]:
        block = shared_memory.SharedMemory(name=offer[0])
    else:
        block = _new_block(prefix, _block_size(len(data)))
    try:
        block.buf[:len(data)] = data
    finally:
        block.close()
    return block.name, len(data)


class BlockPool:
    """The parent's side: the blocks it has read (kept mapped) and which of them are free; ``prefix``
    names the blocks its workers make (``write``)."""

    def __init__(self):
        self.prefix = owner_prefix()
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
        if name in self._mapped and self._mapped[name].size < size:   # the worker grew the block
            self._mapped.pop(name).close()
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
