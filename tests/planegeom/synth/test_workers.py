"""Tests of planegeom.synth.workers: ordered results, bounded look-ahead, failures, shutdown."""

import itertools
import os
import time

import pytest

from planegeom.synth.workers import WorkerError, WorkerPool


def _slow_square(x):
    time.sleep(0.02 * (x % 3))   # later tasks often finish first
    return x * x


def _fail_on_three(x):
    if x == 3:
        raise ValueError("three is not allowed")
    return x


def _pid(_):
    return os.getpid()


def _exit_now(_):
    os._exit(7)


def _initializer():
    os.environ["PLANEGEOM_TEST_WORKER"] = "set up"


def _read_env(_):
    return os.environ.get("PLANEGEOM_TEST_WORKER")


def test_results_come_in_the_order_of_the_arguments():
    with WorkerPool(2) as pool:
        assert list(pool.ordered(_slow_square, range(20), window=6)) == [x * x for x in range(20)]
        assert list(pool.ordered(_slow_square, [], window=6)) == []


def test_an_endless_argument_stream_is_read_only_a_window_ahead():
    read = []

    def args():
        for x in itertools.count():
            read.append(x)
            yield x

    with WorkerPool(2) as pool:
        out = pool.ordered(_slow_square, args(), window=4)
        assert [next(out) for _ in range(10)] == [x * x for x in range(10)]
        assert len(read) <= 10 + 4
        out.close()


def test_both_workers_take_tasks_and_run_the_initializer():
    with WorkerPool(2, _initializer) as pool:
        pids = set(pool.ordered(_pid, range(40), window=8))
        assert list(pool.ordered(_read_env, range(4), window=4)) == ["set up"] * 4
    assert len(pids) == 2 and os.getpid() not in pids


def test_a_failing_task_raises_with_the_workers_traceback():
    with WorkerPool(2) as pool:
        with pytest.raises(WorkerError, match="task 3 failed") as info:
            list(pool.ordered(_fail_on_three, range(8), window=4))
    assert "three is not allowed" in str(info.value)
    assert isinstance(info.value.__cause__, ValueError)


def test_a_worker_that_dies_is_an_error_not_a_hang():
    with WorkerPool(1) as pool:
        with pytest.raises(WorkerError, match="exited unexpectedly"):
            list(pool.ordered(_exit_now, range(2), window=2))


def test_close_stops_every_worker():
    import multiprocessing as mp

    before = set(mp.active_children())
    pool = WorkerPool(2)
    ours = set(mp.active_children()) - before
    assert len(ours) == 2
    pool.close()
    assert not [p for p in ours if p.is_alive()]
    pool.close()   # twice is fine
