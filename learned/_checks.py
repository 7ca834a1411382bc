"""Input validation for the torch side: each failure is a ValueError naming the argument.

The numpy core validates with ``planegeom._checks``; these helpers do the same for tensors (shape,
dtype, finiteness, counts) without leaving torch, so that batched calls stay on one device.
"""

from __future__ import annotations

import torch

#: | ||q|| - 1 | allowed for input quaternions (float64; float32 and lower get 1e-4).
QUAT_TOL_F64 = 1e-5
QUAT_TOL_LOW = 1e-4


def tensor(x, name: str, *, trailing: tuple[int, ...], ndim: int, dtype: torch.dtype, device) -> torch.Tensor:
    """``x`` as a finite floating tensor of ``ndim`` dimensions ending in ``trailing``, cast to dtype/device."""
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x)
        except Exception as exc:
            raise ValueError(f"{name}: not convertible to a tensor ({exc})") from None
    if x.dtype == torch.bool or x.is_complex():
        raise ValueError(f"{name}: expected a real numeric tensor, got dtype {x.dtype}")
    if x.ndim != ndim or tuple(x.shape[ndim - len(trailing):]) != trailing:
        dims = ["B", "M"][: ndim - len(trailing)] + [str(s) for s in trailing]
        raise ValueError(f"{name}: expected shape ({', '.join(dims)}), got {tuple(x.shape)}")
    x = x.to(device=device, dtype=dtype)
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return x


def same_batch(**tensors: torch.Tensor) -> int:
    """The common first dimension of the tensors (ValueError listing them when they disagree)."""
    sizes = {name: int(t.shape[0]) for name, t in tensors.items()}
    if len(set(sizes.values())) > 1:
        raise ValueError("batch sizes differ: " + ", ".join(f"{k} {v}" for k, v in sizes.items()))
    return next(iter(sizes.values()))


def unit_quaternions(q: torch.Tensor, name: str) -> torch.Tensor:
    """Raise unless every row of ``q`` (..., 4) has unit norm (QUAT_TOL_*)."""
    norms = torch.linalg.vector_norm(q, dim=-1)
    tol = QUAT_TOL_F64 if q.dtype == torch.float64 else QUAT_TOL_LOW
    bad = (norms - 1.0).abs() > tol
    if bool(bad.any()):
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"{name}: expected unit quaternions (w, x, y, z), got norm {float(norms[idx]):.6g} at index {idx}")
    return q


def counts(x, name: str, *, batch: int, max_count: int, limit: int | None = None, device=None) -> torch.Tensor:
    """Integer counts (B,) with 0 <= count <= max_count (and <= limit, the model's capacity)."""
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    if x.dtype.is_floating_point or x.dtype == torch.bool or x.is_complex():
        raise ValueError(f"{name}: expected an integer tensor, got dtype {x.dtype}")
    if tuple(x.shape) != (batch,):
        raise ValueError(f"{name}: expected shape ({batch},), got {tuple(x.shape)}")
    x = x.to(device=device, dtype=torch.long)
    if batch and int(x.min()) < 0:
        raise ValueError(f"{name}: counts must be non-negative, got {int(x.min())}")
    if batch and int(x.max()) > max_count:
        raise ValueError(f"{name}: a count of {int(x.max())} exceeds the {max_count} rows given")
    if limit is not None and batch and int(x.max()) > limit:
        b = int(torch.argmax(x))
        raise ValueError(f"{name}: pair {b} has {int(x[b])} correspondences; the NOPE-SAC scoring layers take at most {limit}")
    return x


def bool_mask(x, name: str, shape: tuple[int, ...], device) -> torch.Tensor:
    """A boolean tensor of exactly ``shape``."""
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    if x.dtype != torch.bool:
        raise ValueError(f"{name}: expected a boolean mask, got dtype {x.dtype}")
    if tuple(x.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(x.shape)}")
    return x.to(device)


def nonzero_planes(p: torch.Tensor, valid: torch.Tensor, name: str) -> None:
    """Raise when a valid plane vector n*d (..., 3) has zero length (no normal)."""
    bad = (torch.linalg.vector_norm(p, dim=-1) < 1e-9) & valid
    if bool(bad.any()):
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"{name}: zero-length plane vector (no normal) at index {idx}")
