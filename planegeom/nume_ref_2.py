"""Numerical pose refinement from plane correspondences (the paper's Nume-Ref-II, Eq. (21) without d_pix).

Minimise over the pose ``cam2_from_cam1 = (R, t)``

    sum_j L(|| s_j n'_j - d2_j n2_j ||)  +  d_cam(R, R0),   n' = R n1,  s = d1 + n' . t,

the plane-parameter distance (foot points in view 2, as ``plane_costs``) under a robust loss L, plus a
rotation prior. With scipy's ``least_squares`` the residual vector is

* three components of ``s_j n'_j - d2_j n2_j`` per correspondence (metres),
* ``rot_prior_weight * omega`` (3), where R = R0 Exp(omega) (so |omega| is the geodesic angle to R0),
* ``1e-4 * (omega, t - t0)`` (6), a weak pull towards the initial pose that keeps the problem
  well-posed along unobservable directions (scipy's trust-region solver drifts along the null space
  of a rank-deficient Jacobian),

with a Huber loss of scale ``huber_delta_m`` on each correspondence's squared residual norm and on
the prior's (``grouped_huber``), so the result does not depend on the camera frame's axes and large
rotation deviations are penalised linearly, like the paper's geodesic distance. The Jacobian is
analytic (``residuals_and_jacobian``), so the solver needs one evaluation per iteration, not 7.

The objective depends on t only through the warped normals' components of t, so directions outside
their span are free; after solving, t takes the initial translation's value there (the same rank
rule as ``relpose_closed_form``). SparsePlanes' own optimiser (a single scalar residual, finite
differences, free offsets) is the ``sparseplanes-exact`` baseline; this is the fast counterpart.

Nume-Ref-I (``planegeom.nume_ref_1``, the full Eq. (21)) adds a keypoint term to this residual vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from . import validate
from .planes import DEFAULT_RANK_TOL, _observed

__all__ = ["NumeRef2Options", "NumeRef2Result", "nume_ref_2", "residuals_and_jacobian", "grouped_huber"]


@dataclass(frozen=True)
class NumeRef2Options:
    """Options of ``nume_ref_2``.

    huber_delta_m: scale of the Huber loss (metres for the plane residuals, radians times the weight
    for the prior); rot_prior_weight: weight of the rotation prior (per radian; 0 disables it);
    rank_tol: translation directions whose singular value is below rank_tol * sigma_max of the warped
    normals keep the initial translation; max_nfev: evaluation cap of ``least_squares``; ftol, xtol, gtol: its tolerances (scipy's defaults).
    Function defaults; the ``nume-ref-2`` refiner's are tuned (``NumeRef2RefinerOptions``).
    """

    huber_delta_m: float = 0.1
    rot_prior_weight: float = 1.0
    rank_tol: float = DEFAULT_RANK_TOL
    max_nfev: int = 50
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-8

    def __post_init__(self):
        validate.finite_scalar(self.huber_delta_m, "huber_delta_m", positive_only=True)
        validate.finite_scalar(self.rot_prior_weight, "rot_prior_weight", nonneg=True)
        validate.finite_scalar(self.rank_tol, "rank_tol", positive_only=True)
        validate.integer(self.max_nfev, "max_nfev", minimum=1)
        for name in ("ftol", "xtol", "gtol"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)


@dataclass(frozen=True, eq=False)
class NumeRef2Result:
    """R (3, 3), t (3): the refined pose; nfev, njev: evaluations; status: scipy's status code
    (1..4 converged, 0 evaluation cap, -1 not run: no correspondences); cost: final robust cost."""

    R: np.ndarray
    t: np.ndarray
    nfev: int
    njev: int
    status: int
    cost: float


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _right_jacobian(omega: np.ndarray) -> np.ndarray:
    # Exp(omega + delta) = Exp(omega) Exp(J_r(omega) delta) + O(delta^2) on SO(3).
    theta2 = float(omega @ omega)
    K = _skew(omega)
    if theta2 < 1e-8:
        a, b = 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = np.sqrt(theta2)
        a, b = (1.0 - np.cos(theta)) / theta2, (theta - np.sin(theta)) / (theta2 * theta)
    return np.eye(3) - a * K + b * (K @ K)


#: Weight of the weak pull towards the initial pose (per radian and per metre).
REGULARISATION = 1e-4


def residuals_and_jacobian(x, R0, t0, n1, d1, n2, d2, rot_prior_weight: float):
    """Residuals (3 M + 9,) and Jacobian (3 M + 9, 6) of the Nume-Ref-II objective at x = (omega, t).

    R = R0 Exp(omega); t0 (3,) the initial translation; n1, n2 (M, 3) unit normals, d1, d2 (M,)
    offsets. Unvalidated (``nume_ref_2`` checks its inputs).
    """
    omega, t = x[:3], x[3:]
    R = R0 @ Rotation.from_rotvec(omega).as_matrix()
    nw = n1 @ R.T  # (M, 3) warped normals
    s = d1 + nw @ t
    r_plane = s[:, None] * nw - d2[:, None] * n2
    # d(R n1)/d omega = -R [n1]x J_r(omega), stacked (M, 3, 3)
    Jr = _right_jacobian(omega)
    skews = np.zeros((len(d1), 3, 3))
    skews[:, 0, 1], skews[:, 0, 2] = -n1[:, 2], n1[:, 1]
    skews[:, 1, 0], skews[:, 1, 2] = n1[:, 2], -n1[:, 0]
    skews[:, 2, 0], skews[:, 2, 1] = -n1[:, 1], n1[:, 0]
    dn = -R @ skews @ Jr
    ds_domega = np.einsum("i,mij->mj", t, dn)
    J_omega = nw[:, :, None] * ds_domega[:, None, :] + s[:, None, None] * dn
    J_t = nw[:, :, None] * nw[:, None, :]
    m3 = 3 * len(d1)
    J = np.zeros((m3 + 9, 6))
    J[:m3, :3] = J_omega.reshape(-1, 3)
    J[:m3, 3:] = J_t.reshape(-1, 3)
    J[m3:m3 + 3, :3] = rot_prior_weight * np.eye(3)
    J[m3 + 3:, :] = REGULARISATION * np.eye(6)
    r = np.concatenate([r_plane.reshape(-1), rot_prior_weight * omega, REGULARISATION * omega,
                        REGULARISATION * (t - t0)])
    return r, J


def grouped_huber(z: np.ndarray, group: int = 3) -> np.ndarray:
    """Huber loss on the squared norm of consecutive groups of residuals, in scipy's loss protocol.

    z: (m,) squared (scaled) residuals, m a multiple of ``group``. Returns (3, m): per element rho,
    rho' and rho'' such that the rho sum to sum_g huber(z_g) with z_g the group's sum, and rho' is
    the exact derivative of the total with respect to each z_i (so the gradient is exact; scipy's
    Gauss-Newton model uses rho'' per element). Huber: z for z <= 1, 2 sqrt(z) - 1 above.
    """
    zg = z.reshape(-1, group).sum(axis=1)
    big = zg > 1.0
    root = np.sqrt(np.where(big, zg, 1.0))
    rho_g = np.where(big, 2.0 * root - 1.0, zg)
    d1 = np.where(big, 1.0 / root, 1.0)
    d2 = np.where(big, -0.5 / (root * root * root), 0.0)
    share = np.divide(z.reshape(-1, group), zg[:, None], out=np.full((zg.size, group), 1.0 / group),
                      where=zg[:, None] > 0)
    out = np.empty((3, z.size))
    out[0] = (share * rho_g[:, None]).reshape(-1)
    out[1] = np.repeat(d1, group)
    out[2] = np.repeat(d2, group)
    return out


def _one_problem(R0, t0, n1, d1, n2, d2):
    """Validated inputs of one problem: R0 (3, 3), t0 (3,), n1, n2 (M, 3), d1, d2 (M,)."""
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    if R0.shape != (3, 3) or t0.shape != (3,):
        raise ValueError(f"R0, t0: expected one pose, (3, 3) and (3,), got {R0.shape} and {t0.shape}")
    planes, _ = validate.correspondences(None, n1=n1, d1=d1, n2=n2, d2=d2)
    n1, d1, n2, d2 = (planes[k] for k in ("n1", "d1", "n2", "d2"))
    if n1.ndim != 2:
        raise ValueError(f"n1: expected one problem's normals (M, 3), got {n1.shape}")
    return R0, t0, n1, d1, n2, d2


def nume_ref_2(R0, t0, n1, d1, n2, d2, options: NumeRef2Options = NumeRef2Options()) -> NumeRef2Result:
    """Refine one pose by robust least squares on plane correspondences (Nume-Ref-II).

    R0 (3, 3), t0 (3,): the initial pose ``cam2_from_cam1`` (the start and the prior); n1, n2 (M, 3)
    unit normals and d1, d2 (M,) positive offsets of the matched planes. With M = 0 the initial pose
    is returned (status -1). Directions the planes leave unobservable keep their initial values (the
    solver's steps have no component there).
    """
    if not isinstance(options, NumeRef2Options):
        raise ValueError(f"options: expected NumeRef2Options, got {type(options).__name__}")
    R0, t0, n1, d1, n2, d2 = _one_problem(R0, t0, n1, d1, n2, d2)
    if len(d1) == 0:
        return NumeRef2Result(R0.copy(), t0.copy(), 0, 0, -1, 0.0)
    w = options.rot_prior_weight

    cache = {}

    def fun(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = residuals_and_jacobian(x, R0, t0, n1, d1, n2, d2, w)
        return cache[key][0]

    def jac(x):
        fun(x)
        return cache[x.tobytes()][1].copy()  # scipy scales the Jacobian in place

    sol = least_squares(fun, np.concatenate([np.zeros(3), t0]), jac=jac, method="trf", loss=grouped_huber,
                        f_scale=options.huber_delta_m, max_nfev=options.max_nfev,
                        ftol=options.ftol, xtol=options.xtol, gtol=options.gtol)
    R = R0 @ Rotation.from_rotvec(sol.x[:3]).as_matrix()
    # Keep t0 along the directions the warped normals do not observe (the cost does not depend on them).
    _, sv, Vt = np.linalg.svd(n1 @ R.T, full_matrices=False)  # the full U would be M x M
    observed = Vt[: int(_observed(sv, options.rank_tol).sum())]  # rows of Vt follow the descending sv
    t = t0 + observed.T @ (observed @ (sol.x[3:] - t0))
    return NumeRef2Result(R, t, int(sol.nfev), int(sol.njev or 0), int(sol.status), float(sol.cost))
