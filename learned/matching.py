"""The learned plane matcher on ``PairProblem``s: which detected planes of two views correspond.

The official inference wiring (``learned.NopeSAC``): AIM embeds the start pose, the matcher scores every
plane pair from its appearance embedding and the planes warped by the AIM pose, and the mutual maxima of
its Sinkhorn assignment above the threshold are the matches, in row-major order. The start pose is the
problem's initial pose, or (``from_template``) the top-1 template of its pose classifier, as NOPE-SAC-Cls.

Convention: problems in OpenCV frames (``cam2_from_cam1``); the model works in the official Habitat axes
with n*d planes, converted through ``planegeom.adapters``.
"""

from __future__ import annotations

import numpy as np
import torch

from planegeom.adapters import planes_to_nd, pose_to_official
from planegeom.pose import Pose
from planegeom.problem import PairProblem
from planegeom.templates import top1_poses

from .checkpoint import SHIPPED_WEIGHTS, load_weights

__all__ = ["match_problems"]


def _start_poses(problems, from_template: bool) -> Pose:
    if not from_template:
        return Pose.trusted(np.stack([p.initial.R for p in problems]), np.stack([p.initial.t for p in problems]))
    return top1_poses(problems)


def match_problems(problems, *, from_template: bool = False, weights=None, batch_size: int = 64) -> list[np.ndarray]:
    """The learned matcher's matches (K, 2) int64 of each problem (its planes need embeddings), with the
    weights file ``weights`` or the shipped weights of each problem's family."""
    problems = list(problems)
    for i, p in enumerate(problems):
        if not isinstance(p, PairProblem):
            raise ValueError(f"problems: item {i} is a {type(p).__name__}, not a PairProblem")
        if p.planes1.embeddings is None or p.planes2.embeddings is None:
            raise ValueError(f"problems: item {i} has no appearance embeddings; the learned matcher needs them")
    out: list[np.ndarray | None] = [None] * len(problems)
    for family in sorted({p.template_set for p in problems}):
        index = [i for i, p in enumerate(problems) if p.template_set == family]
        path = weights
        if path is None:
            path = SHIPPED_WEIGHTS.get(family)
            if path is None or not path.is_file():
                raise ValueError(f"weights: no trained weights are shipped for {family!r} problems; pass weights=<path>")
        model = load_weights(path)
        for start in range(0, len(index), batch_size):
            chunk = index[start:start + batch_size]
            for i, m in zip(chunk, _match_chunk(model, [problems[i] for i in chunk], from_template)):
                out[i] = m
    return out


def _match_chunk(model, problems, from_template: bool) -> list[np.ndarray]:
    B = len(problems)
    K1, K2 = max(len(p.planes1) for p in problems), max(len(p.planes2) for p in problems)
    E = problems[0].planes1.embeddings.shape[1]
    p1, p2 = np.tile([0.0, 0.0, 1.0], (B, max(K1, 1), 1)), np.tile([0.0, 0.0, 1.0], (B, max(K2, 1), 1))
    a1, a2 = np.zeros((B, max(K1, 1), E)), np.zeros((B, max(K2, 1), E))
    v1, v2 = np.zeros(p1.shape[:2], bool), np.zeros(p2.shape[:2], bool)
    for b, p in enumerate(problems):
        n1, n2 = len(p.planes1), len(p.planes2)
        p1[b, :n1], p2[b, :n2] = planes_to_nd(p.planes1.normals, p.planes1.offsets), planes_to_nd(p.planes2.normals, p.planes2.offsets)
        a1[b, :n1], a2[b, :n2] = p.planes1.embeddings, p.planes2.embeddings
        v1[b, :n1], v2[b, :n2] = True, True
    t_h, q_h = pose_to_official(_start_poses(problems, from_template))
    f = lambda x: torch.as_tensor(x, dtype=torch.float32)
    with torch.no_grad():
        aim = model.pose_head.aim(f(q_h), f(t_h))
        res = model.matcher(f(a1), f(a2), f(p1), f(p2), aim.q, aim.t, torch.as_tensor(v1), torch.as_tensor(v2))
    assignment = res.assignment.cpu().numpy()
    return [np.argwhere(assignment[b, :len(p.planes1), :len(p.planes2)]).astype(np.int64).reshape(-1, 2)
            for b, p in enumerate(problems)]
