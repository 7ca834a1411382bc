"""The random streams of a pair set: every draw comes from one keyed ``SeedSequence``.

Keys are ``[seed, domain, index, stream]``: ``[seed, PAIR, pair, stream]`` for a pair's observations,
``[seed, ROOM, room, attempt + 1]`` for a room's scene and ``[seed, ROOM_CAMERAS, room, attempt + 1]``
for its camera pairs. Every key has four entries and a non-zero last one: SeedSequence pads with
zeros, so keys that differ only by trailing zeros would give the same stream.
"""

from __future__ import annotations

import numpy as np

PAIR, ROOM, ROOM_CAMERAS = 1, 2, 3
#: The streams of a pair (the last key entry of its ``PAIR`` keys).
DETECT1, DETECT2, APPEARANCE, INITIAL, CLASSIFIER, MATCHING = range(2, 8)


def stream_rng(seed: int, domain: int, index: int, stream: int) -> np.random.Generator:
    """The generator of key ``[seed, domain, index, stream]``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), domain, int(index), stream]))
