"""An initial pose for an RGB-D pair without one: plane hypotheses verified against the depth images.

SIFT + 5-point is the usual start, but indoor RGB-D frames are often too plain for it: on four wide
ICL-NUIM pairs (19 to 66 degrees) whole-image SIFT gave 13 to 92 ratio-test matches and 5-point poses
14 to 179 degrees off. Planes fitted to depth, on the other hand, are precise to a few centimetres
and degrees, so the pose is searched among plane correspondences (a hypothesise-and-verify search):

1. **Three planes** (the ``triplet_planes`` largest of each view; their normals' determinant above
   ``min_triplet_det``, the three pairwise angles agreeing within ``angle_tol_deg``, colours alike):
   each ordered triple match fixes the pose (Kabsch on the normals, then the 3 x 3 system
   ``(R n1) . t = d2 - d1``). At most ``max_triplet_hypotheses``, those whose warped planes agree with
   most of view 2's (area-weighted).
2. **Two planes** (the ``pair_planes`` largest; at least ``min_pair_angle_deg`` apart): the rotation and
   the translation across the line where both planes meet; along that line, direction u, the
   translation ``t0 + s u`` is free. The ``max_pair_rotations`` rotations with the best normal
   agreement that differ by ``rotation_nms_deg`` are kept; for each, a vote of all plane pairs on s
   (``slide_range_m`` either way in ``slide_step_m`` steps) gives its ``slide_keep`` best s, and a
   ``slide_grid_m`` grid covers the line when no plane constrains it.
3. **Refit**: each hypothesis is refitted by the weighted closed form (``relpose_closed_form``) on the
   planes it matches (within 10 degrees and 15 cm, mutual), anchored at itself where they leave
   directions free; both the hypothesis and its refit compete.
4. **Verification** by depth consistency (``depth_agreement``: points of view 1 that land on view 2's
   depth within ``depth_abs_m + depth_rel * z``, minus ``violation_weight`` times those that land in
   front of it): all on
   ``coarse_points`` points, the best
   ``fine_candidates`` refitted again (5 degrees, 8 cm) and scored on every ``fine_stride``-th pixel.

Returns the best pose; the refiners then refine it on the matched planes (and pixels).

Convention: OpenCV camera frames, metres, ``cam2_from_cam1``; planes ``n . X = d`` with d > 0.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .. import validate
from ..planes import PlaneSet
from ..pose import Pose
from ..solvers import relpose_closed_form, relpose_rotation_from_normals
from .appearance import appearance_affinity
from .geometry import depth_agreement, lift_depth

__all__ = ["InitialPoseOptions", "InitialPose", "initial_pose"]


@dataclass(frozen=True)
class InitialPoseOptions:
    """The search of the module docstring. Tolerances follow the noise of planes fitted to depth
    (normals within a few degrees, offsets within a few centimetres) and of the depth itself (3 cm
    + 2 % of the depth); a point seen through a surface counts ``violation_weight`` = 4 against a pose
    (strong evidence of a wrong pose, while agreement also grows with mere overlap: a slide along two
    walls that widens the overlap would otherwise win); the counts bound the search (about a tenth
    of a second per pair on a busy two-core machine)."""

    triplet_planes: int = 10
    pair_planes: int = 14
    angle_tol_deg: float = 8.0
    offset_tol_m: float = 0.05
    min_triplet_det: float = 0.2
    min_pair_angle_deg: float = 20.0
    appearance_gate: float = 0.3
    max_triplet_hypotheses: int = 1500
    max_pair_rotations: int = 40
    rotation_nms_deg: float = 2.0
    slide_range_m: float = 2.0
    slide_step_m: float = 0.1
    slide_keep: int = 6
    slide_grid_m: float = 0.25
    coarse_points: int = 120
    fine_stride: int = 10
    fine_candidates: int = 30
    depth_abs_m: float = 0.03
    depth_rel: float = 0.02
    violation_weight: float = 4.0
    refit: bool = True

    def __post_init__(self):
        for name in ("triplet_planes", "pair_planes", "max_triplet_hypotheses", "max_pair_rotations", "slide_keep",
                     "coarse_points", "fine_stride", "fine_candidates"):
            validate.integer(getattr(self, name), name, minimum=1)
        for name in ("angle_tol_deg", "offset_tol_m", "min_triplet_det", "slide_range_m", "slide_step_m",
                     "slide_grid_m", "depth_abs_m"):
            validate.finite_scalar(getattr(self, name), name, positive_only=True)
        for name in ("min_pair_angle_deg", "appearance_gate", "rotation_nms_deg", "depth_rel", "violation_weight"):
            validate.finite_scalar(getattr(self, name), name, nonneg=True)
        if not isinstance(self.refit, bool):
            raise ValueError(f"refit: expected a bool, got {self.refit!r}")


@dataclass(frozen=True, eq=False)
class InitialPose:
    """pose: the chosen ``cam2_from_cam1`` (the identity with status "no-hypotheses" when no two planes
    of the views can correspond); agreement: its ``depth_agreement`` score on ``points`` view-1 points; hypotheses: how many poses were verified; status: "ok" or "no-hypotheses"."""

    pose: Pose
    agreement: float
    points: int
    hypotheses: int
    status: str = "ok"


def _angles(n: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Pairwise angles (degrees) between the normals of each index tuple (T, k): (T, k (k - 1) / 2)."""
    cols = [np.degrees(np.arccos(np.clip(np.einsum("ti,ti->t", n[idx[:, a]], n[idx[:, b]]), -1, 1)))
            for a, b in itertools.combinations(range(idx.shape[1]), 2)]
    return np.stack(cols, axis=1)


def _tuples(count: int, k: int, ordered: bool) -> np.ndarray:
    make = itertools.permutations if ordered else itertools.combinations
    return np.array(list(make(range(count), k)), dtype=np.int64).reshape(-1, k)


def _agreeing(t1, t2, a1, a2, app, o: InitialPoseOptions):
    """Index pairs (I, J) of view-1 and view-2 tuples whose pairwise angles agree and colours are alike."""
    I, J = np.nonzero((np.abs(a1[:, None, :] - a2[None, :, :]) <= o.angle_tol_deg).all(axis=2))
    alike = (app[t1[I], t2[J]] > o.appearance_gate).all(axis=1)
    return I[alike], J[alike]


def _warp(R, t, n1, d1):
    nw = np.einsum("hij,mj->hmi", R, n1)
    return nw, d1[None] + np.einsum("hmi,hi->hm", nw, t)


def _agreement(R, t, n1, d1, n2, d2, w1, app, o: InitialPoseOptions, offsets: bool = True) -> np.ndarray:
    """Area-weighted count of view-1 planes that a view-2 plane matches under each pose (H,)."""
    nw, dw = _warp(R, t, n1, d1)
    ok = (np.einsum("hmi,ki->hmk", nw, n2) > np.cos(np.radians(o.angle_tol_deg))) & (app[None] > o.appearance_gate)
    if offsets:
        ok &= np.abs(dw[:, :, None] - d2[None, None]) < o.offset_tol_m
    return (w1[None] * ok.any(axis=2)).sum(axis=1)


def _triplet_hypotheses(n1, d1, n2, d2, w1, app, o: InitialPoseOptions):
    t1 = _tuples(min(o.triplet_planes, len(n1)), 3, False)
    t2 = _tuples(min(o.triplet_planes, len(n2)), 3, True)
    t1 = t1[np.abs(np.linalg.det(n1[t1])) > o.min_triplet_det] if len(t1) else t1
    t2 = t2[np.abs(np.linalg.det(n2[t2])) > o.min_triplet_det] if len(t2) else t2
    if not len(t1) or not len(t2):
        return _none()
    I, J = _agreeing(t1, t2, _angles(n1, t1), _angles(n2, t2), app, o)
    if not len(I):
        return _none()
    A, B = n1[t1[I]], n2[t2[J]]
    R = relpose_rotation_from_normals(A, B).R
    t = np.linalg.solve(np.einsum("hij,hkj->hki", R, A), (d2[t2[J]] - d1[t1[I]])[..., None])[..., 0]
    if len(R) > o.max_triplet_hypotheses:
        keep = np.argsort(-_agreement(R, t, n1, d1, n2, d2, w1, app, o), kind="stable")[: o.max_triplet_hypotheses]
        R, t = R[keep], t[keep]
    return R, t, np.zeros_like(t)


def _none():
    return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3))


def _distinct(R: np.ndarray, order: np.ndarray, min_deg: float, count: int) -> np.ndarray:
    """The first ``count`` rotations in ``order`` at least ``min_deg`` from every one kept before."""
    cos_min = np.cos(np.radians(min_deg))
    keep: list[int] = []
    for i in order:
        if keep and np.any((np.einsum("kij,ij->k", R[keep], R[i]) - 1) / 2 > cos_min):
            continue
        keep.append(int(i))
        if len(keep) == count:
            break
    return np.array(keep, dtype=np.int64)


def _pair_hypotheses(n1, d1, n2, d2, w1, app, o: InitialPoseOptions):
    p1 = _tuples(min(o.pair_planes, len(n1)), 2, False)
    p2 = _tuples(min(o.pair_planes, len(n2)), 2, True)
    if not len(p1) or not len(p2):
        return _none()
    a1, a2 = _angles(n1, p1), _angles(n2, p2)
    lo, hi = o.min_pair_angle_deg, 180.0 - o.min_pair_angle_deg
    p1, a1 = p1[(a1[:, 0] > lo) & (a1[:, 0] < hi)], a1[(a1[:, 0] > lo) & (a1[:, 0] < hi)]
    p2, a2 = p2[(a2[:, 0] > lo) & (a2[:, 0] < hi)], a2[(a2[:, 0] > lo) & (a2[:, 0] < hi)]
    if not len(p1) or not len(p2):
        return _none()
    I, J = _agreeing(p1, p2, a1, a2, app, o)
    if not len(I):
        return _none()
    A, B = n1[p1[I]], n2[p2[J]]
    R = relpose_rotation_from_normals(A, B).R
    nw = np.einsum("hij,hkj->hki", R, A)
    u = np.cross(nw[:, 0], nw[:, 1])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    system = np.concatenate([nw, u[:, None]], axis=1)
    rhs = np.concatenate([d2[p2[J]] - d1[p1[I]], np.zeros((len(I), 1))], axis=1)
    t0 = np.linalg.solve(system, rhs[..., None])[..., 0]
    score = _agreement(R, t0, n1, d1, n2, d2, w1, app, o, offsets=False)
    keep = _distinct(R, np.argsort(-score, kind="stable"), o.rotation_nms_deg, o.max_pair_rotations)
    R, t0, u = R[keep], t0[keep], u[keep]
    # Vote on the slide s along u: plane i matched to j under R gives (R n1_i) . (t0 + s u) = d2_j - d1_i.
    s = np.arange(-o.slide_range_m, o.slide_range_m + 1e-9, o.slide_step_m)
    nw, dw = _warp(R, t0, n1, d1)
    along = np.einsum("hmi,hi->hm", nw, u)
    normal_ok = (np.einsum("hmi,ki->hmk", nw, n2) > np.cos(np.radians(o.angle_tol_deg))) & (app[None] > o.appearance_gate)
    res = np.abs(dw[:, :, None, None] + along[:, :, None, None] * s - d2[None, None, :, None])
    votes = (w1[None, :, None] * (normal_ok[..., None] & (res < o.offset_tol_m)).any(axis=2)).sum(axis=1)
    grid = np.arange(-o.slide_range_m, o.slide_range_m + 1e-9, o.slide_grid_m)
    slides = []
    for v in votes:  # the best-voted slides (those with a vote), then the grid
        best = np.argsort(-v, kind="stable")[: o.slide_keep]
        slides.append(np.concatenate([s[best][v[best] > 0], grid]))
    count = np.array([len(x) for x in slides])
    along_u = np.concatenate(slides)
    R_out = np.repeat(R, count, axis=0)
    u_out = np.repeat(u, count, axis=0)
    return R_out, np.repeat(t0, count, axis=0) + along_u[:, None] * u_out, u_out


def _refit(R, t, n1, d1, n2, d2, w1, w2, app, gate: float, angle_deg: float, offset_m: float):
    """Each pose refitted by the weighted closed form on the planes it matches (mutual nearest within
    the tolerances), anchored at itself."""
    nw, dw = _warp(R, t, n1, d1)
    # 1 - cos grows as the squared angle: its ratio to the tolerance's stands in for angle / tolerance
    bend = 1.0 - nw @ n2.T
    bend_tol = 1.0 - np.cos(np.radians(angle_deg))
    off = np.abs(dw[:, :, None] - d2[None, None])
    cost = np.where((bend < bend_tol) & (off < offset_m) & (app[None] > gate),
                    np.sqrt(bend / bend_tol) + off / offset_m, np.inf)
    j = np.argmin(cost, axis=2)
    best = np.take_along_axis(cost, j[..., None], axis=2)[..., 0]
    mutual = np.take_along_axis(np.argmin(cost, axis=1), j, axis=1) == np.arange(len(n1))[None]
    valid = np.isfinite(best) & mutual
    weights = np.where(valid, np.sqrt(w1[None] * w2[j]), 0.0)
    n1b = np.broadcast_to(n1, nw.shape)
    fit = relpose_closed_form(n1b, np.broadcast_to(d1, dw.shape), n2[j], d2[j], weights=weights, valid=valid, R0=R, t0=t)
    return fit.R, fit.t


def _unique_poses(R: np.ndarray, t: np.ndarray, rot_deg: float, trans_m: float) -> np.ndarray:
    """Indices of the first pose in each cell of a (rotation vector, translation) grid of ``rot_deg``
    degrees and ``trans_m`` metres: near-duplicate hypotheses (many plane tuples give the same pose)
    are verified once."""
    from scipy.spatial.transform import Rotation

    key = np.concatenate([np.floor(np.degrees(Rotation.from_matrix(R).as_rotvec()) / rot_deg),
                          np.floor(t / trans_m)], axis=1).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def _weights(planes: PlaneSet) -> np.ndarray:
    return planes.masks.sum(axis=(1, 2)).astype(np.float64) if planes.masks is not None else np.ones(len(planes))


def initial_pose(planes1: PlaneSet, planes2: PlaneSet, depth1: np.ndarray, depth2: np.ndarray, K,
                 options: InitialPoseOptions = InitialPoseOptions()) -> InitialPose:
    """The initial ``cam2_from_cam1`` of an RGB-D pair from its planes and depth images (module docstring).

    planes1, planes2: unbatched ``PlaneSet``s fitted to the depth (``extract_planes``), largest first;
    their masks weigh the planes by area and their embeddings (colour histograms) gate the
    correspondences when both have them; depth1, depth2: (H, W) metres, 0 = none; K: (3, 3).
    """
    K = validate.intrinsics(K)
    if not isinstance(options, InitialPoseOptions):
        raise ValueError(f"options: expected InitialPoseOptions, got {type(options).__name__}")
    for name, ps in (("planes1", planes1), ("planes2", planes2)):
        if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
            raise ValueError(f"{name}: expected an unbatched PlaneSet")
    depth1 = validate.as_float(depth1, "depth1")
    depth2 = validate.as_float(depth2, "depth2")
    o = options
    n1, d1, n2, d2 = planes1.normals, planes1.offsets, planes2.normals, planes2.offsets
    w1, w2 = _weights(planes1), _weights(planes2)
    if planes1.embeddings is not None and planes2.embeddings is not None:
        app = appearance_affinity(planes1.embeddings, planes2.embeddings)
    else:
        app = np.ones((len(n1), len(n2)))
    sw1 = np.sqrt(w1)
    parts = [_triplet_hypotheses(n1, d1, n2, d2, sw1, app, o), _pair_hypotheses(n1, d1, n2, d2, sw1, app, o)]
    R, t, u = (np.concatenate([p[k] for p in parts]) for k in range(3))
    fine, valid = lift_depth(depth1, K, o.fine_stride)
    fine = fine[valid]
    if not len(R) or not len(fine):
        return InitialPose(Pose.identity(), 0.0, len(fine), 0, "no-hypotheses")
    keep = _unique_poses(R, t, 1.0, 0.02)
    R, t, u = R[keep], t[keep], u[keep]
    if o.refit:
        Rr, tr = _refit(R, t, n1, d1, n2, d2, w1, w2, app, o.appearance_gate, 10.0, 0.15)
        R, t, u = np.concatenate([R, Rr]), np.concatenate([t, tr]), np.concatenate([u, u])
        keep = _unique_poses(R, t, 1.0, 0.02)
        R, t, u = R[keep], t[keep], u[keep]
    coarse = fine[np.linspace(0, len(fine) - 1, min(o.coarse_points, len(fine))).astype(np.int64)]
    score = depth_agreement(R, t, coarse, depth2, K, o.depth_abs_m, o.depth_rel, o.violation_weight)
    top = np.argsort(-score, kind="stable")[: o.fine_candidates]
    Rf, tf, uf = R[top], t[top], u[top]
    # Two-plane hypotheses come on a slide grid: each is moved along its line to the best of a finer grid.
    steps = np.arange(-o.slide_grid_m / 2, o.slide_grid_m / 2 + 1e-9, o.slide_step_m / 4)
    moved = tf[:, None] + steps[None, :, None] * uf[:, None]
    sc = depth_agreement(np.repeat(Rf, len(steps), axis=0), moved.reshape(-1, 3), coarse, depth2, K, o.depth_abs_m,
                         o.depth_rel, o.violation_weight).reshape(len(tf), len(steps))
    tf = moved[np.arange(len(tf)), np.argmax(sc, axis=1)]
    if o.refit:
        Rr, tr = _refit(Rf, tf, n1, d1, n2, d2, w1, w2, app, o.appearance_gate, 5.0, 0.08)
        Rf, tf = np.concatenate([Rf, Rr]), np.concatenate([tf, tr])
    score = depth_agreement(Rf, tf, fine, depth2, K, o.depth_abs_m, o.depth_rel, o.violation_weight)
    b = int(np.argmax(score))
    return InitialPose(Pose(Rf[b], tf[b]), float(score[b]), len(fine), len(R))
