"""Noise-aware MAP relative pose from plane correspondences: the posterior of (R, t) given noisy planes,
possibly wrong matches and a heavy-tailed initial pose, with the noise level estimated per pair.

Model of one pair (Convention: OpenCV frames, metres, ``cam2_from_cam1 = (R, t)`` with X2 = R X1 + t,
planes n . X = d, a view-1 plane warped into view 2 as n' = R n1, d' = d1 + n' . t):

* **Plane noise** (the paper's protocol, tab:plane_noise_ab: Gaussian noise on the normal and the offset
  of both views). A pair has an unknown noise level s >= 0: each view's normal is turned by a tangent
  Gaussian of std ``s * normal_noise_deg`` per axis and each offset gets N(0, (s * offset_noise_m)^2).
  At the true pose, a true correspondence j has the normal residual e_j = R n1_j - n2_j, tangent with
  covariance 2 s^2 sigma_n^2 per axis, and the offset residual f_j = d1_j + m_j . t - d2_j at the mean
  normal m_j = (R n1_j + n2_j) / |R n1_j + n2_j|, of variance v_j = s^2 (2 sigma_d^2 + c sigma_n^2
  |t0 - (n2_j . t0) n2_j|^2 / 2): the offsets' noise and, with ``offset_normal_coupling`` (c = 1), the
  normals' noise seen through m . t, evaluated at the initial translation. Measured at the mean
  normal, f_j and e_j are uncorrelated (the two views' normal noises enter e with opposite signs).
* **Wrong matches**: a correspondence is wrong with prior probability ``outlier_prior``; its residuals
  are then uniform: 1 / (4 pi) per steradian of normal times 1 / ``outlier_offset_range_m``.
* **Initial pose** (R0, t0): R = Exp(omega) R0 and t = t0 + tau with omega and tau isotropic Student-t
  vectors in R^3 (dof nu, scale c: rho = (nu + 3) / 2 log(1 + |x|^2 / (nu c^2))), heavy-tailed like the
  lognormal error magnitudes of the regression initialiser (DESIGN.md, initial pose error).
* **Noise level**: log s ~ Student-t (``level_prior_dof``) of median log ``level_median`` and scale
  ``level_log_sigma``.

The negative log-posterior at a level s is

    F(R, t; s) = -sum_j log[(1 - eps) N_j(e_j, f_j; s) + eps U] + rho_r(omega) + rho_t(tau),

``plane_map_objective``. ``plane_map`` minimises it from several starts: the initial pose, the closed
form ``relpose_closed_form``, the one-plane hypothesis ``analytic_hypotheses`` of each of the first
``ONE_PLANE_START_LIMIT`` correspondences (all of them in practice) and the closed form of each pair among the first ``PAIR_START_LIMIT`` correspondences. A start whose
other correspondences agree with it to a level of at most ``CONSENSUS_LEVEL`` (the median of their
residuals; a consensus, e.g. exact planes among wrong matches) begins at that level, the others at
``level_start``; two-plane starts take part only with such a consensus. The initial pose, the closed
form and the best two-plane start are always refined, with the best others by -F at their starting
level up to ``max_starts``. Each start runs ``iterations`` Gauss-Newton steps with the inlier
probabilities of the mixture as weights (IRLS / EM) and the Student-t priors' IRLS weights, over
(omega, t) with omega's left Jacobian, steps clamped; after each step the level takes its type-II MAP
value s^2 = S / (n_eff - gamma) under its prior (MacKay, Neural Computation 1992: S the inlier-weighted
scaled residual sum, n_eff = 3 x the expected inliers, gamma = tr(H_lik H^-1) the parameters the
planes determine), never dropping below ``level_shrink`` times its last value (it anneals, and inliers
are not judged by a level not yet earned). Where planes leave directions free (rank-1 or rank-2
normals, no match) the prior holds them at the initial pose. Each start ends with the Laplace evidence
score -F - log det(H) / 2 - rho_level(log s); the best start is the answer. Batched: every pair's
arithmetic is elementwise over the batch (component-first arrays as ``planegeom._kernels``; pairs
grouped by their number of correspondences, padding rows weighing exactly zero), so a pair's result
has the same bytes alone or in any batch. Hand-written rather than nlopt or scipy: those optimise one
pair per call; nlopt's LD_LBFGS on this objective and gradient, one start, runs at 43 pairs/s against
602 for this whole multi-start solve on the same 200 pairs, and ends worse by more than 1 in F on 6 %
of them (``planegeom mapbench``, ``bench.plane_map_nlopt``).

With ``upright_axis`` the rotation is a yaw about that axis (an explicit prior for upright pairs):
R = Exp(a phi) R_u with R_u the yaw nearest R0, the prior still on omega = log(R R0^T).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import _kernels as kern
from . import _spd
from . import validate
from .oneplane_ransac import analytic_hypotheses
from .solvers.closed_form import relpose_closed_form
from .solvers.translation import relpose_translation_from_offsets
from .solvers.upright import nearest_rotation_about_axis, relpose_rotation_about_axis, upright_axis, upright_hypotheses

__all__ = ["PlaneMapOptions", "PlaneMapResult", "plane_map", "plane_map_objective", "START_INITIAL",
           "START_CLOSED_FORM", "START_ONE_PLANE", "START_TWO_PLANES", "PAIR_START_LIMIT",
           "ONE_PLANE_START_LIMIT", "CONSENSUS_LEVEL"]

_LOG_4PI = float(np.log(4.0 * np.pi))


@dataclass(frozen=True)
class PlaneMapOptions:
    """Options of ``plane_map`` (see the module docstring for the model). Values chosen on training
    presets only: the priors' starting values by maximum likelihood on the initial poses of
    ``mp3d-train`` and ``scannet-train``, then two rounds of the coordinate descent of
    ``planegeom tune --plane-map`` (``bench.plane_map_tune``: ten training sets, 5000 pairs each of seeds
    1 and 3; score 10.84 -> 10.34, and 10.99 -> 10.46 on 1000 held-out pairs each of seed 2).

    normal_noise_deg, offset_noise_m: one unit of noise level: 5° per tangent axis and 0.1 m per view,
        the step of the paper's plane-noise ablation (tab:plane_noise_ab), which ties the two.
    offset_normal_coupling: count the normals' noise seen through m . t in the offset variance: True
        (score 10.37 against 10.40 without, and 10.49 against 10.53 on seed 2; at (0.3 m, 15°) 0.493
        against 0.498 m, 0.520 against 0.533 m with the baselines reweighted to the real 2.3 m median).
    level_median, level_log_sigma: median and scale of the prior of the log level: 2.25 and 0.714 (from
        1.0 and 1.0, as a Gaussian).
    level_prior_dof: that prior is a Student-t with 3 degrees of freedom (inf: Gaussian): score 10.34
        against 10.37 for the Gaussian, and exact planes are fitted again (exact ScanNet-like training
        pairs 0.012 m / 0.00° against 0.028 m / 0.05°): its heavy tails let the evidence of exact
        planes outweigh it.
    level_start, level_shrink: the level starts at 3.0 and drops at most by 0.5 per iteration (kept).
    level_min, level_max: the level stays in [1e-4, 20] (bounds, not tuned).
    rotation_prior_dof, rotation_prior_scale_deg: Student-t of the initial rotation error: 1.78 and 8.55°
        (maximum likelihood 1.05 and 5.06°).
    translation_prior_dof, translation_prior_scale_m: the same for the translation: 2.5 and 0.341 m
        (maximum likelihood 1.48 and 0.262 m).
    outlier_prior: prior probability of a wrong match: 0.18 (from 0.1).
    outlier_offset_range_m: range of a wrong match's offset residual (its density is the inverse): 5.56 m
        (from 10 m).
    iterations: Gauss-Newton iterations per start: 15 (8 scored worse, 25 no better, on the training sets).
    max_starts: starts refined per pair (the best by score at their starting level among the one-plane
        and two-plane hypotheses, besides the initial pose and the closed form, always refined): 6 (10 no
        better).
    max_rotation_step_deg, max_translation_step_m: step clamps of an iteration: 30° and 1 m (not tuned).
    upright_axis: None, or a unit (3,) axis in camera coordinates: the rotation is a yaw about it.
    """

    normal_noise_deg: float = 5.0
    offset_noise_m: float = 0.1
    offset_normal_coupling: bool = True
    level_median: float = 2.25
    level_log_sigma: float = 0.714
    level_prior_dof: float = 3.0
    level_start: float = 3.0
    level_shrink: float = 0.5
    level_min: float = 1e-4
    level_max: float = 20.0
    rotation_prior_dof: float = 1.78
    rotation_prior_scale_deg: float = 8.55
    translation_prior_dof: float = 2.5
    translation_prior_scale_m: float = 0.341
    outlier_prior: float = 0.18
    outlier_offset_range_m: float = 5.56
    iterations: int = 15
    max_starts: int = 6
    max_rotation_step_deg: float = 30.0
    max_translation_step_m: float = 1.0
    upright_axis: tuple[float, float, float] | None = None

    def __post_init__(self):
        for name in ("normal_noise_deg", "offset_noise_m", "level_median", "level_log_sigma", "level_start",
                     "level_min", "level_max", "rotation_prior_dof", "rotation_prior_scale_deg",
                     "translation_prior_dof", "translation_prior_scale_m", "outlier_offset_range_m",
                     "max_rotation_step_deg", "max_translation_step_m"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        dof = self.level_prior_dof
        if not (isinstance(dof, (int, float)) and not isinstance(dof, bool) and dof > 0 and dof == dof):
            raise ValueError(f"level_prior_dof: expected a positive number or inf, got {dof!r}")
        if not isinstance(self.offset_normal_coupling, bool):
            raise ValueError(f"offset_normal_coupling: expected a bool, got {self.offset_normal_coupling!r}")
        shrink = validate.finite_scalar(self.level_shrink, "level_shrink", positive_only=True)
        if shrink > 1:
            raise ValueError(f"level_shrink: expected a value in (0, 1], got {shrink}")
        if not self.level_min <= self.level_start <= self.level_max:
            raise ValueError(f"level_start: expected a value in [level_min, level_max] = [{self.level_min}, "
                             f"{self.level_max}], got {self.level_start}")
        eps = validate.finite_scalar(self.outlier_prior, "outlier_prior", nonneg=True)
        if eps >= 1:
            raise ValueError(f"outlier_prior: expected a probability in [0, 1), got {eps}")
        validate.integer(self.iterations, "iterations", minimum=1)
        validate.integer(self.max_starts, "max_starts", minimum=2)
        if self.upright_axis is not None:
            object.__setattr__(self, "upright_axis", tuple(float(x) for x in upright_axis(self.upright_axis)))


@dataclass(frozen=True, eq=False)
class PlaneMapResult:
    """Output of ``plane_map`` for a batch (...) of pairs with M correspondences.

    R (..., 3, 3), t (..., 3): the MAP pose ``cam2_from_cam1``; level (...): the noise level it was found
    at (units of the options' noise); inlier_prob (..., M): each correspondence's posterior probability
    of being right (0 on padding); score (...): the Laplace evidence score of the chosen start; start
    (...): the kind of start it came from (``START_INITIAL``, ``START_CLOSED_FORM``, ``START_ONE_PLANE``,
    ``START_TWO_PLANES``); num_matches (...). A pair without correspondences has level 0 and score 0.
    """

    R: np.ndarray
    t: np.ndarray
    level: np.ndarray
    inlier_prob: np.ndarray
    score: np.ndarray
    start: np.ndarray
    num_matches: np.ndarray


# --- the model on component-first arrays ----------------------------------------------------------
#
# Layout (as planegeom._kernels): a correspondence field is (M, K, B) for M correspondences, K starts
# and B pairs, a vector field (3, M, K, B); per-start fields drop M. Pair data carry K = 1 and broadcast.


@dataclass(frozen=True)
class _Constants:
    cn: float          # 1 / (2 sigma_n^2): |e|^2 cn is the normal residual in units of its variance at s = 1
    log_u: float       # log density of a wrong match's residuals
    log_in: float      # log(1 - eps)
    log_out: float     # log eps (-inf when eps = 0)
    nu_r: float
    c2_r: float
    nu_t: float
    c2_t: float


def _constants(o: PlaneMapOptions) -> _Constants:
    sn = np.radians(o.normal_noise_deg)
    eps = o.outlier_prior
    return _Constants(0.5 / sn**2, -_LOG_4PI - np.log(o.outlier_offset_range_m), float(np.log1p(-eps)),
                      float(np.log(eps)) if eps > 0 else -np.inf, o.rotation_prior_dof,
                      np.radians(o.rotation_prior_scale_deg) ** 2, o.translation_prior_dof,
                      o.translation_prior_scale_m**2)


class _Pairs:
    """One bucket of B pairs padded to M correspondences, in the kernel layout."""

    def __init__(self, R0, t0, n1, d1, n2, d2, valid, o: PlaneMapOptions):
        self.B, self.M = valid.shape
        self.R0 = np.ascontiguousarray(R0.transpose(1, 2, 0))[:, :, None]          # (3, 3, 1, B)
        self.t0 = np.ascontiguousarray(t0.T)[:, None]                               # (3, 1, B)
        self.n1 = np.ascontiguousarray(n1.transpose(2, 1, 0))[:, :, None]           # (3, M, 1, B)
        self.n2 = np.ascontiguousarray(n2.transpose(2, 1, 0))[:, :, None]
        self.dd = np.ascontiguousarray((d1 - d2).T)[:, None]                        # (M, 1, B)
        self.vf = np.ascontiguousarray(valid.T.astype(np.float64))[:, None]
        sn, sd = np.radians(o.normal_noise_deg), o.offset_noise_m
        v0 = np.full(valid.shape, 2.0 * sd * sd)
        if o.offset_normal_coupling:
            perp = t0[:, None, :] - np.sum(n2 * t0[:, None, :], axis=-1, keepdims=True) * n2
            v0 = v0 + 0.5 * sn * sn * np.sum(perp * perp, axis=-1)
        self.iv = np.ascontiguousarray((1.0 / v0).T)[:, None]                        # 1 / v_j at s = 1
        # log-density constants of an inlier at s = 1: the 2-D normal residual and the 1-D offset residual
        self.lc = np.ascontiguousarray((-np.log(4.0 * np.pi * sn * sn) - 0.5 * np.log(2.0 * np.pi * v0)).T)[:, None]


#: The 21 entries (a, b), b <= a, of a symmetric 6 x 6 matrix.
_LOWER = np.array([(a, b) for a in range(6) for b in range(a + 1)]).T


def _cross0(a, b):
    """Cross products of vector fields along their first axis (3, ...)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _likelihood(P: _Pairs, R, t, s2, k: _Constants, derivatives: bool):
    """The plane terms at poses R (3, 3, K, B), t (3, K, B) and squared levels s2 (K, B).

    Returns (nll (K, B), inlier probabilities w (M, K, B), S = sum w chi2, n_eff = 3 sum w) and, with
    ``derivatives``, the gradient (6, K, B) and the Gauss-Newton Hessian (6, 6, K, B) over (delta, t),
    delta the left perturbation R <- Exp(delta) R. Sums over correspondences run in their order, so
    padding rows (weight 0) change no bit.
    """
    n1, n2 = P.n1, P.n2
    nu = np.add.reduce(R[:, :, None] * n1[None], axis=1)                                # R n1, (3, M, K, B)
    c = np.add.reduce(nu * n2, axis=0)
    e2 = np.maximum(2.0 - 2.0 * c, 0.0)                                                # |R n1 - n2|^2
    ql = np.sqrt(np.maximum(2.0 + 2.0 * c, 0.0))                                      # |R n1 + n2|
    # the mean normal; for normals over 120 degrees apart (|R n1 + n2| < 1, wrong matches) unnormalised
    qd = 1.0 / np.maximum(ql, 1.0)
    m = (nu + n2) * qd
    tm = t[:, None]
    mt = np.add.reduce(m * tm, axis=0)
    f = P.dd + mt
    chi2 = e2 * k.cn + f * f * P.iv
    inv_s2 = 1.0 / s2
    logN = P.lc - 0.5 * inv_s2 * chi2 - 1.5 * np.log(s2)
    if np.isfinite(k.log_out):
        a = k.log_in + logN
        lse = np.logaddexp(a, k.log_out + k.log_u)
        w = np.exp(a - lse) * P.vf
    else:
        lse = logN
        w = np.broadcast_to(P.vf, logN.shape)
    nll = -np.add.reduce(lse * P.vf, axis=0)
    S = np.add.reduce(w * chi2, axis=0)
    n_eff = 3.0 * np.add.reduce(w, axis=0)
    if not derivatives:
        return nll, w, S, n_eff
    an = w * (k.cn * inv_s2)
    af = w * P.iv * inv_s2
    # f's Jacobian (nu x u, m) with u = P_m t / |R n1 + n2|, or t where m is unnormalised
    u = np.where(ql >= 1.0, (tm - mt * m) * qd, tm)
    J = np.concatenate([_cross0(nu, u), m])                                            # (6, M, K, B)
    afJ = af * J
    g = np.add.reduce(afJ * f, axis=1)
    # normal term: gradient an (nu x e) = an (n2 x nu), Gauss-Newton an (I - nu nu^T)
    g[:3] += np.add.reduce(an * _cross0(n2, nu), axis=1)
    ia, ib = _LOWER
    low = np.add.reduce(afJ[ia] * J[ib], axis=1)                                       # (21, K, B)
    rr = (ia < 3) & (ib < 3)                                                            # rotation-rotation entries
    anu = an * nu
    low[rr] -= np.add.reduce(anu[ia[rr]] * nu[ib[rr]], axis=1)
    an_sum = np.add.reduce(an, axis=0)
    diag = rr & (ia == ib)
    low[diag] += an_sum
    H = np.empty((6, 6) + low.shape[1:])
    H[ia, ib] = low
    H[ib, ia] = low
    return nll, w, S, n_eff, g, H


def _student(x2, nu, c2):
    """Student-t_3 penalty (nu + 3) / 2 log(1 + x2 / (nu c2)) and its IRLS weight (nu + 3) / (nu c2 + x2)."""
    return 0.5 * (nu + 3.0) * np.log1p(x2 / (nu * c2)), (nu + 3.0) / (nu * c2 + x2)


def _rotvec_matrices(v) -> np.ndarray:
    """Exp of rotation vectors v (3, *S) as (3, 3, *S) (scipy)."""
    shape = v[0].shape
    flat = np.stack([np.broadcast_to(x, shape).reshape(-1) for x in v], axis=1)
    E = Rotation.from_rotvec(flat).as_matrix()
    return E.transpose(1, 2, 0).reshape((3, 3) + shape)


def _rotvecs(R) -> np.ndarray:
    """log of rotations R (3, 3, *S) as (3, *S) (scipy)."""
    shape = R.shape[2:]
    flat = np.moveaxis(R.reshape(3, 3, -1), -1, 0)
    return Rotation.from_matrix(flat).as_rotvec().T.reshape((3,) + shape)


def _matmul(A, B):
    """A (3, 3, *S) B (3, 3, *S') for component arrays."""
    return np.add.reduce(A[:, :, None] * B[None], axis=1)


class _FreeChart:
    """Rotation parameters omega (3, K, B): R = Exp(omega) R0; the prior vector is omega itself."""

    dim = 3

    def __init__(self, P: _Pairs):
        self.P = P

    def from_rotations(self, R):
        return _rotvecs(_matmul(R, np.swapaxes(self.P.R0, 0, 1)))

    def matrices(self, x):
        return _matmul(_rotvec_matrices(x), self.P.R0)

    def prior_vector(self, x):
        return x

    def reduce(self, x, g, H, w_r, omega):
        """Gradient (6, K, B) and Hessian (6, 6, K, B) over (omega, t) from those over (delta, t), the priors'
        rotation term included."""
        J = kern.left_jacobian(x)                                                           # (3, 3, K, B)
        gr = np.empty_like(g)
        gr[:3] = np.add.reduce(J * g[:3, None], axis=0) + w_r * omega
        gr[3:] = g[3:]
        HJ = np.add.reduce(H[:3, :3, None] * J[None], axis=1)                        # H_rr J
        out = np.empty_like(H)
        out[:3, :3] = np.add.reduce(J[:, :, None] * HJ[:, None], axis=0)                 # J^T H_rr J
        out[0, 0] += w_r
        out[1, 1] += w_r
        out[2, 2] += w_r
        out[3:, :3] = np.add.reduce(H[3:, :3, None] * J[None], axis=1)                # H_tr J
        out[:3, 3:] = np.swapaxes(out[3:, :3], 0, 1)
        out[3:, 3:] = H[3:, 3:]
        return gr, out

    def step(self, x, d):
        x = x + np.stack(d)
        # keep |omega| <= pi: the same rotation, with the prior measured along the shorter way round
        th = np.sqrt(np.sum(x * x, axis=0))
        over = th > np.pi
        if np.any(over):
            x = np.where(over, x * (1.0 - 2.0 * np.pi / np.where(over, th, 1.0)), x)
        return x


class _AxisChart:
    """A yaw phi (K, B) about a unit axis: R = Exp(a phi) R_u, R_u the yaw nearest R0."""

    dim = 1

    def __init__(self, P: _Pairs, axis: np.ndarray):
        self.P = P
        self.axis = axis
        R0 = np.moveaxis(P.R0[:, :, 0], -1, 0)
        self.Ru = np.ascontiguousarray(nearest_rotation_about_axis(R0, axis).transpose(1, 2, 0))[:, :, None]
        # C = R_u R0^T, so that omega = log(Exp(a phi) C)
        self.C = _matmul(self.Ru, np.swapaxes(P.R0, 0, 1))

    def from_rotations(self, R):
        # R is a yaw about a times R_u: phi is the rotation angle of R R_u^T about a
        v = _rotvecs(_matmul(R, np.swapaxes(self.Ru, 0, 1)))
        return v[0] * self.axis[0] + v[1] * self.axis[1] + v[2] * self.axis[2]

    def matrices(self, x):
        return _matmul(_rotvec_matrices([a * x for a in self.axis]), self.Ru)

    def prior_vector(self, x):
        return _rotvecs(_matmul(_rotvec_matrices([a * x for a in self.axis]), self.C))

    def reduce(self, x, g, H, w_r, omega):
        a = self.axis[:, None, None]
        # d omega / d phi = J_l(omega)^-1 a, and J_l(omega)^-T omega = omega: the prior's gradient is w_r a . omega
        gr = np.empty((4,) + g.shape[1:])
        gr[0] = np.add.reduce(a * g[:3], axis=0) + w_r * np.add.reduce(a * omega, axis=0)
        gr[1:] = g[3:]
        Ha = np.add.reduce(H[:, :3] * a[None], axis=1)                                  # H[:, rot] a, (6, K, B)
        out = np.empty((4, 4) + g.shape[1:])
        out[0, 0] = np.add.reduce(a * Ha[:3], axis=0) + w_r
        out[1:, 0] = out[0, 1:] = Ha[3:]
        out[1:, 1:] = H[3:, 3:]
        return gr, out

    def step(self, x, d):
        x = x + d[0]
        return np.remainder(x + np.pi, 2.0 * np.pi) - np.pi


def _level_penalty(u, o: PlaneMapOptions):
    """-log prior of the log level u (up to a constant) and its IRLS weight: Gaussian, or Student-t with
    ``level_prior_dof`` degrees of freedom, of median log(level_median) and scale level_log_sigma."""
    d2 = (u - np.log(o.level_median)) ** 2
    var = o.level_log_sigma**2
    if np.isinf(o.level_prior_dof):
        return 0.5 * d2 / var, np.full(np.shape(u), 1.0 / var)
    nu = o.level_prior_dof
    return 0.5 * (nu + 1.0) * np.log1p(d2 / (nu * var)), (nu + 1.0) / (nu * var + d2)


def _level_update(S, n_eff, gamma, s, o: PlaneMapOptions, shrink: float):
    """Type-II MAP of the level: maximise -S / (2 s^2) - dof log s - rho(log s) over u = log s, dof =
    n_eff - gamma >= 0, rho the level prior (``_level_penalty``; Newton steps on its IRLS majoriser); then
    the annealing floor and the bounds."""
    dof = np.maximum(n_eff - gamma, 0.0)
    um = np.log(o.level_median)
    lo, hi = np.log(o.level_min), np.log(o.level_max)
    u = np.log(s)
    for _ in range(6):
        _, w = _level_penalty(u, o)
        se = S * np.exp(-2.0 * u)
        u = np.clip(u - (se - dof - (u - um) * w) / (-2.0 * se - w), lo, hi)
    return np.clip(np.maximum(np.exp(u), shrink * s), o.level_min, o.level_max)


def _model(P: _Pairs, chart, x, t, s, k: _Constants):
    """The Gauss-Newton model of every start at (x, t) and level s: (nll, w, S, n_eff, gradient (n, K, B),
    Cholesky factor of the Hessian, rho_r + rho_t, gamma), gamma = tr(H_lik H^-1) = n - tr(H_prior H^-1)."""
    R = chart.matrices(x)
    nll, w, S, n_eff, g, H = _likelihood(P, R, t, s * s, k, derivatives=True)
    omega = chart.prior_vector(x)
    tau = t - P.t0
    rho_r, w_r = _student(np.add.reduce(omega * omega, axis=0), k.nu_r, k.c2_r)
    rho_t, w_t = _student(np.add.reduce(tau * tau, axis=0), k.nu_t, k.c2_t)
    gr, Hr = chart.reduce(x, g, H, w_r, omega)
    r = chart.dim
    gr[r:] += w_t * tau
    for i in range(3):
        Hr[r + i, r + i] += w_t
    L = _spd.cholesky([[Hr[i, j] for j in range(i + 1)] for i in range(r + 3)])
    inv_diag = _spd.inverse_diagonal(L)
    gamma = (r + 3) - w_r * sum(inv_diag[:r]) - w_t * sum(inv_diag[r:])
    return nll, w, S, n_eff, list(gr), L, rho_r + rho_t, gamma


def _refine_starts(P: _Pairs, chart, x, t, s, o: PlaneMapOptions, k: _Constants):
    """Iterate every start from its starting level s (K, B); the level anneals (never below
    ``level_shrink`` times its last value). Returns (x, t, s)."""
    max_rot = np.radians(o.max_rotation_step_deg)
    max_t = o.max_translation_step_m
    r = chart.dim
    for _ in range(o.iterations):
        _, _, S, n_eff, gr, L, _, gamma = _model(P, chart, x, t, s, k)
        d = _spd.solve(L, [-v for v in gr])
        rot = np.sqrt(sum(v * v for v in d[:r]))
        tr = np.sqrt(sum(v * v for v in d[r:]))
        cr = np.minimum(1.0, max_rot / np.maximum(rot, 1e-300))
        ct = np.minimum(1.0, max_t / np.maximum(tr, 1e-300))
        x = chart.step(x, [v * cr for v in d[:r]])
        t = t + np.stack([v * ct for v in d[r:]])
        s = _level_update(S, n_eff, gamma, s, o, o.level_shrink)
    return x, t, s


#: Two-plane starts are made from the pairs among a pair's first this many correspondences (6: 15 pairs;
#: 10 took 25 % longer per pair, on training sets where these starts hardly ever take part).
PAIR_START_LIMIT = 6

#: One-plane starts are made from a pair's first this many correspondences: every start is screened
#: against every correspondence, so without a bound time and memory grow with M^2 (14 GB at M = 10^4).
#: 64 is above any pair of the presets and the learned heads' 50, where every correspondence gives one.
ONE_PLANE_START_LIMIT = 64

#: A start whose other correspondences agree with it to this level or better begins at that level, and
#: two-plane starts take part only then. 0.3: on the training sets, two-plane starts admitted at any
#: level cost 0.2-0.4° of rotation median at the noisier levels (MP3D (0.3 m, 15°): 10.50° against
#: 10.27° on 5000 pairs) for 0.27° gained on the corrupted set; at 0.3 they act only near exact planes.
CONSENSUS_LEVEL = 0.3

#: Kinds of start, as reported in ``PlaneMapResult.start``.
START_INITIAL, START_CLOSED_FORM, START_ONE_PLANE, START_TWO_PLANES = range(4)


def _starts(R0, t0, n1, d1, n2, d2, valid, o: PlaneMapOptions):
    """Candidate starts (B, S): the initial pose, the closed form on all correspondences, the one-plane
    hypothesis of each of the first ONE_PLANE_START_LIMIT correspondences and the closed form of each pair of correspondences (upright
    versions with an axis); which are real (B, S), their kinds (S,) and the pairs' correspondences I, J."""
    B, M = valid.shape
    has = valid.any(axis=1)
    Mo = min(M, ONE_PLANE_START_LIMIT)
    Mp = min(M, PAIR_START_LIMIT)
    one = (n1[:, :Mo], d1[:, :Mo], n2[:, :Mo], d2[:, :Mo])                      # the one-plane starts' planes
    I, J = np.triu_indices(Mp, 1)
    pick = lambda x: np.stack([x[:, I], x[:, J]], axis=2)                       # (B, P, 2, ...)
    pv = valid[:, I] & valid[:, J]
    p1, q1, p2, q2 = pick(n1), pick(d1), pick(n2), pick(d2)
    if o.upright_axis is None:
        R_first = R0
        R_cf = relpose_closed_form(n1, d1, n2, d2, valid=valid, R0=R0, t0=t0)
        R_cf, t_cf = R_cf.R, R_cf.t
        hR, ht = analytic_hypotheses(R0, t0, *one, valid[:, :Mo])
        pf = relpose_closed_form(p1, q1, p2, q2, R0=R0[:, None], t0=t0[:, None])
        pR, pt = pf.R, pf.t
    else:
        a = np.asarray(o.upright_axis)
        R_first = nearest_rotation_about_axis(R0, a)
        R_cf, _ = relpose_rotation_about_axis(n1, n2, a, valid=valid, R0=R0)
        t_cf = relpose_translation_from_offsets(n2, d1, d2, valid=valid, t0=t0).t
        hR, ht = upright_hypotheses(a)(R_first, t0, *one, valid[:, :Mo])
        pR, _ = relpose_rotation_about_axis(p1, p2, a, R0=R0[:, None])
        pt = relpose_translation_from_offsets(p2, q1, q2, t0=t0[:, None]).t
    Rs = np.concatenate([R_first[:, None], R_cf[:, None], np.asarray(hR), pR], axis=1)
    ts = np.concatenate([t0[:, None], t_cf[:, None], np.asarray(ht), pt], axis=1)
    real = np.concatenate([np.ones((B, 1), bool), has[:, None], valid[:, :Mo], pv], axis=1)
    kinds = np.repeat([START_INITIAL, START_CLOSED_FORM, START_ONE_PLANE, START_TWO_PLANES], [1, 1, Mo, len(I)])
    # padding hypotheses may hold anything: make them the initial pose (never chosen)
    Rs = np.where(real[..., None, None], Rs, R_first[:, None])
    ts = np.where(real[..., None], ts, t0[:, None])
    return Rs, ts, real, kinds, I, J


#: Median of a chi-square variable with 3 degrees of freedom.
_CHI2_3_MEDIAN = 2.365973884375338


def _consensus_level(P: _Pairs, R, t, defining: np.ndarray, k: _Constants):
    """The level each start implies for the correspondences it was not made from: from the median of their
    residuals in units of the unit level's variance (chi-square of 3 degrees of freedom times s^2),
    robust to wrong matches; inf where none is left. R (3, 3, S, B), t (3, S, B): the starts;
    defining (M, S) bool: the correspondences each start was made from."""
    n1, n2 = P.n1, P.n2
    nu = [R[i, 0] * n1[0] + R[i, 1] * n1[1] + R[i, 2] * n1[2] for i in range(3)]
    c = nu[0] * n2[0] + nu[1] * n2[1] + nu[2] * n2[2]
    ql = np.sqrt(np.maximum(2.0 + 2.0 * c, 0.0))
    qd = 1.0 / np.maximum(ql, 1.0)
    f = P.dd + sum((nu[i] + n2[i]) * qd * t[i] for i in range(3))
    chi2 = np.maximum(2.0 - 2.0 * c, 0.0) * k.cn + f * f * P.iv                 # (M, S, B)
    chi2 = np.where((P.vf > 0) & ~defining[:, :, None], chi2, np.nan)
    others = np.any(~np.isnan(chi2), axis=0)
    med = np.nanmedian(np.where(others, chi2, 0.0), axis=0)
    return np.where(others, np.sqrt(med / _CHI2_3_MEDIAN), np.inf)


def _screen_score(P: _Pairs, chart, x, t, s, o: PlaneMapOptions, k: _Constants):
    """The score without its Laplace term, -F - level prior: cheap, for ranking many starts."""
    nll, *_ = _likelihood(P, chart.matrices(x), t, s * s, k, derivatives=False)
    omega = chart.prior_vector(x)
    tau = t - P.t0
    F = nll + _student(np.sum(omega * omega, axis=0), k.nu_r, k.c2_r)[0] + _student(np.sum(tau * tau, axis=0), k.nu_t, k.c2_t)[0]
    return -F - _level_penalty(np.log(s), o)[0]


def _score(P: _Pairs, chart, x, t, s, o: PlaneMapOptions, k: _Constants):
    """Laplace evidence score -F - log det(H) / 2 - level prior, and the inlier probabilities."""
    nll, w, _, _, _, L, rho, _ = _model(P, chart, x, t, s, k)
    return -(nll + rho) - 0.5 * _spd.log_det(L) - _level_penalty(np.log(s), o)[0], w


def _solve_bucket(R0, t0, n1, d1, n2, d2, valid, o: PlaneMapOptions, k: _Constants):
    P = _Pairs(R0, t0, n1, d1, n2, d2, valid, o)
    chart = _FreeChart(P) if o.upright_axis is None else _AxisChart(P, np.asarray(o.upright_axis))
    Rs, ts, real, kinds, I, J = _starts(R0, t0, n1, d1, n2, d2, valid, o)
    B, S_all = real.shape
    # screen every start by its score at its starting level; keep the initial pose, the closed form and
    # the best others
    Rk = np.ascontiguousarray(Rs.transpose(2, 3, 1, 0))                       # (3, 3, S, B)
    tk = np.ascontiguousarray(ts.transpose(2, 1, 0))                          # (3, S, B)
    x_all = chart.from_rotations(Rk)
    # A start whose other correspondences agree with it to a level of at most CONSENSUS_LEVEL begins at
    # that level (a consensus, e.g. exact planes); the others begin wide, at level_start. Two-plane starts
    # take part only with such a consensus.
    M = P.M
    defining = np.zeros((M, S_all), bool)
    Mo = min(M, ONE_PLANE_START_LIMIT)
    defining[np.arange(Mo), 2 + np.arange(Mo)] = True
    pair = np.flatnonzero(kinds == START_TWO_PLANES)
    defining[I, pair] = defining[J, pair] = True
    own = _consensus_level(P, chart.matrices(x_all), tk, defining, k)
    agreed = own <= CONSENSUS_LEVEL
    s_all = np.where(agreed, np.maximum(own, o.level_min), o.level_start)
    real = real & (agreed | (kinds != START_TWO_PLANES)[:, None]).T
    screen = _screen_score(P, chart, x_all, tk, s_all, o, k)
    screen = np.where(real.T, screen, -np.inf)
    # always refine the initial pose, the closed form and the best two-plane start
    if pair.size:
        best_pair = pair[np.argmax(screen[pair], axis=0)]
        screen[best_pair, np.arange(B)] = np.where(np.isfinite(screen[best_pair, np.arange(B)]), np.inf, -np.inf)
    screen[:2] = np.inf
    K = min(o.max_starts, S_all)
    order = np.argsort(-screen, axis=0, kind="stable")[:K]                     # (K, B)
    keep_real = np.take_along_axis(real.T, order, axis=0)
    cols = np.arange(B)
    x = x_all[..., order, cols] if chart.dim == 3 else x_all[order, cols]
    t = tk[:, order, cols]
    x, t, s = _refine_starts(P, chart, x, t, s_all[order, cols], o, k)
    score, w = _score(P, chart, x, t, s, o, k)
    score = np.where(keep_real, score, -np.inf)
    best = np.argmax(score, axis=0)                                           # (B,)
    xb = x[:, best, cols] if chart.dim == 3 else x[best, cols]
    R = chart.matrices(xb[..., None, :] if chart.dim == 3 else xb[None])[:, :, 0]
    return (np.moveaxis(R, -1, 0), t[:, best, cols].T, s[best, cols], w[:, best, cols].T,
            score[best, cols], kinds[order[best, cols]])


def _chunks(counts: np.ndarray, M: int):
    """(low, high, pairs) of each bucket of correspondence counts in (low, high], in chunks whose largest
    array (21 Hessian entries x correspondences x starts x pairs) stays under CHUNK_ELEMENTS (larger chunks
    spend less time per pair; a pair's result does not depend on its chunk)."""
    for lo, hi in zip((0,) + _BUCKETS, _BUCKETS + (np.inf,)):
        sel = np.flatnonzero((counts > lo) & (counts <= hi))
        width = int(min(hi, M))
        step = int(np.clip(CHUNK_ELEMENTS // (21 * 6 * max(width, 1)), 16, 4096))
        for i in range(0, sel.size, step):
            yield lo, hi, sel[i:i + step]


#: Elements of a chunk's largest array at most (3.2 M float64: 25 MB).
CHUNK_ELEMENTS = 2**22 * 3 // 4

#: Correspondence counts are padded up to these bucket sizes (fewer wasted rows than one common M;
#: the padding rows weigh exactly zero, so a pair's result does not depend on its bucket).
_BUCKETS = (2, 4, 6, 8, 12, 16, 24, 32, 48, 64)


def _flat_inputs(options, R0, t0, n1, d1, n2, d2, valid, **extra):
    """Validated inputs flattened over the batch: (lead shape, R0 (N, 3, 3), t0 (N, 3), n1, n2 (N, M, 3),
    d1, d2 (N, M), valid (N, M), {name: flattened extra}); extra: name -> (array, core ndim), already
    validated, joining the batch shape."""
    if not isinstance(options, PlaneMapOptions):
        raise ValueError(f"options: expected PlaneMapOptions, got {type(options).__name__}")
    planes, v = validate.correspondences(valid, n1=n1, d1=d1, n2=n2, d2=d2)
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    lead = validate.lead_shape(R0=(R0, 2), t0=(t0, 1), valid=(v, 1), **extra)
    M = v.shape[-1]
    N = int(np.prod(lead))
    flat = lambda x, core: np.broadcast_to(x, lead + core).reshape((N,) + core)
    more = {name: flat(x, x.shape[x.ndim - nd:] if nd else ()) for name, (x, nd) in extra.items()}
    return (lead, flat(R0, (3, 3)), flat(t0, (3,)), flat(planes["n1"], (M, 3)), flat(planes["n2"], (M, 3)),
            flat(planes["d1"], (M,)), flat(planes["d2"], (M,)), flat(v, (M,)), more)


def plane_map(R0, t0, n1, d1, n2, d2, valid=None, *, options: PlaneMapOptions = PlaneMapOptions()) -> PlaneMapResult:
    """MAP relative pose of plane correspondences under plane noise of unknown level, wrong matches and a
    heavy-tailed initial pose (see the module docstring).

    R0 (..., 3, 3), t0 (..., 3): the initial pose ``cam2_from_cam1`` (the start and the prior); n1, n2
    (..., M, 3) unit normals and d1, d2 (..., M) positive offsets (metres) of M candidate
    correspondences (some possibly wrong); valid (..., M) bool for padding. A pair without a valid
    correspondence returns its initial pose (with ``upright_axis``, the nearest yaw of it). Each pair's
    result depends on that pair alone.
    """
    lead, R0f, t0f, n1f, n2f, d1f, d2f, vf, _ = _flat_inputs(options, R0, t0, n1, d1, n2, d2, valid)
    N, M = vf.shape
    R = np.array(R0f)
    t = np.array(t0f)
    if options.upright_axis is not None and N:
        R = nearest_rotation_about_axis(R0f, options.upright_axis)
    level = np.zeros(N)
    inlier = np.zeros((N, M))
    score = np.zeros(N)
    start = np.zeros(N, np.int64)
    counts = vf.sum(axis=1)
    k = _constants(options)
    for lo, hi, sel in _chunks(counts, M):
        Mb = int(min(hi, M)) if np.isfinite(hi) else M
        # move each pair's valid rows first, so the bucket's padding is at the end
        order = np.argsort(~vf[sel], axis=1, kind="stable")[:, :Mb]
        take = lambda x: np.take_along_axis(x[sel], order if x.ndim == 2 else order[..., None], axis=1)
        Rb, tb, sb, wb, scb, stb = _solve_bucket(R0f[sel], t0f[sel], take(n1f), take(d1f), take(n2f), take(d2f),
                                                 take(vf), options, k)
        R[sel], t[sel], level[sel], score[sel], start[sel] = Rb, tb, sb, scb, stb
        wfull = np.zeros((sel.size, M))
        np.put_along_axis(wfull, order, wb, axis=1)
        inlier[sel] = wfull * vf[sel]
    return PlaneMapResult(R.reshape(lead + (3, 3)), t.reshape(lead + (3,)), level.reshape(lead),
                          inlier.reshape(lead + (M,)), score.reshape(lead), start.reshape(lead),
                          counts.reshape(lead).astype(np.int64))


def plane_map_objective(R, t, R0, t0, n1, d1, n2, d2, level, valid=None, *,
                        options: PlaneMapOptions = PlaneMapOptions()):
    """The negative log-posterior F(R, t; level) of the module docstring and its gradient.

    R (..., 3, 3), t (..., 3): the pose evaluated; R0, t0: the initial pose; n1, n2 (..., M, 3), d1, d2
    (..., M), valid (..., M): the correspondences; level (...) > 0. Returns (F (...), gradient (..., 6)):
    the gradient is over (delta, t) with the rotation perturbed on the left, R <- Exp(delta) R (radians,
    metres). With ``upright_axis`` F is the same function (the axis only restricts where ``plane_map``
    looks). Up to an additive constant that depends on neither the pose nor the level.
    """
    R = validate.rotations(R, "R")
    t = validate.as_float(t, "t", trailing=(3,))
    s = validate.positive(level, "level")
    lead, R0f, t0f, n1f, n2f, d1f, d2f, vf, more = _flat_inputs(options, R0, t0, n1, d1, n2, d2, valid,
                                                                 R=(R, 2), t=(t, 1), level=(s, 0))
    P = _Pairs(R0f, t0f, n1f, d1f, n2f, d2f, vf, options)
    k = _constants(options)
    Rk = np.ascontiguousarray(more["R"].transpose(1, 2, 0))[:, :, None]
    tk = np.ascontiguousarray(more["t"].T)[:, None]
    s2 = (more["level"] ** 2)[None]
    nll, _, _, _, g, _ = _likelihood(P, Rk, tk, s2, k, derivatives=True)
    omega = _rotvecs(_matmul(Rk, np.swapaxes(P.R0, 0, 1)))
    tau = tk - P.t0
    rho_r, w_r = _student(np.sum(omega * omega, axis=0), k.nu_r, k.c2_r)
    rho_t, w_t = _student(np.sum(tau * tau, axis=0), k.nu_t, k.c2_t)
    grad = np.stack([g[i] + w_r * omega[i] for i in range(3)] + [g[3 + i] + w_t * tau[i] for i in range(3)])
    F = (nll + rho_r + rho_t)[0]
    return F.reshape(lead), grad[:, 0].T.reshape(lead + (6,))
