"""Hypothesis strategies and seeded generators shared by the tests.

Everything geometric is built from seeds (``st.integers``) through numpy's generator, so examples
are cheap, reproducible and well-conditioned where a test needs it.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def rng_of(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def unit_vectors(rng: np.random.Generator, shape=()) -> np.ndarray:
    v = rng.standard_normal(tuple(shape) + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotations(rng: np.random.Generator, shape=()) -> np.ndarray:
    n = int(np.prod(shape)) if shape else 1
    R = Rotation.random(n, random_state=rng).as_matrix()
    return R.reshape(tuple(shape) + (3, 3))


def translations(rng: np.random.Generator, shape=(), scale: float = 2.0) -> np.ndarray:
    return rng.normal(0.0, scale, tuple(shape) + (3,))


def offsets(rng: np.random.Generator, shape=(), low: float = 0.5, high: float = 5.0) -> np.ndarray:
    return rng.uniform(low, high, tuple(shape))


def exact_correspondences(rng: np.random.Generator, M: int, batch=(), min_view2_offset: float = 0.3):
    """Exact plane correspondences under a random pose: returns (R, t, n1, d1, n2, d2).

    View-2 offsets are kept above ``min_view2_offset`` by redrawing planes.
    """
    R = rotations(rng, batch)
    t = translations(rng, batch)
    n1 = unit_vectors(rng, tuple(batch) + (M,))
    d1 = offsets(rng, tuple(batch) + (M,))
    for _ in range(200):
        n2 = n1 @ np.swapaxes(R, -1, -2)
        d2 = d1 + np.einsum("...mi,...i->...m", n2, t)
        bad = d2 < min_view2_offset
        if not bad.any():
            return R, t, n1, d1, n2, d2
        n1[bad] = unit_vectors(rng, (int(bad.sum()),))
        d1[bad] = offsets(rng, (int(bad.sum()),))
    raise RuntimeError("could not draw visible planes")


def well_spread_normals(rng: np.random.Generator, M: int, batch=(), min_sv_ratio: float = 0.3):
    """Unit normals (batch..., M, 3) whose stack has singular-value ratio >= min_sv_ratio (rank 3, M >= 3)."""
    while True:
        n = unit_vectors(rng, tuple(batch) + (M,))
        sv = np.linalg.svd(n, compute_uv=False)
        if np.all(sv[..., -1] >= min_sv_ratio * sv[..., 0]):
            return n


batch_shapes = st.sampled_from([(), (1,), (3,), (2, 2)])
