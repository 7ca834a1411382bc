"""Input validation shared by every public function: each failure is a ValueError naming the argument.

Tolerances (documented once, used everywhere):

* unit normals: ``| ||n|| - 1 | <= 1e-6`` for float64 input, ``1e-5`` for lower precision input;
* rotations: ``max |R^T R - I| <= 1e-6`` (float64) or ``1e-5`` (lower precision), and ``det R > 0``;
* quaternions: ``| ||q|| - 1 | <= 1e-5`` unless the caller asks for normalisation.

Arrays are returned as float64 (float32 and integer input is accepted and converted). float16 is
refused ("float16 is not supported"): its rounding (about 5e-4 on a unit vector) is far outside the
unit-norm and rotation tolerances, and accepting it with a looser one would let non-unit data through.
A required array given as None is a ValueError naming it.
"""

from __future__ import annotations

import numpy as np

UNIT_TOL_F64 = 1e-6
UNIT_TOL_LOW = 1e-5
QUAT_TOL = 1e-5


def _tolerance(x) -> float:
    dtype = getattr(x, "dtype", None)
    if dtype is not None and dtype.kind == "f" and dtype.itemsize < 8:
        return UNIT_TOL_LOW
    return UNIT_TOL_F64


def as_float(x, name: str, *, trailing: tuple[int, ...] = (), min_ndim: int | None = None) -> np.ndarray:
    """Convert ``x`` to a finite float64 array whose last dimensions are ``trailing``."""
    if x is None:
        raise ValueError(f"{name}: required, got None")
    try:
        arr = np.asarray(x)
    except Exception as exc:  # pragma: no cover - numpy raises on ragged input
        raise ValueError(f"{name}: not convertible to an array ({exc})") from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    if arr.dtype == np.float16:
        raise ValueError(f"{name}: float16 is not supported (too coarse for unit normals and rotations); "
                         "pass float32 or float64")
    out = arr.astype(np.float64, copy=False)
    want_ndim = len(trailing) if min_ndim is None else max(min_ndim, len(trailing))
    if out.ndim < want_ndim or (trailing and out.shape[out.ndim - len(trailing):] != trailing):
        shape = "(..., " + ", ".join(map(str, trailing)) + ")" if trailing else f"at least {want_ndim}-D"
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return out


def unit_vectors(x, name: str) -> np.ndarray:
    """Finite float64 array of shape (..., 3) whose rows have unit norm (tolerance above)."""
    out = as_float(x, name, trailing=(3,))
    norms = np.sqrt(np.einsum("...i,...i->...", out, out))
    bad = np.abs(norms - 1.0) > _tolerance(np.asarray(x))
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        worst = norms[idx]
        what = "zero normal" if worst < 1e-12 else f"norm {worst:.6g}"
        raise ValueError(f"{name}: expected unit vectors, got {what} at index {idx}")
    return out


def positive(x, name: str) -> np.ndarray:
    """Finite float64 array with every entry > 0 (plane offsets, distances, scales)."""
    out = as_float(x, name)
    if np.any(out <= 0):
        idx = tuple(int(i) for i in np.argwhere(out <= 0)[0])
        raise ValueError(f"{name}: expected positive values, got {out[idx]:.6g} at index {idx}")
    return out


def _orthonormality(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # max |R^T R - I| and det sign from entrywise products: a stacked 3x3 matmul is ~10x slower in numpy.
    c = [[R[..., a, i] for a in range(3)] for i in range(3)]  # c[i] = column i as three arrays
    err = np.zeros(R.shape[:-2])
    for i in range(3):
        for j in range(i, 3):
            g = c[i][0] * c[j][0] + c[i][1] * c[j][1] + c[i][2] * c[j][2]
            np.maximum(err, np.abs(g - 1.0) if i == j else np.abs(g), out=err)
    # For an orthonormal matrix det = +-1; the triple product of its columns gives the sign.
    cross = (c[1][1] * c[2][2] - c[1][2] * c[2][1], c[1][2] * c[2][0] - c[1][0] * c[2][2],
             c[1][0] * c[2][1] - c[1][1] * c[2][0])
    det = c[0][0] * cross[0] + c[0][1] * cross[1] + c[0][2] * cross[2]
    return err, det


def rotations(x, name: str) -> np.ndarray:
    """Finite float64 array of shape (..., 3, 3) of proper rotations (orthonormal, det +1)."""
    out = as_float(x, name, trailing=(3, 3))
    if out.size == 0:
        return out
    err, det = _orthonormality(out)
    tol = _tolerance(np.asarray(x))
    if np.any(err > tol):
        idx = tuple(int(i) for i in np.argwhere(err > tol)[0])
        raise ValueError(f"{name}: not orthonormal (max |R^T R - I| = {err[idx]:.3g}) at index {idx}")
    if np.any(det <= 0):
        idx = tuple(int(i) for i in np.argwhere(det <= 0)[0])
        raise ValueError(f"{name}: determinant is not +1 (a reflection) at index {idx}")
    return out


def hypotheses(R, t):
    """K poses per problem: rotations R (..., K, 3, 3) and translations t (..., K, 3) with the same K."""
    R = rotations(R, "R")
    t = as_float(t, "t", trailing=(3,))
    if R.ndim < 3 or t.ndim < 2 or R.shape[-3] != t.shape[-2]:
        raise ValueError(f"R, t: expected (..., K, 3, 3) and (..., K, 3) with the same K, got {R.shape} and {t.shape}")
    return R, t


def mask(x, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Boolean array broadcastable to ``shape``, returned broadcast to it."""
    if x is None:
        raise ValueError(f"{name}: required, got None")
    arr = np.asarray(x)
    if arr.dtype != np.bool_:
        raise ValueError(f"{name}: expected a boolean mask, got dtype {arr.dtype}")
    try:
        return np.broadcast_to(arr, shape)
    except ValueError:
        raise ValueError(f"{name}: shape {arr.shape} does not broadcast to {shape}") from None


def weights(x, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Non-negative finite float64 weights broadcast together with ``shape`` (extra batch dimensions allowed)."""
    out = as_float(x, name)
    if np.any(out < 0):
        raise ValueError(f"{name}: weights must be non-negative")
    try:
        return np.broadcast_to(out, np.broadcast_shapes(out.shape, shape))
    except ValueError:
        raise ValueError(f"{name}: shape {out.shape} does not broadcast to {shape}") from None


def lead_shape(**arrays_and_cores) -> tuple[int, ...]:
    """Broadcast the leading (batch) shapes of several arrays.

    Call as ``lead_shape(normals=(arr, 2), R=(arr, 2))``: each value is the array and the number of
    trailing core dimensions that do not take part in broadcasting.
    """
    shapes = {}
    for name, (arr, core) in arrays_and_cores.items():
        shapes[name] = arr.shape[: arr.ndim - core]
    try:
        return np.broadcast_shapes(*shapes.values())
    except ValueError:
        desc = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise ValueError(f"batch shapes do not broadcast: {desc}") from None


def same_count(name_a: str, a: np.ndarray, axis_a: int, name_b: str, b: np.ndarray, axis_b: int) -> None:
    """Check that two arrays agree on the size of a core axis (e.g. number of correspondences)."""
    if a.shape[axis_a] != b.shape[axis_b]:
        raise ValueError(
            f"{name_a} and {name_b} disagree: {a.shape[axis_a]} vs {b.shape[axis_b]} entries "
            f"(shapes {a.shape} and {b.shape})"
        )


def option(value, name: str, choices) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {sorted(choices)}, got {value!r}")
    return value


def finite_scalar(x, name: str, *, positive_only: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {x!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {v}")
    if positive_only and v <= 0:
        raise ValueError(f"{name}: expected a positive number, got {v}")
    if nonneg and v < 0:
        raise ValueError(f"{name}: expected a non-negative number, got {v}")
    return v


def integer(x, name: str, *, minimum: int = 0) -> int:
    """An integer (Python or numpy, not bool) of at least ``minimum``, else ValueError naming ``name``."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")
        raise ValueError(f"{name}: expected {kind}, got {x!r}")
    return int(x)


def image_size(size, name: str = "size") -> tuple[int, int]:
    """(W, H) of an image: two positive integers."""
    if not isinstance(size, (tuple, list)) or len(size) != 2:
        raise ValueError(f"{name}: expected (width, height), got {size!r}")
    for v in size:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: expected two positive integers (width, height), got {size!r}")
    return int(size[0]), int(size[1])


def intrinsics(K, name: str = "K") -> np.ndarray:
    """Float64 (3, 3) camera intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."""
    K = as_float(K, name, trailing=(3, 3))
    if K.ndim != 2 or K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or np.any(K[2] != np.array([0.0, 0.0, 1.0])):
        raise ValueError(f"{name}: expected intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}")
    return K


PLANE_FILL = {"normal": np.array([0.0, 0.0, 1.0]), "offset": 1.0}


def correspondences(valid=None, **planes):
    """Validate the arrays of M plane correspondences; padding rows (valid False) are not checked.

    Keywords name the arrays: normals are ``n1``/``n2`` (..., M, 3) and must be unit, offsets are
    ``d1``/``d2`` (..., M) and must be positive; ``valid`` is an optional (..., M) bool mask.
    Returns (dict of float64 arrays broadcast to a common batch shape, valid mask (..., M)).
    Padding rows are replaced by the plane z = 1, so downstream arithmetic stays finite.
    """
    arrays, cores = {}, {}
    M = None
    for name, x in planes.items():
        is_normal = name.startswith("n")
        arr = as_float(x, name, trailing=(3,) if is_normal else (), min_ndim=2 if is_normal else 1)
        count = arr.shape[-2] if is_normal else arr.shape[-1]
        if M is None:
            M, first = count, name
        elif count != M:
            raise ValueError(f"{name} and {first} disagree on the number of correspondences: {count} vs {M} "
                             f"(shape {arr.shape})")
        arrays[name], cores[name] = arr, (2 if is_normal else 1)
    lead = lead_shape(**{k: (arrays[k], cores[k]) for k in arrays})
    v = np.ones(lead + (M,), dtype=bool) if valid is None else np.asarray(valid)
    if valid is not None:
        if v.dtype != np.bool_:
            raise ValueError(f"valid: expected a boolean mask, got dtype {v.dtype}")
        try:
            lead = np.broadcast_shapes(lead, v.shape[:-1]) if v.ndim else lead
        except ValueError:
            raise ValueError(f"valid: shape {v.shape} does not broadcast with the batch shape {lead}") from None
        v = mask(v, "valid", lead + (M,))
    out = {}
    for name, arr in arrays.items():
        if name.startswith("n"):
            arr = np.broadcast_to(arr, lead + (M, 3))
            if not v.all():
                arr = np.where(v[..., None], arr, PLANE_FILL["normal"])
            out[name] = unit_vectors(arr, name)
        else:
            arr = np.broadcast_to(arr, lead + (M,))
            if not v.all():
                arr = np.where(v, arr, PLANE_FILL["offset"])
            out[name] = positive(arr, name)
    return out, v


def unchecked(cls, **fields):
    """An instance of the frozen dataclass ``cls`` from fields the library computed and owns, skipping
    its ``__post_init__`` checks (the synthetic pair loop): every field must be given, and arrays are
    made read-only in place, without copies."""
    obj = object.__new__(cls)
    for name, value in fields.items():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
        object.__setattr__(obj, name, value)
    return obj
