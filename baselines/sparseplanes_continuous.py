"""SparsePlanes' continuous optimiser, replicated exactly: one scalar cost, finite differences, free offsets.

Research/baselines.md section 1.3 (the ``Continuous_Optimizer`` of SparsePlanes, the model of NOPE-SAC's
Nume-Ref-I). The variables are x = (a1, a2, t, d1_1..M, d2_1..M), n = 9 + 2M: the first two columns
a1, a2 of R (Gram-Schmidt gives R back), the translation, and the offsets of both views' matched planes
(normals stay fixed). The cost is

    f(x) = sum_i huber_delta(|| T_{R,t}(d1_i n1_i) - d2_i n2_i ||)
           + mean_k || R X1_k + t - X2_k ||
           + lambda_R * angle(R, R0),

with ``T_{R,t}(d n) = (d + (R n) . t) R n`` (the plane warp), ``huber_delta`` scipy's
``special.huber`` (delta = 0.01 m), X1_k, X2_k the matched keypoints lifted onto their planes with
the current offsets (``X = d / (n . K^-1 u~) K^-1 u~``), the mean over all keypoints of all matched
planes (0 when there are none, e.g. a problem without images), and ``angle`` the geodesic angle in
radians. ``scipy.optimize.least_squares`` minimises ``f^2 / 2`` with all its defaults (trf, 2-point
Jacobian, at most 100 n evaluations): slow, and usually stopped by the evaluation cap; that is the
replica.

Convention and frames: OpenCV axes, ``cam2_from_cam1``. SparsePlanes evaluates the same cost in
Habitat axes, after flipping every point, plane vector and pose with F = diag(1, -1, -1). F is
orthogonal with det +1, so each term is unchanged by the flip: norms of flipped differences, the
trace in the geodesic angle, and ``n . K^-1 u~`` (computed before the flip). The variables of the two
frames differ only by fixed signs (R_cv = F R_h F flips entries of the columns, t_cv = F t_h), a
change of variables that scipy's trust-region and finite-difference steps follow bit for bit when no
variable is exactly 0 (scipy steps towards +1 from 0 in both frames). So optimising in OpenCV axes
reproduces the original's iterations (``tests/baselines`` checks the cost against a Habitat-axes
transcription and the solver path in both frames). One caveat applies to any reimplementation: at
R = R0 the prior's arccos argument is 1 - O(1e-16), where last-bit rounding differences become 1e-8
changes of f that the finite differences amplify, so two implementations that round differently
(this one and the original included) drift apart after a few iterations from a start at R0; with
lambda_R = 0 they agree to rounding.

Deviations, at rounding level or for inputs the original cannot handle: the original's ``+1e-5``
guards when splitting plane vectors into normals and offsets are left out; a keypoint whose ray does
not meet its plane in front of the camera (``n . K^-1 u~ <= 0``, possible only with noisy planes)
is dropped instead of being lifted behind the camera.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.special import huber

from planegeom import validate
from planegeom.pose import Pose
from planegeom.camera import MP3D_K
from planegeom.problem import RefineResult
from planegeom.refiners import Refiner

from .plane_sift import PlaneSiftOptions, problem_keypoint_matches

__all__ = [
    "ContinuousOptions",
    "ContinuousResult",
    "vec6d_to_rotation",
    "rotation_to_vec6d",
    "ContinuousObjective",
    "sparseplanes_continuous",
    "SparsePlanesExactRefiner",
    "STATUS",
]

#: RefineResult status of scipy's least_squares status codes (-1: not run, no correspondences).
STATUS = {-1: "no-matches", 0: "max-evaluations", 1: "ok", 2: "ok", 3: "ok", 4: "ok"}


@dataclass(frozen=True)
class ContinuousOptions:
    """Options of the continuous replica; defaults are SparsePlanes' values.

    huber_delta: Huber scale of the plane term (metres); rot_prior_weight: lambda_R, per radian;
    max_nfev: least_squares' evaluation cap (None: scipy's default 100 n, the original); sift: the
    plane SIFT used for the point term when the problem has images.
    """

    huber_delta: float = 0.01
    rot_prior_weight: float = 1.0
    max_nfev: int | None = None
    sift: PlaneSiftOptions = field(default_factory=PlaneSiftOptions)

    def __post_init__(self):
        validate.finite_scalar(self.huber_delta, "huber_delta", positive_only=True)
        validate.finite_scalar(self.rot_prior_weight, "rot_prior_weight", nonneg=True)
        if self.max_nfev is not None and (isinstance(self.max_nfev, bool) or not isinstance(self.max_nfev, (int, np.integer))
                                          or self.max_nfev < 1):
            raise ValueError(f"max_nfev: expected None or a positive integer, got {self.max_nfev!r}")
        if not isinstance(self.sift, PlaneSiftOptions):
            raise ValueError(f"sift: expected PlaneSiftOptions, got {type(self.sift).__name__}")


@dataclass(frozen=True, eq=False)
class ContinuousResult:
    """R (3, 3), t (3,): the optimised ``cam2_from_cam1``; offsets1, offsets2: (M,) optimised offsets of
    the matched planes (metres; signed, the optimiser does not bound them); nfev: cost evaluations
    counted by least_squares (without those of the finite-difference Jacobians); status: scipy's
    status (0 evaluation cap, 1..4 converged, -1 not run: no correspondences); cost: f^2 / 2 at the
    end; num_keypoints: keypoint matches used by the point term."""

    R: np.ndarray
    t: np.ndarray
    offsets1: np.ndarray
    offsets2: np.ndarray
    nfev: int
    status: int
    cost: float
    num_keypoints: int


def vec6d_to_rotation(a) -> np.ndarray:
    """Rotation (3, 3) from its first two columns a = (a1, a2), (6,), by Gram-Schmidt: b1 = a1 / |a1|,
    b2 = the normalised part of a2 orthogonal to b1, b3 = b1 x b2 (the original's guards: norms below
    1e-8 count as 1e-8). Scalar arithmetic: this runs once per cost evaluation."""
    a1x, a1y, a1z, a2x, a2y, a2z = np.asarray(a, dtype=np.float64).reshape(6).tolist()
    s = max(math.sqrt(a1x * a1x + a1y * a1y + a1z * a1z), 1e-8)
    b1x, b1y, b1z = a1x / s, a1y / s, a1z / s
    p = b1x * a2x + b1y * a2y + b1z * a2z
    c2x, c2y, c2z = a2x - p * b1x, a2y - p * b1y, a2z - p * b1z
    s = max(math.sqrt(c2x * c2x + c2y * c2y + c2z * c2z), 1e-8)
    b2x, b2y, b2z = c2x / s, c2y / s, c2z / s
    return np.array([[b1x, b2x, b1y * b2z - b1z * b2y],
                     [b1y, b2y, b1z * b2x - b1x * b2z],
                     [b1z, b2z, b1x * b2y - b1y * b2x]])


def rotation_to_vec6d(R) -> np.ndarray:
    """The first two columns of R (3, 3), concatenated: (6,)."""
    return np.asarray(R, dtype=np.float64)[:, :2].T.reshape(6)


def _keypoint_arrays(keypoints, M: int, n1, n2, K):
    """Flatten per-correspondence pixel matches into (unit-offset points u1, u2 (k, 3), plane index (k,))."""
    if keypoints is None:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    if not isinstance(keypoints, Sequence) or len(keypoints) != M:
        raise ValueError(f"keypoints: expected a sequence of {M} (pixels1, pixels2) pairs, one per correspondence")
    Kinv = np.linalg.inv(K)
    u1s, u2s, idx = [np.zeros((0, 3))], [np.zeros((0, 3))], [np.zeros(0, np.int64)]
    for i, pair in enumerate(keypoints):
        if len(pair) != 2:
            raise ValueError(f"keypoints: item {i} must be a pair (pixels1 (k, 2), pixels2 (k, 2))")
        p1 = validate.as_float(pair[0], f"keypoints[{i}][0]", trailing=(2,))
        p2 = validate.as_float(pair[1], f"keypoints[{i}][1]", trailing=(2,))
        if p1.ndim != 2 or p1.shape != p2.shape:
            raise ValueError(f"keypoints: item {i} must hold two (k, 2) arrays of equal length, got {p1.shape} and {p2.shape}")
        r1 = np.concatenate([p1, np.ones((len(p1), 1))], axis=1) @ Kinv.T
        r2 = np.concatenate([p2, np.ones((len(p2), 1))], axis=1) @ Kinv.T
        den1, den2 = r1 @ n1[i], r2 @ n2[i]
        ok = (den1 > 0) & (den2 > 0)
        u1s.append(r1[ok] / den1[ok, None])
        u2s.append(r2[ok] / den2[ok, None])
        idx.append(np.full(int(ok.sum()), i, np.int64))
    return np.concatenate(u1s), np.concatenate(u2s), np.concatenate(idx)


class ContinuousObjective:
    """The cost f(x) of the module docstring, callable on x = (a1 (3), a2 (3), t (3), d1 (M), d2 (M)).

    R0: (3, 3) prior rotation; n1, n2: (M, 3) unit normals of the matched planes (fixed);
    keypoints: None or M pairs (pixels1 (k_i, 2), pixels2 (k_i, 2)) of (column, row) pixels inside
    correspondence i (any real values; plane SIFT gives integers); K: (3, 3); huber_delta (metres)
    and rot_prior_weight (per radian) as in ``ContinuousOptions``. ``num_variables`` is 9 + 2M and
    ``num_keypoints`` the keypoint matches kept (those lifted in front of both cameras).
    """

    def __init__(self, R0, n1, n2, keypoints=None, K=MP3D_K, *, huber_delta: float = 0.01,
                 rot_prior_weight: float = 1.0):
        R0 = validate.rotations(R0, "R0")
        if R0.shape != (3, 3):
            raise ValueError(f"R0: expected one rotation (3, 3), got {R0.shape}")
        n1 = validate.unit_vectors(n1, "n1")
        n2 = validate.unit_vectors(n2, "n2")
        if n1.ndim != 2 or n1.shape != n2.shape:
            raise ValueError(f"n1, n2: expected two (M, 3) arrays of the same shape, got {n1.shape} and {n2.shape}")
        K = validate.as_float(K, "K", trailing=(3, 3))
        if K.shape != (3, 3) or abs(np.linalg.det(K)) < 1e-12:
            raise ValueError(f"K: expected an invertible (3, 3) matrix, got {K.tolist()}")
        self._delta = validate.finite_scalar(huber_delta, "huber_delta", positive_only=True)
        self._lam = validate.finite_scalar(rot_prior_weight, "rot_prior_weight", nonneg=True)
        self._R0, self._n1, self._n2 = R0, n1, n2
        self._M = n1.shape[0]
        self._u1, self._u2, self._plane = _keypoint_arrays(keypoints, self._M, n1, n2, K)
        self.num_variables = 9 + 2 * self._M
        self.num_keypoints = len(self._plane)

    def __call__(self, x) -> float:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.num_variables,):
            raise ValueError(f"x: expected shape ({self.num_variables},), got {x.shape}")
        M = self._M
        R = vec6d_to_rotation(x[:6])
        t = x[6:9]
        d1, d2 = x[9:9 + M], x[9 + M:]
        rn = self._n1 @ R.T
        r = (d1 + rn @ t)[:, None] * rn - d2[:, None] * self._n2
        cost = float(huber(self._delta, np.sqrt(np.einsum("ij,ij->i", r, r))).sum())
        if self.num_keypoints:
            e = (d1[self._plane, None] * self._u1) @ R.T + t - d2[self._plane, None] * self._u2
            cost += float(np.sqrt(np.einsum("ij,ij->i", e, e)).mean())
        cos = (float(np.einsum("ij,ij->", R, self._R0)) - 1.0) / 2.0  # tr(R^T R0)
        return cost + self._lam * math.acos(min(max(cos, -1.0), 1.0))


def sparseplanes_continuous(R0, t0, n1, d1, n2, d2, keypoints=None, K=MP3D_K,
                            options: ContinuousOptions = ContinuousOptions()) -> ContinuousResult:
    """Refine the pose (and the matched planes' offsets) from an initial pose, as SparsePlanes does.

    R0: (3, 3), t0: (3,) initial ``cam2_from_cam1`` (also the rotation prior's centre); n1, d1,
    n2, d2: (M, 3), (M,) matched planes (unit normals, positive offsets, metres); keypoints: None
    or M pairs of pixel arrays (see ``ContinuousObjective``); K: (3, 3).
    With M = 0 the initial pose is returned (status -1), as in the original.
    """
    if not isinstance(options, ContinuousOptions):
        raise ValueError(f"options: expected ContinuousOptions, got {type(options).__name__}")
    arrays, _ = validate.correspondences(n1=n1, d1=d1, n2=n2, d2=d2)
    n1, d1, n2, d2 = arrays["n1"], arrays["d1"], arrays["n2"], arrays["d2"]
    if n1.ndim != 2:
        raise ValueError(f"n1: expected one problem's correspondences (M, 3), got {n1.shape}")
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    if R0.shape != (3, 3) or t0.shape != (3,):
        raise ValueError(f"R0, t0: expected (3, 3) and (3,), got {R0.shape} and {t0.shape}")
    M = n1.shape[0]
    if M == 0:
        if keypoints is not None and len(keypoints) != 0:
            raise ValueError("keypoints: expected none for zero correspondences")
        return ContinuousResult(R0.copy(), t0.copy(), np.zeros(0), np.zeros(0), 0, -1, 0.0, 0)
    f = ContinuousObjective(R0, n1, n2, keypoints, K, huber_delta=options.huber_delta,
                            rot_prior_weight=options.rot_prior_weight)
    x0 = np.concatenate([rotation_to_vec6d(R0), t0, d1, d2])
    kwargs = {} if options.max_nfev is None else {"max_nfev": options.max_nfev}
    res = least_squares(lambda x: np.array([f(x)]), x0, **kwargs)
    x = res.x
    return ContinuousResult(vec6d_to_rotation(x[:6]), x[6:9].copy(), x[9:9 + M].copy(), x[9 + M:].copy(),
                            int(res.nfev), int(res.status), float(res.cost), f.num_keypoints)


class SparsePlanesExactRefiner(Refiner):
    """SparsePlanes' continuous optimiser (replica) from the problem's initial pose on its candidate
    matches, with the rectified plane SIFT point term when the problem has images (and plane masks);
    without images the point term is 0. Slow by design (see ``sparseplanes_continuous``)."""

    name = "sparseplanes-exact"
    Options = ContinuousOptions
    slow = True

    def _solve(self, problems):
        out = []
        for p in problems:
            keypoints = problem_keypoint_matches(p, p.matches, self.options.sift) if p.num_matches else None
            res = sparseplanes_continuous(p.initial.R, p.initial.t, *p.correspondences(), keypoints=keypoints, K=p.K,
                                          options=self.options)
            out.append(RefineResult(Pose.trusted(res.R, res.t), iterations=res.nfev, status=STATUS[res.status]))
        return out
