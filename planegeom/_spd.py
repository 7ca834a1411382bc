"""Small symmetric positive-definite systems solved across a batch: Cholesky on component arrays.

A symmetric n x n field is a list of rows ``H[i][j]`` (j <= i) of arrays of one batch shape; the
factor is returned the same way. Every operation is elementwise over the batch, so a batch of
thousands of 6 x 6 systems costs about a hundred array operations. Hand-written because numpy's
batched LAPACK calls cost 0.38 us per 6 x 6 solve (2.6 us with seven right-hand sides) on one core,
several times the whole iteration they sit in; entries are never mixed across the batch, so each
system's result is the same whatever else is in the batch.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cholesky", "solve", "inverse_diagonal", "log_det"]

#: Pivots below this times the largest diagonal entry are raised to it (the systems here are
#: regularised by a prior, so this only guards rounding).
PIVOT_FLOOR = 1e-14


def cholesky(H: list[list[np.ndarray]]) -> list[list[np.ndarray]]:
    """Lower factor L with L L^T = H; H[i][j] given for j <= i."""
    n = len(H)
    scale = np.maximum.reduce([np.abs(H[i][i]) for i in range(n)])
    floor = PIVOT_FLOOR * np.where(scale > 0, scale, 1.0)
    L: list[list[np.ndarray]] = [[None] * (i + 1) for i in range(n)]
    for j in range(n):
        d = H[j][j] - sum(L[j][k] * L[j][k] for k in range(j)) if j else H[j][j]
        L[j][j] = np.sqrt(np.maximum(d, floor))
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            v = H[i][j] - sum(L[i][k] * L[j][k] for k in range(j)) if j else H[i][j]
            L[i][j] = v * inv
    return L


def solve(L: list[list[np.ndarray]], b: list[np.ndarray]) -> list[np.ndarray]:
    """x with L L^T x = b."""
    n = len(L)
    y: list[np.ndarray] = []
    for i in range(n):
        v = b[i] - sum(L[i][k] * y[k] for k in range(i)) if i else b[i]
        y.append(v / L[i][i])
    x: list[np.ndarray] = [None] * n
    for i in reversed(range(n)):
        v = y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n)) if i < n - 1 else y[i]
        x[i] = v / L[i][i]
    return x


def inverse_diagonal(L: list[list[np.ndarray]]) -> list[np.ndarray]:
    """The diagonal of (L L^T)^-1: sum over rows i of (L^-1)[i, k]^2 for each k."""
    n = len(L)
    inv: list[list[np.ndarray]] = [[None] * (i + 1) for i in range(n)]
    for i in range(n):
        inv[i][i] = 1.0 / L[i][i]
        for k in range(i):
            inv[i][k] = -sum(L[i][j] * inv[j][k] for j in range(k, i)) * inv[i][i]
    return [sum(inv[i][k] * inv[i][k] for i in range(k, n)) for k in range(n)]


def log_det(L: list[list[np.ndarray]]) -> np.ndarray:
    """log det (L L^T) = 2 sum log L[i][i]."""
    return 2.0 * sum(np.log(L[i][i]) for i in range(len(L)))
