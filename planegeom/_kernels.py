"""Elementwise kernels of the core's fast path, on component-first, batch-last arrays.

numpy runs an elementwise operation fastest as one long contiguous loop. The public layout
(..., M, 3) puts a length-3 axis innermost, which makes every broadcast or strided operation a
short inner loop (four to six times slower, measured). The hot functions therefore convert once to
this layout, compute with plain elementwise arithmetic, and hand back transposed views:

* a vector field is (3, *S), a 3x3 matrix field (3, 3, *S) with entry [i, j], a scalar field S;
* S ends with the flattened batch axis N (e.g. (M, N) for M planes per problem, (K, N) for K poses).

Everything here is private and unvalidated; callers check their inputs first.
"""

from __future__ import annotations

import numpy as np

# --- layout conversion -------------------------------------------------------------------------


def flat(x: np.ndarray, lead: tuple[int, ...], core: tuple[int, ...]) -> np.ndarray:
    """Broadcast x to lead + core and flatten the batch: (N,) + core with N = prod(lead)."""
    return np.broadcast_to(x, lead + core).reshape((int(np.prod(lead)),) + core)


def vec_in(x: np.ndarray) -> np.ndarray:
    """(N, 3) -> (3, N) or (N, M, 3) -> (3, M, N), contiguous."""
    return np.ascontiguousarray(x.T if x.ndim == 2 else x.transpose(2, 1, 0))


def vec_out(v: np.ndarray) -> np.ndarray:
    """Inverse of ``vec_in`` (a view)."""
    return v.T if v.ndim == 2 else v.transpose(2, 1, 0)


def mat_in(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (3, 3, N) or (N, K, 3, 3) -> (3, 3, K, N), contiguous, entry [i, j] kept."""
    return np.ascontiguousarray(R.transpose(1, 2, 0) if R.ndim == 3 else R.transpose(2, 3, 1, 0))


def mat_out(R: np.ndarray) -> np.ndarray:
    """Inverse of ``mat_in`` (a view)."""
    return R.transpose(2, 0, 1) if R.ndim == 3 else R.transpose(3, 2, 0, 1)


def scal_in(x: np.ndarray) -> np.ndarray:
    """(N,) -> (N,) or (N, M) -> (M, N), contiguous."""
    return np.ascontiguousarray(x.T)


def scal_out(x: np.ndarray) -> np.ndarray:
    """Inverse of ``scal_in`` (a view); also (K, M, N) -> (N, K, M)."""
    return x.transpose(2, 0, 1) if x.ndim == 3 else x.T


# --- small linear algebra ----------------------------------------------------------------------


#: Up to this many entries ``ordered_sum`` adds them in a Python loop, beyond it with ``np.add.accumulate``
#: (the same order, so the same bytes).
ORDERED_LOOP_MAX = 256


def ordered_sum(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Sum of x along ``axis``, adding the entries one after another in index order.

    numpy's ``sum`` and ``einsum`` group the terms by the array's length and memory layout (pairwise
    and SIMD summation), so a problem's total would change in its last bits with the batch it sits in
    and with the padding after it. Here a total depends only on its own entries, and zero padding after
    them adds nothing (starting from +0, or the final + 0.0, turns a -0 total into +0): what makes
    ``refine(p)`` equal ``refine_batch([..., p, ...])`` byte for byte.
    """
    x = np.asarray(x)
    n = x.shape[axis]
    if n > ORDERED_LOOP_MAX:   # one C loop, at the cost of a temporary of x's size
        return np.add.accumulate(x, axis=axis).take(-1, axis=axis) + 0.0
    rows = np.moveaxis(x, axis, 0)
    out = np.zeros(rows.shape[1:], dtype=np.result_type(x.dtype, np.float64))
    for row in rows:   # few entries: in place, no temporary
        out += row
    return out


def ordered_matsum(w: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum_m w[..., m] a[..., m, :, None] b[..., m, None, :] (..., 3, 3), in index order (``ordered_sum``)."""
    return ordered_sum((w[..., None, None] * a[..., :, None]) * b[..., None, :], axis=-3)


def ordered_vecsum(w: np.ndarray, a: np.ndarray) -> np.ndarray:
    """sum_m w[..., m] a[..., m, :] (..., 3), in index order (``ordered_sum``)."""
    return ordered_sum(w[..., None] * a, axis=-2)


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a . b over the last axis (3 components), component by component in a fixed order."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def matvec(R, v):
    """R (3, 3, *A) times v (3, *B) -> (3, *broadcast(A, B))."""
    return np.stack([R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2] for i in range(3)])


def matTvec(R, v):
    """R^T v for R (3, 3, *A) and v (3, *B)."""
    return np.stack([R[0, j] * v[0] + R[1, j] * v[1] + R[2, j] * v[2] for j in range(3)])


# --- rotations ---------------------------------------------------------------------------------

#: ([v]x X)[i, j] = sum over (sign, p, k) of sign * v[p] * X[k, j], row by row.
_SKEW_TERMS = (((-1, 2, 1), (1, 1, 2)), ((1, 2, 0), (-1, 0, 2)), ((-1, 1, 0), (1, 0, 1)))


def rotation_between(a, b, then=None):
    """The smallest rotation taking unit a onto unit b, times ``then`` (3, 3, *S) when given.

    Rodrigues with the axis u of v = a x b and the angle's cosine c and sine s: R = c I + [v]x + q v v^T,
    q = 1 / (1 + c) for c > 0 and (1 - c) / s^2 otherwise (the two are equal; each is exact where the
    other cancels). Inputs are renormalised and (c, s) rescaled to c^2 + s^2 = 1, so R is orthonormal
    to rounding for any input. Where a and b are within 1e-6 of opposite the axis of a x b is too
    uncertain, and a half-turn that maps a onto b is used instead (about the bisector a + b, or, for
    |a + b| <= 1e-8, about an axis orthogonal to a - b): it differs from the smallest rotation by
    at most about 1e-6 rad. Hand-written because scipy's ``Rotation.align_vectors`` is not batched.
    """
    a = a / np.sqrt(dot(a, a))
    b = b / np.sqrt(dot(b, b))
    v = cross(a, b)
    s = np.sqrt(dot(v, v))
    c = dot(a, b)
    r = np.hypot(s, c)  # 1 up to rounding; dividing by it makes c^2 + s^2 = 1 and |v| = s exactly enough
    v /= r
    c /= r
    s /= r
    # q = 1 / (1 + c) where c > 0, else (1 - c) / s^2; left 0 where s = 0 and c = -1 (handled below).
    pos = c > 0
    q = np.where(pos, 1.0 + c, s * s)
    q = np.divide(np.where(pos, 1.0, 1.0 - c), q, out=q, where=q > 0)
    shape = c.shape if then is None else np.broadcast_shapes(c.shape, then.shape[2:])
    if then is None:
        then = np.zeros((3, 3) + shape)
        then[0, 0] = then[1, 1] = then[2, 2] = 1.0
    out = np.empty((3, 3) + shape)
    w = np.empty(shape)
    tmp = np.empty(shape)
    for j in range(3):
        col = then[:, j]
        np.multiply(v[0], col[0], out=w)
        w += np.multiply(v[1], col[1], out=tmp)
        w += np.multiply(v[2], col[2], out=tmp)
        w *= q  # q (v^T then)_j
        for i, terms in enumerate(_SKEW_TERMS):
            o = np.multiply(c, col[i], out=out[i, j])
            for sign, p, k in terms:
                (np.add if sign > 0 else np.subtract)(o, np.multiply(v[p], col[k], out=tmp), out=o)
            o += np.multiply(v[i], w, out=tmp)
    near_opposite = (c <= 0) & (s < 1e-6)
    if np.any(near_opposite):
        aa = np.broadcast_to(a, (3,) + shape)[:, near_opposite].T  # (n, 3)
        bb = np.broadcast_to(b, (3,) + shape)[:, near_opposite].T
        bisector = aa + bb
        blen = np.linalg.norm(bisector, axis=-1, keepdims=True)
        m = (aa - bb) / np.linalg.norm(aa - bb, axis=-1, keepdims=True)
        e = np.eye(3)[np.argmin(np.abs(m), axis=-1)]
        ortho = e - np.sum(e * m, axis=-1, keepdims=True) * m
        u = np.where(blen > 1e-8, bisector, ortho)
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        half_turn = 2.0 * u[:, :, None] * u[:, None, :] - np.eye(3)
        then_sel = np.broadcast_to(then, (3, 3) + shape)[:, :, near_opposite].transpose(2, 0, 1)
        out[:, :, near_opposite] = (half_turn @ then_sel).transpose(1, 2, 0)
    return out


def left_jacobian(w):
    """J_l(omega) (3, 3, *S) for rotation vectors w (3, *S), with Exp(omega + d) = Exp(J_l d) Exp(omega) to
    first order: I + a [w]x + b [w]x^2, a = (1 - cos t) / t^2, b = (t - sin t) / t^3 (series near 0).
    Hand-written: scipy has no SO(3) Jacobians. Public form: ``planegeom.rotations.left_jacobian``."""
    th2 = np.add.reduce(w * w, axis=0)
    small = th2 < 1e-8
    safe = np.where(small, 1.0, th2)
    th = np.sqrt(safe)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / safe)
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (th - np.sin(th)) / (th * safe))
    # [w]x^2 = w w^T - |w|^2 I
    J = b * w[:, None] * w[None]
    aw = a * w
    diag = 1.0 - b * th2
    J[0, 0] += diag
    J[1, 1] += diag
    J[2, 2] += diag
    J[0, 1] -= aw[2]
    J[1, 0] += aw[2]
    J[0, 2] += aw[1]
    J[2, 0] -= aw[1]
    J[1, 2] -= aw[0]
    J[2, 1] += aw[0]
    return J


def polar_newton(Y, max_iterations: int = 30):
    """Orthogonal polar factor of Y (3, 3, *S) by the scaled Newton iteration.

    Z <- (g Z + Z^-T / g) / 2 with g = sqrt(|Z^-1|_F / |Z|_F) (Higham, SIAM J. Sci. Stat. Comput.
    1986). Returns (Z, converged (*S)); a row converges once a step changes it by < 1e-10, after
    which quadratic convergence has made the new iterate exact to rounding.
    A row stops changing once it has converged, so its result does not depend on the other rows.
    """
    z = [Y[i, j] for i in range(3) for j in range(3)]
    converged = np.zeros(Y.shape[2:], dtype=bool)
    for _ in range(max_iterations):
        z00, z01, z02, z10, z11, z12, z20, z21, z22 = z
        cof = [z11 * z22 - z12 * z21, z12 * z20 - z10 * z22, z10 * z21 - z11 * z20,
               z02 * z21 - z01 * z22, z00 * z22 - z02 * z20, z01 * z20 - z00 * z21,
               z01 * z12 - z02 * z11, z02 * z10 - z00 * z12, z00 * z11 - z01 * z10]
        det = z00 * cof[0] + z01 * cof[1] + z02 * cof[2]
        inv_t = [c / det for c in cof]  # (Z^-1)^T = cofactor matrix / det
        g = np.sqrt(np.sqrt(sum(c * c for c in inv_t) / sum(a * a for a in z)))
        new = [0.5 * (g * a + c / g) for a, c in zip(z, inv_t)]
        delta = np.maximum.reduce([np.abs(a - b) for a, b in zip(new, z)])
        z = [np.where(converged, a, b) for a, b in zip(z, new)]
        converged = converged | (delta < 1e-10)
        if converged.all():
            break
    return np.stack(z).reshape((3, 3) + Y.shape[2:]), converged


def project_to_so3(X):
    """Nearest rotation (Frobenius) of each X (3, 3, *S), det +1; Newton where well-conditioned, else SVD."""
    scale = np.sqrt(sum(X[i, j] ** 2 for i in range(3) for j in range(3)) / 3.0)
    Y = X / np.where(scale > 0, scale, 1.0)
    good = dot(Y[:, 0], cross(Y[:, 1], Y[:, 2])) > 1e-3  # det of the normalised matrix
    out = np.empty_like(Y)
    done = np.zeros(good.shape, bool)
    if good.all():
        out[...], done = polar_newton(Y)
    elif good.any():
        Z, conv = polar_newton(Y[:, :, good])
        out[:, :, good] = Z
        done[good] = conv
    if not done.all():
        rest = ~done
        U, _, Vt = np.linalg.svd(Y[:, :, rest].transpose(2, 0, 1))
        d = np.sign(np.linalg.det(U @ Vt))
        U[..., :, 2] *= np.where(d == 0, 1.0, d)[:, None]
        out[:, :, rest] = (U @ Vt).transpose(1, 2, 0)
    return out


def rotation_mean(R, w):
    """Chordal L2 mean of rotations R (3, 3, K, *S) with weights w (K, *S) summing to 1 over K:
    the projection of the weighted sum onto SO(3) (Hartley et al., IJCV 2013)."""
    return project_to_so3(ordered_sum(R * w, axis=2))


def weighted_pose_mean(R, t, w_r, w_t):
    """``rotation_mean`` of R (3, 3, K, N) with w_r, and the w_t-weighted mean of t (3, K, N)."""
    return rotation_mean(R, w_r), ordered_sum(t * w_t, axis=1)


# --- planes and poses --------------------------------------------------------------------------


def official_warp_scale(s, d1, offset_eps: float):
    """Signed warped offsets as the official warp computes them: it divides by (|p| + eps)^2 instead of
    |p|^2 (research/nopesac_official.md 1.5), which scales s by (d1 / (d1 + eps))^2. eps = 0: unchanged."""
    return s * (d1 / (d1 + offset_eps)) ** 2 if offset_eps else s


def one_plane(R0, t0, n1, d1, n2, d2):
    """One-plane hypotheses: R0 (3, 3, *A), t0 (3, *A), planes (3, *S) / S with A broadcasting to S."""
    R = rotation_between(matvec(R0, n1), n2, then=R0)
    step = d2 - d1 - dot(n2, t0)
    return R, t0 + step * n2


def _signed_offsets(R, t, n1, d1, offset_eps, tmp):
    """Signed warped offsets d1 + (R_k n1_j) . t_k, (K, M, N), via n1 . (R^T t); ``tmp`` is scratch."""
    u = matTvec(R, t)[:, :, None, :]
    s = np.multiply(u[0], n1[0])
    for j in (1, 2):
        s += np.multiply(u[j], n1[j], out=tmp)
    s += d1
    return official_warp_scale(s, d1, offset_eps)


def _warped_normal(R, n1, i, out, tmp):
    """Component i of R_k n1_j for hypotheses R (3, 3, K, N) and normals n1 (3, M, N), into out (K, M, N)."""
    np.multiply(R[i, 0, :, None], n1[0], out=out)
    for j in (1, 2):
        out += np.multiply(R[i, j, :, None], n1[j], out=tmp)
    return out


def warp_terms(R, t, n1, d1, offset_eps: float = 0.0):
    """For hypotheses R (3, 3, K, N), t (3, K, N) and view-1 planes n1 (3, M, N), d1 (M, N): the warped
    normals R_k n1_j (3, K, M, N) and signed warped offsets d1 + (R_k n1_j) . t_k (K, M, N)."""
    shape = (R.shape[2],) + n1.shape[1:]
    tmp = np.empty(shape)  # products go through one scratch array: large temporaries cost page faults
    Rn = np.empty((3,) + shape)
    for i in range(3):
        _warped_normal(R, n1, i, Rn[i], tmp)
    return Rn, _signed_offsets(R, t, n1, d1, offset_eps, tmp)


def costs(R, t, n1, d1, n2, d2, offset_eps: float = 0.0):
    """Rotation and translation costs (K, M, N) of hypotheses R (3, 3, K, N), t (3, K, N) against
    correspondences n1, n2 (3, M, N), d1, d2 (M, N); paper Eq. (16), see ``planegeom.plane_costs``.

    One warped-normal component at a time, to keep memory traffic down. The translation cost comes
    from the foot points directly: shorter formulas such as (s - d2)^2 + s d2 |n' - n2|^2 cancel for
    planes seen from behind (s < 0).
    """
    shape = (R.shape[2],) + n1.shape[1:]
    tmp = np.empty(shape)
    x = np.empty(shape)
    s = _signed_offsets(R, t, n1, d1, offset_eps, tmp)
    cost_r = np.zeros(shape)
    cost_t = np.zeros(shape)
    for i in range(3):
        _warped_normal(R, n1, i, x, tmp)
        np.multiply(s, x, out=tmp)
        tmp -= d2 * n2[i]
        tmp *= tmp
        cost_t += tmp
        x -= n2[i]
        x *= x
        cost_r += x
    return np.sqrt(cost_r, out=cost_r), np.sqrt(cost_t, out=cost_t)


def residuals(R, t, n1, d1, n2, d2):
    """Angle (degrees) between R_k n1_j and n2_j, and |d1 + (R_k n1_j) . t_k - d2_j| (metres), (K, M, N)."""
    Rn, s = warp_terms(R, t, n1, d1)
    cos = dot(Rn, n2)
    sin = np.sqrt(sum(c * c for c in cross(Rn, n2)))
    s -= d2
    return np.degrees(np.arctan2(sin, cos)), np.abs(s, out=s)
