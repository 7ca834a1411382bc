"""Differentiable plane geometry of the official NOPE-SAC heads, in torch.

Convention (the official code's, research/nopesac_official.md section 1): planes are offset-scaled
normals ``p = n * d`` in each view's OpenCV frame; poses (t, q) are camera 1 in camera 2's
**Habitat** frame (x right, y up, z back), ``X2 = R(q) X1 + t``, q = (w, x, y, z); F = diag(1, -1, -1)
takes OpenCV vectors to Habitat. Everything here reproduces the official formulas with their
epsilons (1e-5 in the warp denominator, 1e-10 in the normal / offset splits), so that float64 runs
match the official outputs to ~1e-12. The numpy core's counterparts (exact geometry, OpenCV axes) are
``planegeom.warp_planes``, ``planegeom.plane_costs`` and ``planegeom.geometric_distances``.

The quaternion-to-matrix conversion is written out here (not taken from scipy) because it must be
differentiable and, like the official code, must not re-normalise q.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

__all__ = [
    "WARP_EPS",
    "SPLIT_EPS",
    "habitat_from_opencv",
    "quat_wxyz_to_matrix",
    "warp_foot_points",
    "split_planes",
    "unit",
    "geometry_rows",
    "local_geometry_rows",
    "hypothesis_costs",
    "normal_angle_and_offset",
    "post_filter",
]

#: the official warp divides by (|R F p| + WARP_EPS)^2 (section 1.5)
WARP_EPS = 1e-5
#: the official normal / offset split n = p / (|p| + SPLIT_EPS) (section 2.3)
SPLIT_EPS = 1e-10


def habitat_from_opencv(v: torch.Tensor) -> torch.Tensor:
    """F v with F = diag(1, -1, -1): (..., 3) vectors from OpenCV to Habitat axes (F is its own inverse)."""
    return v * v.new_tensor([1.0, -1.0, -1.0])


def quat_wxyz_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) (w, x, y, z), Hamilton, **not** re-normalised.

    The official ``quaternion2rotmatrix`` (research/nopesac_official.md section 1.4); for unit q it is
    the usual rotation, and R(-q) = R(q).
    """
    w, x, y, z = q.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def warp_foot_points(p1: torch.Tensor, R: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
    """View-1 planes in camera 2's Habitat frame as foot points, the official way (section 1.5).

    p1: (..., 3) view-1 planes n*d (OpenCV, metres); R: (..., 3, 3) and t: (..., 3) Habitat pose,
    or t None for the rotation-only warp. With b = R F p1 and a = b + t, returns
    ``(a . b) / (|b| + 1e-5)^2 * b`` (..., 3): close to ``(d1 + n_w . t) n_w`` with n_w = R F n1, so
    a plane seen from behind flips its direction.
    """
    b = (R @ habitat_from_opencv(p1)[..., None])[..., 0]
    a = b if t is None else b + t
    scale = (a * b).sum(-1) / (torch.linalg.vector_norm(b, dim=-1) + WARP_EPS) ** 2
    return scale[..., None] * b


def split_planes(p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(n (..., 3), d (...)) = (p / (|p| + 1e-10), |p|) of plane vectors p = n*d (official split)."""
    d = torch.linalg.vector_norm(p, dim=-1)
    return p / (d[..., None] + SPLIT_EPS), d


def unit(v: torch.Tensor) -> torch.Tensor:
    """v / max(|v|, 1e-12) (..., 3): the exact normalisation the official costs and the matcher use."""
    return F.normalize(v, dim=-1)


def geometry_rows(p1: torch.Tensor, p2: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 8 numbers G reads per correspondence, with view 1 warped by the initial pose (section 2.3).

    p1, p2: (P, 3) matched planes n*d of views 1 and 2 (OpenCV, metres); R: (P, 3, 3), t: (P, 3) the
    initial (AIM) pose of each row's pair (Habitat). Returns (rows (P, 8), sig (P,)):
    rows = [sig n1w (3), sig d1w (1), F n2 (3), d2 (1)] with (n1w, d1w) the split of the warped foot
    point; sig = +1 iff the x components of the full and the rotation-only warp agree in sign
    (0 counts as agreement), which recovers the sign of the warped offset that the foot point loses.
    """
    warped = warp_foot_points(p1, R, t)
    rotated = warp_foot_points(p1, R, None)
    sig = torch.where(warped[..., 0] * rotated[..., 0] >= 0, 1.0, -1.0).to(p1.dtype)
    n1w, d1w = split_planes(warped)
    n2, d2 = split_planes(habitat_from_opencv(p2))
    rows = torch.cat([sig[..., None] * n1w, (sig * d1w)[..., None], n2, d2[..., None]], dim=-1)
    return rows, sig


def local_geometry_rows(p1: torch.Tensor, p2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """G's 8 numbers per correspondence without the warp: each view's plane as it is (section 2.3).

    The official ``WARP_PLANE_IN_CAM_REF_ON = False`` branch (the paper's "Warp Plane" ablation,
    tab:cam_AIM_warpPlane_ab): p1, p2 (P, 3) matched planes n*d of views 1 and 2 (OpenCV, metres), no
    pose, no flip. Returns (rows (P, 8), sig (P,)) with rows = [n1 (3), d1 (1), n2 (3), d2 (1)] (the
    official split, ``split_planes``) and sig = +1 (the offsets are the local ones, d >= 0).
    """
    n1, d1 = split_planes(p1)
    n2, d2 = split_planes(p2)
    rows = torch.cat([n1, d1[..., None], n2, d2[..., None]], dim=-1)
    return rows, torch.ones_like(d1)


def hypothesis_costs(p1: torch.Tensor, p2: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation and translation costs of H hypotheses against M correspondences (paper Eq. (16), section 2.5).

    p1, p2: (H, M, 3) the planes n*d of each hypothesis' pair (OpenCV, metres); R: (H, 3, 3),
    t: (H, 3) the hypotheses (Habitat). Returns (cost_rot, cost_trans), each (H, M):
    ``|unit(warp(p1; R, 0)) - unit(F p2)|`` (unit-normal distance, in [0, 2]) and
    ``|warp(p1; R, t) - F p2|`` (foot-point distance, metres). Callers mask padding columns.
    """
    p2h = habitat_from_opencv(p2)
    n2 = unit(p2h)
    Rm = R[:, None]
    nr = unit(warp_foot_points(p1, Rm, None))
    cost_rot = torch.linalg.vector_norm(nr - n2, dim=-1)
    cost_trans = torch.linalg.vector_norm(warp_foot_points(p1, Rm, t[:, None]) - p2h, dim=-1)
    return cost_rot, cost_trans


def normal_angle_and_offset(p1: torch.Tensor, p2: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Angle between normals (degrees, signed normals, 0..180) and offset difference (metres).

    p1: (..., 3) view-1 planes, p2: (..., 3) view-2 planes (n*d, OpenCV); R (..., 3, 3), t (..., 3)
    Habitat poses; all broadcast together. The angle is acos of the cosine between the rotation-only
    warped normal and F n2; the offset difference is ``| |w| - |p2| |`` when the fully warped foot
    point w and F p2 point the same way, ``|w| + |p2|`` otherwise (sections 2.5, 2.9 and 5.3).
    Unclamped: the matcher clamps to [1e-10, 5] m. Not differentiable at 0 and 180 degrees.
    """
    p2h = habitat_from_opencv(p2)
    n2, d2 = unit(p2h), torch.linalg.vector_norm(p2h, dim=-1)
    cos = (unit(warp_foot_points(p1, R, None)) * n2).sum(-1).clamp(-1.0, 1.0)
    angle = torch.rad2deg(torch.acos(cos))
    w = warp_foot_points(p1, R, t)
    dw = torch.linalg.vector_norm(w, dim=-1)
    agree = (w * n2).sum(-1) >= 0
    offset = torch.where(agree, (dw - d2).abs(), dw + d2)
    return angle, offset


def post_filter(p1: torch.Tensor, p2: torch.Tensor, q: torch.Tensor, t: torch.Tensor,
                *, max_angle_deg: float = 45.0, max_offset: float = 1.0) -> torch.Tensor:
    """Which matched pairs the final pose keeps (the official post-refinement filter, section 2.9).

    p1, p2: (..., 3) matched planes n*d (OpenCV); q (..., 4), t (..., 3) the final pose (Habitat),
    broadcast with the pairs. A pair is kept when the normal angle is under ``max_angle_deg`` and the
    offset difference under ``max_offset`` metres (``normal_angle_and_offset``). The official code
    flips q to w >= 0 first, which leaves R(q) unchanged, and clamps the offset to [1e-4, 10] m,
    which changes no decision at a 1 m threshold. Returns a bool tensor (...).
    """
    angle, offset = normal_angle_and_offset(p1, p2, quat_wxyz_to_matrix(q), t)
    return (angle < max_angle_deg) & (offset < max_offset)
