"""Numerical pose refinement from plane and keypoint correspondences (the paper's Nume-Ref-I, Eq. (21)).

Nume-Ref-I (``nume_ref_1``, the full Eq. (21)) appends a keypoint term to the same residual vector:
each matched view-1 keypoint of correspondence j is lifted onto the fixed view-1 plane (n1_j, d1_j),
moved by (R, t) and projected into view 2; its residual is the pixel difference to its view-2 match,
under a Huber loss in pixels, weighted so that all keypoints together count as much as all plane
residuals, times ``pixel_weight`` (``NumeRef1Options``). Plane, prior and pull rows are exactly Nume-Ref-II's.
Where SparsePlanes compares plane-lifted 3D points of both views (research/baselines.md section 1.3),
this measures reprojection error in pixels, as the paper's d_pix, with one residual pair per keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from . import validate
from .nume_ref_2 import NumeRef2Options, NumeRef2Result, _one_problem, _right_jacobian, residuals_and_jacobian

__all__ = ["NumeRef1Options", "NumeRef1Result", "nume_ref_1", "lift_to_planes", "pixel_residuals_and_jacobian",
           "GroupHuberLoss"]


#: Depth (metres) below which a point's projection into view 2 uses this depth instead (keeps the
#: residual finite for points a far-off pose puts behind camera 2).
MIN_PROJECTION_DEPTH = 0.01
#: Keypoint rays meeting their plane at a grazing angle (cosine of the angle between the ray and the
#: normal at or below this) are not lifted: their depth is ill-conditioned.
MIN_RAY_COSINE = 0.05


@dataclass(frozen=True)
class NumeRef1Options(NumeRef2Options):
    """Options of ``nume_ref_1``: those of Nume-Ref-II plus the keypoint term.

    pixel_huber_px: Huber scale of a keypoint's reprojection error (pixels); pixel_weight: weight of
    the keypoint term relative to the plane term. Each keypoint's squared error is converted to metres
    at its view-1 depth, (z1 / f)^2 |e|^2, and the keypoints share a total weight of M (the number of
    correspondences, each of which has weight 1 in the plane term), so with pixel_weight 1 all
    keypoints together count as much as all plane residuals; every keypoint has the same share (a
    plane with a few, less precise matches does not count as much as one with hundreds). Defaults 2 px
    and 100 (keypoint matches locate a pose far more precisely than detected planes), set on box-room
    pairs with 0-5° / 0-10 cm plane noise, not tuned on training presets; the plane and prior terms keep
    the function defaults (the ``nume-ref-2`` refiner's tuned ones pull keypoint solutions towards R0).
    """

    pixel_huber_px: float = 2.0
    pixel_weight: float = 100.0

    def __post_init__(self):
        super().__post_init__()
        validate.finite_scalar(self.pixel_huber_px, "pixel_huber_px", positive_only=True)
        validate.finite_scalar(self.pixel_weight, "pixel_weight", nonneg=True)


@dataclass(frozen=True, eq=False)
class NumeRef1Result(NumeRef2Result):
    """``NumeRef2Result`` plus num_keypoints: the keypoint matches that entered the pixel term."""

    num_keypoints: int = 0


def lift_to_planes(points, K, normals, offsets):
    """Back-project pixels onto their planes: X = d / (n . r) r with r = K^-1 [x, y, 1].

    points (N, 2) pixels (x, y); K (3, 3); normals (N, 3) unit and offsets (N,) > 0: each point's
    plane in the same camera. Returns (X (N, 3) metres, ok (N,) bool): ok is False where the ray
    meets the plane behind the camera or at a grazing angle (cosine <= ``MIN_RAY_COSINE``); X is 0 there.
    """
    rays = np.c_[points, np.ones(len(points))] @ np.linalg.inv(K).T
    cos = np.einsum("ni,ni->n", rays, normals) / np.linalg.norm(rays, axis=1)
    ok = cos > MIN_RAY_COSINE
    depth = np.divide(offsets, np.einsum("ni,ni->n", rays, normals), out=np.zeros(len(points)), where=ok)
    return rays * depth[:, None], ok


def pixel_residuals_and_jacobian(x, R0, X1, points2, K):
    """Reprojection residuals (2 N,) in pixels and their Jacobian (2 N, 6) at x = (omega, t).

    R = R0 Exp(omega); X1 (N, 3): view-1 keypoints lifted onto their planes (metres); points2 (N, 2):
    their matches in view 2 (pixels); K (3, 3). Residual k is ``pi(K (R X1_k + t)) - points2_k``,
    the projection dividing by the depth clamped below at ``MIN_PROJECTION_DEPTH`` (a constant where
    the clamp is active). Unvalidated (``nume_ref_1`` checks its inputs).
    """
    omega, t = x[:3], x[3:]
    R = R0 @ Rotation.from_rotvec(omega).as_matrix()
    Y = X1 @ R.T
    q = (Y + t) @ K.T
    clamped = q[:, 2] < MIN_PROJECTION_DEPTH
    inv_z = 1.0 / np.where(clamped, MIN_PROJECTION_DEPTH, q[:, 2])
    p = q[:, :2] * inv_z[:, None]
    # dp_a/dX2 = (K[a] - p_a e3) / z, without the e3 term where the depth is clamped
    dpdX = K[None, :2, :] * inv_z[:, None, None]
    dpdX[:, :, 2] -= np.where(clamped, 0.0, inv_z)[:, None] * p
    # d(R X1)/d omega = -R [X1]x J_r(omega) = -[Y]x R J_r, and a row vector g times [Y]x is g x Y
    g, y = dpdX, Y[:, None, :]
    cross = np.stack([g[..., 1] * y[..., 2] - g[..., 2] * y[..., 1], g[..., 2] * y[..., 0] - g[..., 0] * y[..., 2],
                      g[..., 0] * y[..., 1] - g[..., 1] * y[..., 0]], axis=-1)
    J = np.empty((len(p), 2, 6))
    J[:, :, :3] = cross @ (-(R @ _right_jacobian(omega)))
    J[:, :, 3:] = dpdX
    return (p - points2).reshape(-1), J.reshape(-1, 6)


class GroupHuberLoss:
    """A weighted Huber loss on groups of residuals, in scipy's ``least_squares`` loss protocol (f_scale = 1).

    sizes (G,): the number of consecutive residuals in each group; weights (G,) >= 0; scales (G,) > 0.
    Group g with squared residual norm s_g costs ``w_g c_g^2 huber(s_g / c_g^2)`` (huber(u) = u for
    u <= 1, 2 sqrt(u) - 1 above), so a group's residual norm below c_g is quadratic and above it
    linear. ``__call__(z)`` returns the (3, m) rho, rho', rho'' like ``grouped_huber``: the rho sum to
    the total, rho' is its exact derivative in each z_i, rho'' the per-element second derivative.
    With unit weights and equal scales c it is ``grouped_huber`` with ``f_scale = c``.
    """

    def __init__(self, sizes, weights, scales):
        self.sizes = np.asarray(sizes, dtype=np.int64)
        self.group = np.repeat(np.arange(len(self.sizes)), self.sizes)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.scales2 = np.asarray(scales, dtype=np.float64) ** 2

    def __call__(self, z: np.ndarray) -> np.ndarray:
        zg = np.bincount(self.group, weights=z, minlength=len(self.sizes))
        u = zg / self.scales2
        big = u > 1.0
        root = np.sqrt(np.where(big, u, 1.0))
        rho_g = self.weights * self.scales2 * np.where(big, 2.0 * root - 1.0, u)
        d1 = self.weights * np.where(big, 1.0 / root, 1.0)
        d2 = self.weights * np.where(big, -0.5 / (root * root * root), 0.0) / self.scales2
        g = self.group
        share = np.divide(z, zg[g], out=1.0 / self.sizes[g].astype(np.float64), where=zg[g] > 0)
        return np.stack([share * rho_g[g], d1[g], d2[g]])


def _keypoint_inputs(K, points1, points2, plane_index, M):
    K = validate.as_float(K, "K", trailing=(3, 3))
    if K.ndim != 2 or K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != np.array([0.0, 0.0, 1.0])):
        raise ValueError(f"K: expected intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}")
    p1 = validate.as_float(points1, "points1", trailing=(2,))
    p2 = validate.as_float(points2, "points2", trailing=(2,))
    if p1.ndim != 2 or p2.shape != p1.shape:
        raise ValueError(f"points1, points2: expected two arrays (N, 2) of the same shape, got {p1.shape} and {p2.shape}")
    idx = np.asarray(plane_index)
    if idx.size == 0:
        idx = np.zeros(0, np.int64)
    if idx.dtype.kind not in "iu" or idx.shape != (len(p1),):
        raise ValueError(f"plane_index: expected {len(p1)} integers, got {idx.dtype} {idx.shape}")
    if len(idx) and (idx.min() < 0 or idx.max() >= M):
        raise ValueError(f"plane_index: entries must index the {M} correspondences")
    return K, p1, p2, idx.astype(np.int64)


def nume_ref_1(R0, t0, n1, d1, n2, d2, K, points1, points2, plane_index,
               options: NumeRef1Options = NumeRef1Options()) -> NumeRef1Result:
    """Refine one pose from plane correspondences and their keypoint matches (Nume-Ref-I, paper Eq. (21)).

    Minimises, over R = R0 Exp(omega) and t, the Nume-Ref-II residuals (plane-parameter distance
    under a Huber loss, geodesic prior, weak pull; ``residuals_and_jacobian``) plus, for every keypoint
    k of correspondence j, the reprojection error of the view-1 keypoint lifted onto the fixed view-1
    plane (n1_j, d1_j), moved by (R, t) and projected into view 2, against its view-2 match
    (``pixel_residuals_and_jacobian``), under a Huber loss of scale ``pixel_huber_px`` with weight
    ``pixel_weight (z1_k / f)^2 M / N`` (f = sqrt(fx fy), N keypoints in all; see ``NumeRef1Options``).
    One ``least_squares`` (trf) call with the analytic Jacobian.

    R0 (3, 3), t0 (3,): the initial pose ``cam2_from_cam1``; n1, n2 (M, 3) unit normals, d1, d2 (M,)
    offsets of the matched planes; K (3, 3) intrinsics of both views; points1, points2 (N, 2) matched
    pixels (x, y) of views 1 and 2; plane_index (N,) the correspondence (0..M-1) of each keypoint.
    Keypoints whose ray meets the plane behind camera 1 or at a grazing angle are dropped. Translation
    directions that neither the planes nor the keypoints observe (eigenvalues of the t-block of the
    Gauss-Newton matrix below rank_tol^2 times the largest) keep t0, the rule of ``nume_ref_2``.
    With M = 0 the initial pose is returned (status -1).
    """
    if not isinstance(options, NumeRef1Options):
        raise ValueError(f"options: expected NumeRef1Options, got {type(options).__name__}")
    R0, t0, n1, d1, n2, d2 = _one_problem(R0, t0, n1, d1, n2, d2)
    M = len(d1)
    K, p1, p2, idx = _keypoint_inputs(K, points1, points2, plane_index, M)
    if M == 0:
        return NumeRef1Result(R0.copy(), t0.copy(), 0, 0, -1, 0.0, 0)
    X1, ok = lift_to_planes(p1, K, n1[idx], d1[idx])
    X1, p2, idx = X1[ok], p2[ok], idx[ok]
    N = len(idx)
    if options.pixel_weight == 0:
        N = 0
        X1, p2, idx = X1[:0], p2[:0], idx[:0]
    # metres at the keypoint's view-1 depth, squared, then the mean over keypoints times M
    w_pix = options.pixel_weight * X1[:, 2] ** 2 / (K[0, 0] * K[1, 1]) * M / max(N, 1)
    delta, w_rot = options.huber_delta_m, options.rot_prior_weight
    loss = GroupHuberLoss(np.r_[np.full(M + 3, 3), np.full(N, 2)].astype(np.int64),
                          np.r_[np.ones(M + 3), w_pix], np.r_[np.full(M + 3, delta), np.full(N, options.pixel_huber_px)])

    cache = {}

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            r_planes, J_planes = residuals_and_jacobian(x, R0, t0, n1, d1, n2, d2, w_rot)
            r_pix, J_pix = pixel_residuals_and_jacobian(x, R0, X1, p2, K)
            cache[key] = (np.concatenate([r_planes, r_pix]), np.vstack([J_planes, J_pix]))
        return cache[key]

    sol = least_squares(lambda x: evaluate(x)[0], np.concatenate([np.zeros(3), t0]),
                        jac=lambda x: evaluate(x)[1].copy(),  # scipy scales the Jacobian in place
                        method="trf", loss=loss, f_scale=1.0, max_nfev=options.max_nfev,
                        ftol=options.ftol, xtol=options.xtol, gtol=options.gtol)
    R = R0 @ Rotation.from_rotvec(sol.x[:3]).as_matrix()
    # Keep t0 along the directions the cost does not observe (planes: span of the warped normals;
    # keypoints: whatever their reprojections constrain), from the t-block of J^T W J.
    J_all = evaluate(sol.x)[1]
    Jt_planes, Jt_pix = J_all[:3 * M, 3:], J_all[3 * M + 9:, 3:]
    H_t = Jt_planes.T @ Jt_planes + Jt_pix.T @ (np.repeat(w_pix, 2)[:, None] * Jt_pix)
    lam, V = np.linalg.eigh(H_t)
    observed = V[:, lam > options.rank_tol ** 2 * max(lam[-1], 0.0)] if lam[-1] > 0 else np.zeros((3, 0))
    t = t0 + observed @ (observed.T @ (sol.x[3:] - t0))
    return NumeRef1Result(R, t, int(sol.nfev), int(sol.njev or 0), int(sol.status), float(sol.cost), N)
