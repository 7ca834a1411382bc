"""Small seeded ground-truth makers for the observation-model tests (no rendering).

``gt_pair``: random planes in camera 1 transferred exactly into camera 2 by a random pose, each plane
visible in each view with some probability, with instance ids, appearance groups, GT
correspondences and optional rectangle masks. ``template_gt_poses``: GT poses drawn around the
k-means templates (centre chosen by cluster size, jittered by the cluster's k-means spread).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from planegeom import PlaneSet, Pose
from planegeom.templates import load_templates


@dataclass(frozen=True)
class GTPair:
    planes1: PlaneSet
    planes2: PlaneSet
    instance1: np.ndarray
    instance2: np.ndarray
    group1: np.ndarray
    group2: np.ndarray
    correspondences: np.ndarray  # (C, 2) indices into planes1, planes2
    pose: Pose


def _units(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _masks(rng, n, shape):
    H, W = shape
    m = np.zeros((n, H, W), bool)
    for k in range(n):
        y, x = rng.integers(0, H - 4), rng.integers(0, W - 4)
        m[k, y : y + rng.integers(3, H // 2), x : x + rng.integers(3, W // 2)] = True
    return m


def gt_pair(rng, *, num_planes: int = 12, visible: float = 0.75, mask_shape=None, group_size: int = 3,
            manhattan: bool = False) -> GTPair:
    """One random GT view pair; instance ids are 100 + world index, groups 7 + index // group_size.

    manhattan: normals from the six axis directions of a random room frame (indoor-like: many
    parallel planes, told apart by their offsets) instead of uniform directions.
    """
    R = Rotation.from_rotvec(_units(rng, 1)[0] * np.radians(rng.uniform(0, 60))).as_matrix()
    t = rng.normal(0.0, 1.0, 3)
    if manhattan:
        room = Rotation.random(random_state=rng).as_matrix()
        axes = np.concatenate([room.T, -room.T])
        n1 = axes[rng.integers(0, 6, num_planes)]
    else:
        n1 = _units(rng, num_planes)
    d1 = rng.uniform(1.0, 5.0, num_planes)
    n2 = n1 @ R.T  # planegeom.warp_planes without its input checks (the inputs are made here)
    d2 = d1 + n2 @ t
    in1 = rng.random(num_planes) < visible
    in2 = (rng.random(num_planes) < visible) & (d2 > 0.3)
    idx1, idx2 = np.flatnonzero(in1), np.flatnonzero(in2)
    instance = 100 + np.arange(num_planes)
    group = 7 + np.arange(num_planes) // group_size
    pos2 = {w: k for k, w in enumerate(idx2)}
    corr = np.array([(k, pos2[w]) for k, w in enumerate(idx1) if w in pos2], dtype=np.int64).reshape(-1, 2)
    m1 = None if mask_shape is None else _masks(rng, idx1.size, mask_shape)
    m2 = None if mask_shape is None else _masks(rng, idx2.size, mask_shape)
    return GTPair(PlaneSet(n1[idx1], d1[idx1], m1), PlaneSet(n2[idx2], d2[idx2], m2), instance[idx1],
                  instance[idx2], group[idx1], group[idx2], corr, Pose(R, t))


def template_gt_poses(rng, name: str, n: int) -> Pose:
    """n GT poses around the templates of ``name``: MP3D yaw jitter about the templates' common axis and
    horizontal translation jitter, ScanNet isotropic, with the clusters' mean squared spread."""
    T = load_templates(name)
    ri = rng.choice(32, n, p=T.rotation_probs)
    ti = rng.choice(32, n, p=T.translation_probs)
    centres = T.pose(ri, ti)
    N = T.n_training_samples
    if T.spherical_rotations:  # inertia = sum of 1 - q.c ~ delta^2 / 8, delta the rotation angle
        rms_angle = np.sqrt(8 * T.rotation_inertia / N)
    else:  # inertia = sum of |q - c|^2 ~ delta^2 / 4
        rms_angle = np.sqrt(4 * T.rotation_inertia / N)
    rms_trans = np.sqrt(T.translation_inertia / N)
    if name == "mp3d":
        rv = Rotation.from_matrix(T.pose(np.arange(32), np.zeros(32, int)).R).as_rotvec()
        up = rv[np.argmax(np.linalg.norm(rv, axis=1))]
        up /= np.linalg.norm(up)
        jitter = Rotation.from_rotvec(up * rng.normal(0, rms_angle, (n, 1))).as_matrix()
        dt = rng.normal(0, rms_trans / np.sqrt(2), (n, 3))
        dt -= (dt @ up)[:, None] * up
    else:
        jitter = Rotation.from_rotvec(rng.normal(0, rms_angle / np.sqrt(3), (n, 3))).as_matrix()
        dt = rng.normal(0, rms_trans / np.sqrt(3), (n, 3))
    return Pose(jitter @ centres.R, centres.t + dt)
