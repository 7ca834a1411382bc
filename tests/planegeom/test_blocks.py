import os
import pickle

import numpy as np
import pytest

from planegeom import _blocks

pytestmark = pytest.mark.skipif(not os.path.isdir("/dev/shm"), reason="no /dev/shm to list shared-memory blocks in")


def _blocks_on_disk() -> set[str]:
    return set(os.listdir("/dev/shm"))


@pytest.fixture
def pool():
    """A BlockPool, closed after the test, which must then have left no block behind."""
    before = _blocks_on_disk()
    pool = _blocks.BlockPool()
    yield pool
    pool.close()
    assert _blocks_on_disk() - before == set()


def _payload(n: int) -> bytes:
    return pickle.dumps({"x": np.arange(n, dtype=np.float64), "tag": n}, protocol=pickle.HIGHEST_PROTOCOL)


def test_block_size_holds_the_chunk_with_headroom():
    for n in (1, 1000, 65536, 2_600_000):
        size = _blocks._block_size(n)
        assert size % _blocks._ROUND == 0 and size >= n * _blocks._HEADROOM


def test_a_freed_block_is_offered_again_and_reused(pool):
    assert pool.offer() is None                       # nothing to offer before a first chunk
    handle = _blocks.write(_payload(100), None)
    assert pool.take(handle, None)["tag"] == 100
    offer = pool.offer()
    assert offer[0] == handle[0] and offer[1] >= handle[1]
    again = _blocks.write(_payload(90), offer)          # fits: written into the same block
    assert again[0] == handle[0]
    out = pool.take(again, offer)
    assert out["tag"] == 90 and out["x"].tobytes() == np.arange(90, dtype=np.float64).tobytes()
    assert pool.offer() == offer and pool.offer() is None


def test_a_block_too_small_is_replaced_and_freed(pool):
    small = _blocks.write(_payload(10), None)
    pool.take(small, None)
    offer = pool.offer()
    big = _blocks.write(_payload(100_000), offer)      # 800 kB do not fit the 64 kB block
    assert big[0] != small[0] and small[0].lstrip("/") in _blocks_on_disk()
    assert pool.take(big, offer)["tag"] == 100_000
    assert small[0].lstrip("/") not in _blocks_on_disk()    # freed once the parent took the chunk
    assert pool.offer()[0] == big[0] and pool.offer() is None


def test_close_frees_blocks_still_offered_and_those_not_loaded():
    # A task that failed never hands its offered block back; close frees it with the others.
    before = _blocks_on_disk()
    pool = _blocks.BlockPool()
    handles = [_blocks.write(_payload(k), None) for k in (5, 6, 7)]
    assert len(_blocks_on_disk() - before) == 3
    for h in handles:
        assert pool.take(h, None, load=False) is None
    pool.offer()                                           # handed to a task that then fails
    pool.close()
    assert _blocks_on_disk() - before == set()
