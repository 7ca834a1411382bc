"""Validation of the observation models' knobs and inputs: each failure is a ValueError naming the argument."""

from __future__ import annotations

import numpy as np

from ... import validate


def generator(rng) -> np.random.Generator:
    """The caller's ``numpy.random.Generator`` (a seed or the legacy RandomState is refused, so the
    stream a pipeline derives per pair and per model is never replaced silently)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def probability(x, name: str, *, open_low: bool = False) -> float:
    """A number in [0, 1] (in (0, 1] when ``open_low``)."""
    v = validate.finite_scalar(x, name)
    if v > 1 or v < 0 or (open_low and v == 0):
        interval = "(0, 1]" if open_low else "[0, 1]"
        raise ValueError(f"{name}: expected a value in {interval}, got {v}")
    return v


def nonneg(x, name: str) -> float:
    return validate.finite_scalar(x, name, nonneg=True)


def finite(x, name: str) -> float:
    return validate.finite_scalar(x, name)


def positive(x, name: str) -> float:
    return validate.finite_scalar(x, name, positive_only=True)


count = validate.integer


def indices(x, name: str, *, low: int = 0, high: int | None = None) -> np.ndarray:
    """A 1-D int64 array whose entries lie in [low, high) (no upper bound when high is None)."""
    a = np.asarray(x)
    if a.size == 0 and a.ndim == 1:
        return np.zeros(0, dtype=np.int64)
    if a.dtype.kind not in "iu" or a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D integer array, got {a.dtype} {a.shape}")
    _bounds(a, name, low, high)
    return a.astype(np.int64)


def index_pairs(x, name: str, high1: int | None = None, high2: int | None = None) -> np.ndarray:
    """A (K, 2) int64 array of non-negative index pairs, column 0 below high1 and column 1 below high2
    (no upper bound where None)."""
    a = np.asarray(x)
    if a.size == 0 and (a.ndim == 1 or a.shape[-1:] == (2,)):
        return np.zeros((0, 2), dtype=np.int64)
    if a.dtype.kind not in "iu" or a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name}: expected an integer array (K, 2), got {a.dtype} {a.shape}")
    _bounds(a[:, 0], f"{name}[:, 0]", 0, high1)
    _bounds(a[:, 1], f"{name}[:, 1]", 0, high2)
    return a.astype(np.int64)


def _bounds(a: np.ndarray, name: str, low: int, high: int | None) -> None:
    if a.size and (a.min() < low or (high is not None and a.max() >= high)):
        bound = f"[{low}, {high})" if high is not None else f">= {low}"
        raise ValueError(f"{name}: entries must lie in {bound}, got min {a.min()} and max {a.max()}")


def unit_normals(n: np.ndarray) -> np.ndarray:
    """Rows of n (..., 3) rescaled to unit length (after a perturbation that keeps them non-zero)."""
    return n / np.linalg.norm(n, axis=-1, keepdims=True)
