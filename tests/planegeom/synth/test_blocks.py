import os
import pickle

import numpy as np
import pytest

from planegeom.synth import _blocks

pytestmark = pytest.mark.skipif(not os.path.isdir("/dev/shm"), reason="no /dev/shm to list shared-memory blocks in")


#: The prefix of the blocks this process's runs make: other runs on the machine do not disturb the tests.
PREFIX = _blocks.owner_prefix()


def _blocks_on_disk() -> set[str]:
    return {f for f in os.listdir("/dev/shm") if f.startswith(PREFIX)}


@pytest.fixture
def pool():
    """A BlockPool, closed after the test, which must then have left no block behind."""
    before = _blocks_on_disk()
    pool = _blocks.BlockPool()
    yield pool
    pool.close()
    assert _blocks_on_disk() - before == set()


def _payload(n: int) -> dict:
    return {"x": np.arange(n, dtype=np.float64), "tag": n}


@pytest.fixture(params=["file", "mapping"])
def mode(request, monkeypatch):
    """How workers write: straight into the block's file in /dev/shm, or through a mapping (where
    blocks are not files)."""
    if request.param == "mapping":
        monkeypatch.setattr(_blocks, "_SHM_DIR", None)
    return request.param


def test_block_size_holds_the_chunk_with_headroom():
    for n in (1, 1000, 65536, 2_600_000):
        size = _blocks._block_size(n)
        assert size % _blocks._ROUND == 0 and size >= n * _blocks._HEADROOM


def test_blocks_are_named_after_the_run_that_owns_them(pool, mode, monkeypatch):
    # pg<pid in hex>_<4 hex digits>: 14 characters with the leading slash, the BSD limit.
    assert pool.prefix == PREFIX == f"pg{os.getpid():x}_"
    assert len("/" + _blocks.owner_prefix(0x400000) + "beef") == 14   # Linux's largest pid
    name, size = _blocks.write(_payload(3), None, PREFIX)
    assert name.startswith(PREFIX) and len(name) == len(PREFIX) + 4
    pool.take((name, size), None)
    # A name already taken is drawn again.
    draws = iter([name[len(PREFIX):], name[len(PREFIX):], "beef" if not name.endswith("beef") else "f00d"])
    monkeypatch.setattr(_blocks.secrets, "token_hex", lambda n: next(draws))
    other, size = _blocks.write(_payload(4), None, PREFIX)
    assert other != name and other.startswith(PREFIX) and next(draws, None) is None
    assert pool.take((other, size), None)["tag"] == 4


def test_a_freed_block_is_offered_again_and_reused(pool, mode):
    assert pool.offer() is None                       # nothing to offer before a first chunk
    handle = _blocks.write(_payload(100), None, PREFIX)
    assert pool.take(handle, None)["tag"] == 100
    offer = pool.offer()
    assert offer[0] == handle[0] and offer[1] >= handle[1]
    again = _blocks.write(_payload(90), offer, PREFIX)  # fits: written into the same block
    assert again[0] == handle[0]
    out = pool.take(again, offer)
    assert out["tag"] == 90 and out["x"].tobytes() == np.arange(90, dtype=np.float64).tobytes()
    assert pool.offer() == offer and pool.offer() is None


def test_a_chunk_larger_than_its_block_grows_it_or_replaces_it(pool, mode):
    small = _blocks.write(_payload(10), None, PREFIX)
    pool.take(small, None)
    offer = pool.offer()
    big = _blocks.write(_payload(100_000), offer, PREFIX)  # 800 kB do not fit the 64 kB block
    assert big[1] > offer[1]
    grown = mode == "file"                              # the worker grew the block's file
    assert (big[0] == small[0]) == grown and small[0].lstrip("/") in _blocks_on_disk()
    assert pool.take(big, offer)["x"].tobytes() == np.arange(100_000, dtype=np.float64).tobytes()
    # A small block not used is freed once the parent took the chunk.
    assert (small[0].lstrip("/") in _blocks_on_disk()) == grown
    offer = pool.offer()
    assert offer[0] == big[0] and offer[1] >= big[1] and pool.offer() is None
    again = _blocks.write(_payload(50), offer, PREFIX)  # a small chunk after it: the tail is ignored
    assert again[0] == big[0] and pool.take(again, offer)["tag"] == 50


def test_close_frees_blocks_still_offered_and_those_not_loaded(mode):
    # A task that failed never hands its offered block back; close frees it with the others.
    before = _blocks_on_disk()
    pool = _blocks.BlockPool()
    handles = [_blocks.write(_payload(k), None, PREFIX) for k in (5, 6, 7)]
    assert len(_blocks_on_disk() - before) == 3
    for h in handles:
        assert pool.take(h, None, load=False) is None
    pool.offer()                                           # handed to a task that then fails
    pool.close()
    assert _blocks_on_disk() - before == set()


def test_a_chunk_that_cannot_be_pickled_leaves_no_new_block(mode):
    before = _blocks_on_disk()
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        _blocks.write({"x": np.arange(3.0), "f": lambda: None}, None, PREFIX)
    assert _blocks_on_disk() - before == set()


def test_a_full_shared_memory_directory_is_a_clear_error(monkeypatch):
    # pwrite reports a full tmpfs as ENOSPC (a mapping would crash with SIGBUS instead).
    import errno

    def full(fd, data, offset):
        raise OSError(errno.ENOSPC, "No space left on device")

    before, pwrite = _blocks_on_disk(), os.pwrite
    monkeypatch.setattr(_blocks.os, "pwrite", full)
    with pytest.raises(OSError, match="/dev/shm is full.*--shm-size"):
        _blocks.write(_payload(1000), None, PREFIX)
    assert _blocks_on_disk() - before == set()

    # As a tmpfs fills: a short write first, then ENOSPC; the message counts the bytes written.
    calls = []

    def filling(fd, data, offset):
        calls.append(offset)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return pwrite(fd, bytes(data[:100]), offset)

    monkeypatch.setattr(_blocks.os, "pwrite", filling)
    with pytest.raises(OSError, match="did not fit after 100 bytes"):
        _blocks.write(_payload(1000), None, PREFIX)
    assert calls == [0, 100] and _blocks_on_disk() - before == set()


def test_write_pickles_as_dumps_does(pool, mode):
    # The bytes in the block are those of dumps (the compact array reduction), in both ways of writing.
    payload = {"a": np.arange(6.0).reshape(2, 3), "b": [np.zeros(0, dtype=bool)]}
    name, size = _blocks.write(payload, None, PREFIX)
    pool.take((name, size), None, load=False)
    with pool._mapped[name].buf[:size] as view:
        assert bytes(view) == _blocks.dumps(payload)


def _arrays():
    rng = np.random.default_rng(0)
    readonly = rng.standard_normal((12, 256))
    readonly.flags.writeable = False
    return {
        "read-only float64": readonly,
        "writeable int64": np.arange(24, dtype=np.int64).reshape(12, 2),
        "bool masks": rng.random((3, 24, 32)) < 0.5,
        "empty rows": np.zeros((0, 256)),
        "0-d": np.array(2.5),
        "big-endian": np.arange(5, dtype=">f8"),
        "structured": np.zeros(3, dtype=[("a", "<i4"), ("b", "<f8")]),
        "Fortran order": np.asfortranarray(rng.standard_normal((4, 3))),
        "strided view": np.arange(20.0)[::3],
        "objects": np.array([1, "two", None], dtype=object),
        "masked": np.ma.masked_array([1.0, 2.0], mask=[False, True]),
    }


@pytest.mark.parametrize("name", list(_arrays()))
def test_dumps_gives_back_the_arrays_numpy_pickling_gives(name):
    a = _arrays()[name]
    b = pickle.loads(_blocks.dumps({"array": a}))["array"]
    ref = pickle.loads(pickle.dumps(a, protocol=pickle.HIGHEST_PROTOCOL))
    assert type(b) is type(a) and b.dtype == a.dtype and b.shape == a.shape
    for flag in ("writeable", "c_contiguous", "f_contiguous", "aligned"):
        assert getattr(b.flags, flag) == getattr(ref.flags, flag), flag
    if a.dtype.hasobject:
        assert b.tolist() == a.tolist()
    else:
        assert b.tobytes() == a.tobytes()
    if isinstance(a, np.ma.MaskedArray):
        assert (b.mask == a.mask).all()


def test_dumps_stores_plain_arrays_as_raw_bytes():
    # The compact reduction is the one in use for a plain array (and numpy's for the others).
    plain = pickle.dumps(np.ones(3), protocol=pickle.HIGHEST_PROTOCOL)
    assert b"_array_from_bytes" in _blocks.dumps(np.ones(3)) and b"_array_from_bytes" not in plain
    assert b"_array_from_bytes" not in _blocks.dumps(np.asfortranarray(np.ones((2, 2))))


def test_dumps_keeps_shared_arrays_shared():
    a = np.arange(4.0)
    x, y = pickle.loads(_blocks.dumps([a, a]))
    assert x is y
