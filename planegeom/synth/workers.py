"""Worker processes for parallel generation: tasks run in spawned processes, results come back in order.

Each worker talks to the parent over its own pipe and nothing else. Hand-written because the library
pools (``multiprocessing.Pool``, ``concurrent.futures.ProcessPoolExecutor``, loky) keep named POSIX
semaphores in ``/dev/shm`` that a SIGKILL of the whole process group leaves there for good; a pipe has
no name, so a killed run leaves nothing behind. A worker whose parent is gone reads end-of-file and
exits; workers are daemonic, so they also end with the parent's interpreter.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import traceback
from collections.abc import Callable, Iterable, Iterator
from multiprocessing.connection import wait

__all__ = ["WorkerPool", "WorkerError"]

#: Tasks a worker holds at once (one running, one waiting in its pipe), so it never waits for the parent.
_PER_WORKER = 2


class WorkerError(RuntimeError):
    """A task failed in a worker process (the message carries the worker's traceback)."""


def _serve(conn, initializer) -> None:
    """A worker's loop: run ``initializer``, then answer each (function, argument) with (True, result)
    or (False, exception, traceback text) until the parent sends None or goes away."""
    if initializer is not None:
        initializer()
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        func, arg = task
        try:
            reply = (True, func(arg))
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
            reply = (False, exc, traceback.format_exc())
        try:
            conn.send(reply)
        except (BrokenPipeError, EOFError, OSError):
            return
        except Exception as exc:  # the result or the exception does not pickle
            conn.send((False, None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


class WorkerPool:
    """``workers`` spawned processes, each set up by ``initializer`` (a picklable function without
    arguments). Use as a context manager; ``ordered`` runs tasks."""

    def __init__(self, workers: int, initializer: Callable[[], None] | None = None):
        ctx = mp.get_context("spawn")
        self._conns, self._procs = [], []
        try:
            for _ in range(workers):
                parent, child = ctx.Pipe(duplex=True)
                proc = ctx.Process(target=_serve, args=(child, initializer), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def ordered(self, func: Callable, args: Iterable, window: int) -> Iterator:
        """``func(a)`` for each ``a`` of ``args`` (possibly endless), computed by the workers and
        yielded in the order of ``args``; at most ``window`` results are computed ahead of the one
        being waited for. A task's exception is raised here as a ``WorkerError``."""
        args = iter(args)
        outstanding = {i: collections.deque() for i in range(len(self._conns))}  # worker -> task numbers
        done: dict[int, object] = {}
        submitted = yielded = 0
        exhausted = False
        while True:
            for w in sorted(outstanding, key=lambda w: len(outstanding[w])):
                while not exhausted and len(outstanding[w]) < _PER_WORKER and submitted - yielded < window:
                    try:
                        arg = next(args)
                    except StopIteration:
                        exhausted = True
                        break
                    self._conns[w].send((func, arg))
                    outstanding[w].append(submitted)
                    submitted += 1
            if yielded in done:
                yield done.pop(yielded)
                yielded += 1
                continue
            busy = [self._conns[w] for w in outstanding if outstanding[w]]
            if not busy:
                return
            for conn in wait(busy):
                w = self._conns.index(conn)
                try:
                    reply = conn.recv()
                except (EOFError, OSError):   # the worker died (a socket pipe reports it as a reset)
                    raise WorkerError(f"a worker process exited unexpectedly (exit code {self._procs[w].exitcode})") from None
                k = outstanding[w].popleft()
                if not reply[0]:
                    _, exc, text = reply
                    raise WorkerError(f"task {k} failed in a worker process:\n{text}") from exc
                done[k] = reply[1]

    def close(self) -> None:
        """Stop the workers (tasks in flight are abandoned: their results would be discarded)."""
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
        for proc in self._procs:
            proc.join()
        for conn in self._conns:
            conn.close()
        self._procs, self._conns = [], []
