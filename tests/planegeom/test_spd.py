"""Batched small SPD systems (planegeom._spd) against numpy's LAPACK."""

import numpy as np
import pytest

from planegeom import _spd


@pytest.mark.parametrize("n", [1, 4, 6])
def test_cholesky_solve_inverse_diagonal_and_log_det(n):
    rng = np.random.default_rng(n)
    A = rng.standard_normal((5, 7, n, n))
    H = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(n)
    b = rng.standard_normal((5, 7, n))
    rows = [[H[..., i, j] for j in range(i + 1)] for i in range(n)]
    L = _spd.cholesky(rows)
    Lf = np.zeros_like(H)
    for i in range(n):
        for j in range(i + 1):
            Lf[..., i, j] = L[i][j]
    np.testing.assert_allclose(Lf, np.linalg.cholesky(H), rtol=1e-10, atol=1e-12)
    x = np.stack(_spd.solve(L, [b[..., i] for i in range(n)]), axis=-1)
    np.testing.assert_allclose(x, np.linalg.solve(H, b[..., None])[..., 0], rtol=1e-9, atol=1e-10)
    diag = np.stack(_spd.inverse_diagonal(L), axis=-1)
    np.testing.assert_allclose(diag, np.diagonal(np.linalg.inv(H), axis1=-2, axis2=-1), rtol=1e-9)
    np.testing.assert_allclose(_spd.log_det(L), np.linalg.slogdet(H)[1], rtol=1e-10)


def test_a_singular_matrix_gives_finite_results():
    H = np.zeros((3, 3))
    H[0, 0] = 1.0
    L = _spd.cholesky([[H[i, j] for j in range(i + 1)] for i in range(3)])
    x = _spd.solve(L, [1.0, 1.0, 1.0])
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(_spd.inverse_diagonal(L)))
