"""Plane-induced homographies: from a pose and a plane, and back to pose hypotheses.

A plane ``n1 . X = d1`` of view 1 maps view-1 pixels to view-2 pixels under ``cam2_from_cam1 = (R, t)``
by ``H = K2 (R + t n1^T / d1) K1^-1`` (DESIGN.md, "Plane-induced homography"). Decomposing an
estimated H (``cv2.decomposeHomographyMat``) gives up to four (R, t / d1, n1) solutions in two sign
pairs; the points' visibility removes one of each pair and the detected plane normal picks between
the remaining two (``select_solution``). The translation's scale is not observable from H; it comes
from the initial translation's length (the paper's Homo-Ref protocol) or from the detected plane
offset d1 (``pose_from_homography``).

Convention: OpenCV camera frames, pixels (x, y) = (column, row), metres; normals point from the
camera towards the plane (n . X = d with d > 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import validate

__all__ = ["plane_homography", "HomographyDecomposition", "decompose_homography", "solution_visibility",
           "select_solution", "pose_from_homography", "SCALES"]

#: How ``pose_from_homography`` fixes the translation's length.
SCALES = ("initial", "offset")


_intrinsics = validate.intrinsics


def plane_homography(R, t, n1, d1, K1, K2=None) -> np.ndarray:
    """The pixel homography ``H = K2 (R + t n1^T / d1) K1^-1`` induced by a view-1 plane.

    R (..., 3, 3), t (..., 3): poses ``cam2_from_cam1``; n1 (..., 3) unit normals and d1 (...,) positive
    offsets (metres) of view-1 planes; K1, K2 (3, 3) intrinsics (K2 defaults to K1). Leading shapes
    broadcast; returns (..., 3, 3), exact (not rescaled), so ``H @ [x, y, 1]`` has third component
    z2 / z1 > 0 (the ratio of the point's depths) for points on the plane.
    """
    R = validate.rotations(R, "R")
    t = validate.as_float(t, "t", trailing=(3,))
    n1 = validate.unit_vectors(n1, "n1")
    d1 = validate.positive(d1, "d1")
    K1 = _intrinsics(K1, "K1")
    K2 = K1 if K2 is None else _intrinsics(K2, "K2")
    validate.lead_shape(R=(R, 2), t=(t, 1), n1=(n1, 1), d1=(d1, 0))
    G = R + t[..., :, None] * n1[..., None, :] / d1[..., None, None]
    return K2 @ G @ np.linalg.inv(K1)


@dataclass(frozen=True, eq=False)
class HomographyDecomposition:
    """The S (<= 4) solutions of a homography decomposition: R (S, 3, 3) rotations ``cam2_from_cam1``,
    t_over_d (S, 3) translations divided by the plane's view-1 offset, normals (S, 3) unit view-1
    plane normals."""

    R: np.ndarray
    t_over_d: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return int(self.R.shape[0])


def decompose_homography(H, K1, K2=None) -> HomographyDecomposition:
    """All solutions (R, t / d1, n1) of a pixel homography H (3, 3) of view 1 to view 2 (any scale and sign).

    K1, K2: (3, 3) intrinsics (K2 defaults to K1). The Euclidean homography ``K2^-1 H K1`` is
    decomposed by ``cv2.decomposeHomographyMat`` (Malis and Vargas' analytic method), whose
    convention is this module's: ``K2^-1 H K1 ~ R + (t / d1) n1^T``. A homography of a pure rotation
    has a single solution with t / d1 = 0, whose normal is undefined and returned as (0, 0, 1).
    """
    H = validate.as_float(H, "H", trailing=(3, 3))
    if H.ndim != 2:
        raise ValueError(f"H: expected one homography (3, 3), got {H.shape}")
    K1 = _intrinsics(K1, "K1")
    K2 = K1 if K2 is None else _intrinsics(K2, "K2")
    G = np.linalg.solve(K2, H @ K1)
    if np.linalg.matrix_rank(G, tol=1e-9 * np.abs(G).max()) < 3:
        raise ValueError("H: expected an invertible homography (rank 3)")
    import cv2  # lazily: ``import planegeom`` does not load OpenCV

    _, Rs, ts, ns = cv2.decomposeHomographyMat(G, np.eye(3))
    R = np.array(Rs, dtype=np.float64).reshape(-1, 3, 3)
    t = np.array(ts, dtype=np.float64).reshape(-1, 3)
    n = np.array(ns, dtype=np.float64).reshape(-1, 3)
    # A rotation-only homography (t / d1 = 0) comes back as one solution with a zero normal: any plane fits.
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-12, n / np.where(length > 1e-12, length, 1.0), np.array([0.0, 0.0, 1.0]))
    return HomographyDecomposition(R, t, n)


def solution_visibility(decomposition: HomographyDecomposition, points1, K1) -> np.ndarray:
    """(S,) share of the view-1 pixels (N, 2) that lie in front of both cameras under each solution.

    A view-1 ray r = K1^-1 [x, y, 1] meets the plane in front of camera 1 when n . r > 0 (depth
    d1 / (n . r) with d1 > 0), and lands in front of camera 2 when the third component of
    ``(R + (t / d1) n^T) r`` is positive (the depth ratio z2 / z1).
    """
    p = validate.as_float(points1, "points1", trailing=(2,))
    if p.ndim != 2 or len(p) == 0:
        raise ValueError(f"points1: expected a non-empty array (N, 2), got {p.shape}")
    rays = np.c_[p, np.ones(len(p))] @ np.linalg.inv(_intrinsics(K1, "K1")).T
    front1 = rays @ decomposition.normals.T > 0                                            # (N, S)
    G = decomposition.R + decomposition.t_over_d[:, :, None] * decomposition.normals[:, None, :]
    front2 = np.einsum("sj,nj->ns", G[:, 2, :], rays) > 0
    return (front1 & front2).mean(axis=0)


def select_solution(decomposition: HomographyDecomposition, points1, K1, n1, n2=None) -> int:
    """Index of the solution that sees most of points1 (N, 2) in front of both cameras and, among those
    seeing more than half, has the normal closest to the detected plane: ``|n - n1|`` plus, when the
    view-2 normal n2 (3,) is given, ``|R n - n2|``."""
    if len(decomposition) == 0:
        raise ValueError("decomposition: no solution to select from")
    n1 = validate.unit_vectors(n1, "n1")
    if n1.shape != (3,):
        raise ValueError(f"n1: expected one normal (3,), got {n1.shape}")
    vis = solution_visibility(decomposition, points1, K1)
    dist = np.linalg.norm(decomposition.normals - n1, axis=1)
    if n2 is not None:
        n2 = validate.unit_vectors(n2, "n2")
        if n2.shape != (3,):
            raise ValueError(f"n2: expected one normal (3,), got {n2.shape}")
        dist = dist + np.linalg.norm(np.einsum("sij,sj->si", decomposition.R, decomposition.normals) - n2, axis=1)
    candidates = vis > 0.5
    if not candidates.any():
        candidates = vis == vis.max()
    return int(np.flatnonzero(candidates)[np.argmin(dist[candidates])])


def pose_from_homography(H, points1, K, n1, d1, t0, n2=None, scale: str = "initial") -> tuple[np.ndarray, np.ndarray]:
    """The pose hypothesis (R (3, 3), t (3,)) ``cam2_from_cam1`` of one plane's homography.

    H (3, 3): view-1 to view-2 pixel homography of the plane; points1 (N, 2): its inlier pixels in view 1
    (for visibility); K (3, 3) intrinsics of both views; n1 (3,), d1: the detected view-1 plane; n2
    (3,): optionally its view-2 normal (helps the selection); t0 (3,): the initial translation.
    scale "initial": t has the length of t0 (the paper's protocol; t = t0 when H carries no
    translation direction, |t / d1| < 1e-12); "offset": t = d1 (t / d1).
    """
    validate.option(scale, "scale", SCALES)
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    if t0.shape != (3,):
        raise ValueError(f"t0: expected one translation (3,), got {t0.shape}")
    d1 = validate.finite_scalar(d1, "d1", positive_only=True)
    dec = decompose_homography(H, K)
    k = select_solution(dec, points1, K, n1, n2)
    R, u = dec.R[k], dec.t_over_d[k]
    if scale == "offset":
        return R, d1 * u
    length = np.linalg.norm(u)
    return R, (t0.copy() if length < 1e-12 else u * (np.linalg.norm(t0) / length))
