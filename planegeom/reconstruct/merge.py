"""The SparsePlanes merge of two views' planes into one scene, and NOPE-SAC's pose check of matches.

Convention: planes ``n . X = d`` in OpenCV camera frames, metres; the pose is ``cam2_from_cam1``.
References: research/baselines.md section 2.3 item 1 (``sparsePlane/tools/eval.py``,
``evaluate_ap_by_idx``); research/nopesac_official.md sections 2.9 and 6.2 item 1.
"""

from __future__ import annotations

import numpy as np

from .. import validate
from ..pose import Pose

__all__ = ["merged_layout", "merge_plane_pairs", "pose_consistent_matches", "index_pairs"]


def index_pairs(matches, num_planes1: int, num_planes2: int, name: str = "matches", *, sort: bool = True) -> np.ndarray:
    """Validated correspondences (K, 2) int64 (view-1 plane, view-2 plane), each pair at most once;
    ``sort``: in row-major order (the order of ``np.argwhere`` on the official assignment matrix)."""
    m = np.asarray(matches)
    if m.size == 0:
        return np.zeros((0, 2), np.int64)
    if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2:
        raise ValueError(f"{name}: expected integer index pairs (K, 2), got {m.dtype} {m.shape}")
    m = m.astype(np.int64)
    for col, n in ((0, num_planes1), (1, num_planes2)):
        if m[:, col].min() < 0 or m[:, col].max() >= n:
            raise ValueError(f"{name}: column {col} indexes {n} view-{col + 1} planes out of range "
                             f"(values {m[:, col].min()} to {m[:, col].max()})")
    ordered = m[np.lexsort((m[:, 1], m[:, 0]))]
    if np.any(np.all(ordered[1:] == ordered[:-1], axis=1)):
        raise ValueError(f"{name}: contains a repeated pair")
    return ordered if sort else m


def merged_layout(num_planes1: int, num_planes2: int, matches) -> np.ndarray:
    """The entries of the merged scene, as sources (P, 2) int64: view-1 and view-2 plane index (-1 for none).

    Order (the official one): view-1 planes in no match (index order), then view-2 planes in no match,
    then one entry per match in row-major order. A plane in several matches is merged in each of them
    (as the official code does with a non one-to-one assignment).
    """
    n1 = validate.integer(num_planes1, "num_planes1")
    n2 = validate.integer(num_planes2, "num_planes2")
    m = index_pairs(matches, n1, n2)
    lone1 = np.setdiff1d(np.arange(n1), m[:, 0])
    lone2 = np.setdiff1d(np.arange(n2), m[:, 1])
    return np.concatenate([np.stack([lone1, np.full(lone1.size, -1)], 1),
                           np.stack([np.full(lone2.size, -1), lone2], 1), m]).astype(np.int64).reshape(-1, 2)


def merge_plane_pairs(normals_a, offsets_a, normals_b, offsets_b) -> tuple[np.ndarray, np.ndarray]:
    """Merge plane pairs expressed in one frame: normals (K, 3) unit, offsets (K,) metres each.

    The normal is the principal eigenvector of ``N^T N`` with ``N = [n_a; n_b]`` (2 x 3), its sign
    chosen so that ``n . n_a + n . n_b >= 0`` (kept as the eigensolver returns it at exactly 0); the
    offset is the mean ``(d_a + d_b) / 2``. Returns (normals (K, 3), offsets (K,)).
    """
    na = validate.unit_vectors(normals_a, "normals_a").reshape(-1, 3)
    nb = validate.unit_vectors(normals_b, "normals_b").reshape(-1, 3)
    da = validate.as_float(offsets_a, "offsets_a").reshape(-1)
    db = validate.as_float(offsets_b, "offsets_b").reshape(-1)
    for name, a in (("normals_b", nb), ("offsets_a", da), ("offsets_b", db)):
        validate.same_count("normals_a", na, 0, name, a, 0)
    gram = na[:, :, None] * na[:, None, :] + nb[:, :, None] * nb[:, None, :]
    _, vectors = np.linalg.eigh(gram)
    n = vectors[:, :, -1]                      # eigenvalues ascend: the last is the largest
    flip = (np.einsum("ki,ki->k", n, na) + np.einsum("ki,ki->k", n, nb)) < 0
    n = np.where(flip[:, None], -n, n)
    return n / np.linalg.norm(n, axis=1, keepdims=True), (da + db) / 2


def pose_consistent_matches(planes1, planes2, matches, pose: Pose, *, max_angle_deg: float = 45.0,
                            max_offset_m: float = 1.0) -> np.ndarray:
    """Which matches (K,) bool agree with a pose: NOPE-SAC's filter of its assignment before merging.

    planes1, planes2: ``PlaneSet``s of each view; matches (K, 2); pose: ``cam2_from_cam1``. A match
    (i, j) is kept when the rotated normal ``R n1_i`` and ``n2_j`` (signed) make an angle below
    max_angle_deg and the offset gap is below max_offset_m: with ``d' = d1_i + (R n1_i) . t``, the gap
    is ``| |d'| - d2_j |`` when ``sign(d') (R n1_i) . n2_j >= 0``, else ``|d'| + d2_j``, clamped to
    [1e-4, 10] m. Defaults 45° and 1 m are the official constants (research/nopesac_official.md 2.9).
    """
    from ..planes import PlaneSet

    for name, ps in (("planes1", planes1), ("planes2", planes2)):
        if not isinstance(ps, PlaneSet) or ps.normals.ndim != 2:
            raise ValueError(f"{name}: expected an unbatched PlaneSet, got {type(ps).__name__}")
    if not isinstance(pose, Pose) or pose.shape != ():
        raise ValueError("pose: expected an unbatched Pose")
    max_angle = validate.finite_scalar(max_angle_deg, "max_angle_deg", positive_only=True)
    max_gap = validate.finite_scalar(max_offset_m, "max_offset_m", positive_only=True)
    m = index_pairs(matches, len(planes1), len(planes2), sort=False)
    n1 = planes1.normals[m[:, 0]] @ pose.R.T
    d1 = planes1.offsets[m[:, 0]] + n1 @ pose.t
    n2, d2 = planes2.normals[m[:, 1]], planes2.offsets[m[:, 1]]
    cos = np.einsum("ki,ki->k", n1, n2)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    same_side = np.sign(d1) * cos >= 0
    gap = np.clip(np.where(same_side, np.abs(np.abs(d1) - d2), np.abs(d1) + d2), 1e-4, 10.0)
    return (angle < max_angle) & (gap < max_gap)
