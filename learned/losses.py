"""The NOPE-SAC training losses of the pose head and the matcher, as the official code computes them.

research/nopesac_official.md section 4 (paper Eqs. (cam-loss), (rec), (score-loss), (ot-loss) and
L_cam^ref = L_cam^soft + L_cam^avg + 0.01 L_score):

* ``pose_loss``: the base camera loss, L_t = mean_b |t - t_hat| and L_q = mean_b |q/|q| - q_hat/|q_hat||
  (plain L2 norms, not squared; section 4.1). L_cam^init is this loss on an initial pose;
* ``reconstruction_loss``: L_rec, the AIM auto-encoding of given poses (detached, w >= 0), used on
  the initial poses and on ``random_poses`` (rotation vectors and translations from U(-2.5, 2.5));
* ``refinement_loss``: one refinement run (section 4.2): W (L_t + L_q) of the Soft and of the
  Avg pose, 0.01 W |1 - s_r[k*]|, 0.02 W |1 - s_t[k*]| and 0.1 W times the one-plane
  self-consistency cost (the paper's 0.01 (|1 - w_i^r| + 2 |1 - w_j^t| + 10/M sum c_m^t(m)));
* ``matching_loss``: 2 * mean of -min(log P, 0) over the ground-truth entries of the Sinkhorn
  assignment, dustbins included (section 5.5).

Convention: poses (t, q) of camera 1 in camera 2's Habitat frame, q = (w, x, y, z); every loss is a
scalar tensor; every function returns a dict name -> weighted term so that the caller sums them and
logs each one.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from .pose_head import PoseHead, PoseHeadOutput

__all__ = [
    "MATCHING_WEIGHT",
    "RANDOM_POSE_RANGE",
    "SCORE_ROT_WEIGHT",
    "SCORE_TRANS_WEIGHT",
    "SELF_CONSISTENCY_WEIGHT",
    "matching_loss",
    "pose_loss",
    "random_poses",
    "reconstruction_loss",
    "refinement_loss",
    "total",
]

#: each rotation-vector component (rad) and translation component (m) of the AIM's random poses
RANDOM_POSE_RANGE = 2.5
#: official weights of the scoring and self-consistency terms, relative to the run's weight W
SCORE_ROT_WEIGHT = 0.01
SCORE_TRANS_WEIGHT = 0.02
SELF_CONSISTENCY_WEIGHT = 0.1
#: the matching loss is 2 * the mean over ground-truth entries
MATCHING_WEIGHT = 2.0


def _mean_norm(x: torch.Tensor) -> torch.Tensor:
    """mean over rows of the L2 norm of (B, k) rows; a zero row has gradient 0 (torch's subgradient)."""
    return torch.linalg.vector_norm(x, dim=-1).mean()


def _check_pose_pair(q_pred, t_pred, q_gt, t_gt) -> None:
    for name, x, k in (("q_pred", q_pred, 4), ("t_pred", t_pred, 3), ("q_gt", q_gt, 4), ("t_gt", t_gt, 3)):
        if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[1] != k:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"{name}: expected a tensor of shape (B, {k}), got {shape}")
    sizes = {int(q_pred.shape[0]), int(t_pred.shape[0]), int(q_gt.shape[0]), int(t_gt.shape[0])}
    if len(sizes) != 1 or 0 in sizes:
        raise ValueError(f"q_pred, t_pred, q_gt, t_gt: expected the same non-zero batch size, got "
                         f"{q_pred.shape[0]}, {t_pred.shape[0]}, {q_gt.shape[0]}, {t_gt.shape[0]}")
    if bool((torch.linalg.vector_norm(q_gt, dim=-1) < 1e-12).any()) or bool((torch.linalg.vector_norm(q_pred, dim=-1) < 1e-12).any()):
        raise ValueError("q_pred, q_gt: zero quaternion (no rotation)")


def pose_loss(q_pred: torch.Tensor, t_pred: torch.Tensor, q_gt: torch.Tensor, t_gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_t, L_q): the official ``CameraPoseLoss`` (section 4.1).

    q_pred (B, 4), t_pred (B, 3): predictions; q_gt (B, 4) with w >= 0, t_gt (B, 3): ground truth
    (metres). L_t = mean_b |t_gt - t_pred| (m), L_q = mean_b |q_gt/|q_gt| - q_pred/|q_pred||. The sign of
    q_pred is not canonicalised (the official loss compares as given), so a prediction -q_gt costs 2.
    """
    _check_pose_pair(q_pred, t_pred, q_gt, t_gt)
    q_gt = q_gt / torch.linalg.vector_norm(q_gt, dim=-1, keepdim=True)
    q_pred = q_pred / torch.linalg.vector_norm(q_pred, dim=-1, keepdim=True)
    return _mean_norm(t_gt - t_pred), _mean_norm(q_gt - q_pred)


def random_poses(n: int, rng: np.random.Generator, *, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """(q (n, 4), t (n, 3)): the AIM's random training poses (section 4.3).

    Each rotation-vector component is U(-2.5, 2.5) rad (the angle can exceed pi), converted to a unit
    quaternion (w, x, y, z) with w >= 0; each translation component is U(-2.5, 2.5) m. ``rng`` is
    the only source of randomness.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
    rotvec = rng.uniform(-RANDOM_POSE_RANGE, RANDOM_POSE_RANGE, size=(n, 3))
    t = rng.uniform(-RANDOM_POSE_RANGE, RANDOM_POSE_RANGE, size=(n, 3))
    q = Rotation.from_rotvec(rotvec).as_quat(scalar_first=True)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = q * np.where(q[:, :1] >= 0, 1.0, -1.0)
    return torch.as_tensor(q, dtype=dtype), torch.as_tensor(t, dtype=dtype)


def reconstruction_loss(head: PoseHead, q: torch.Tensor, t: torch.Tensor, prefix: str) -> dict:
    """L_rec of the AIM on poses q (B, 4) unit, t (B, 3) (detached; the target is q flipped to w >= 0).

    Returns {prefix + "_trans": mean |t - t0|, prefix + "_rot": mean |q_used - q0|} (weight 1 each;
    the official ``loss_*_initCamRec`` / ``loss_*_randCamRecLBS_N1``).
    """
    if not isinstance(head, PoseHead):
        raise ValueError(f"head: expected a PoseHead, got {type(head).__name__}")
    if not head.uses_aim:
        raise ValueError("head: built with aim=False, so it has no AIM to reconstruct poses with")
    aim = head.aim(q.detach(), t.detach())
    l_t, l_q = pose_loss(aim.q, aim.t, aim.q_used, t.detach().to(aim.t.dtype))
    return {f"{prefix}_trans": l_t, f"{prefix}_rot": l_q}


def refinement_loss(out: PoseHeadOutput, q_gt: torch.Tensor, t_gt: torch.Tensor, weight: float, prefix: str) -> dict:
    """The weighted loss terms of one refinement run (section 4.2), from a training-mode ``PoseHeadOutput``.

    out: the head's output on B pairs with at least one correspondence each; q_gt (B, 4) with w >= 0,
    t_gt (B, 3): ground truth; weight: the run's W (W_ref for ground-truth planes, W_pp for detected
    ones). Returns {prefix + key: term} for keys ``soft_trans``, ``soft_rot``, ``avg_trans``,
    ``avg_rot`` (W each), ``score_rot`` (0.01 W mean_b |1 - s_r[k*]|, k* the hypothesis of 0..m closest
    to q_gt, chosen without gradient), ``score_trans`` (0.02 W, the same with t_gt) and
    ``self_consistency`` (0.1 W mean_b (1/m) sum_j C_t[j + 1, j]).
    """
    if not isinstance(out, PoseHeadOutput):
        raise ValueError(f"out: expected a PoseHeadOutput, got {type(out).__name__}")
    if not (isinstance(weight, (int, float)) and np.isfinite(weight) and weight >= 0):
        raise ValueError(f"weight: expected a finite non-negative number, got {weight!r}")
    m = out.num_matches
    if bool((m < 1).any()):
        raise ValueError("out: every pair needs at least one correspondence (the self-consistency term divides by m)")
    terms = {}
    for name in ("soft", "avg"):
        q, t = out.poses[name]
        l_t, l_q = pose_loss(q, t, q_gt, t_gt)
        terms[f"{prefix}{name}_trans"] = weight * l_t
        terms[f"{prefix}{name}_rot"] = weight * l_q
    B = m.shape[0]
    batch = torch.arange(B, device=m.device)
    with torch.no_grad():
        q_unit = q_gt / torch.linalg.vector_norm(q_gt, dim=-1, keepdim=True)
        inf = torch.tensor(float("inf"), dtype=out.hyp_q.dtype, device=m.device)
        d_rot = torch.where(out.hyp_valid, torch.linalg.vector_norm(q_unit[:, None] - out.hyp_q, dim=-1), inf)
        d_trans = torch.where(out.hyp_valid, torch.linalg.vector_norm(t_gt[:, None] - out.hyp_t, dim=-1), inf)
        k_rot, k_trans = d_rot.argmin(-1), d_trans.argmin(-1)
    terms[f"{prefix}score_rot"] = SCORE_ROT_WEIGHT * weight * (1.0 - out.score_rot[batch, k_rot]).abs().mean()
    terms[f"{prefix}score_trans"] = SCORE_TRANS_WEIGHT * weight * (1.0 - out.score_trans[batch, k_trans]).abs().mean()
    M = out.cost_trans.shape[-1]
    j = torch.arange(M, device=m.device)
    diagonal = out.cost_trans[:, j + 1, j] * (j < m[:, None])  # hypothesis j + 1 was built from plane j
    terms[f"{prefix}self_consistency"] = SELF_CONSISTENCY_WEIGHT * weight * (diagonal.sum(-1) / m.to(diagonal.dtype)).mean()
    return terms


def matching_loss(log_assignment: torch.Tensor, matches: torch.Tensor, valid1: torch.Tensor, valid2: torch.Tensor) -> dict:
    """The matcher's loss (paper Eq. (ot-loss) as the official code averages it, section 5.5).

    log_assignment (B, K1 + 1, K2 + 1): Sinkhorn's log P with the dustbins last; matches (B, K1, K2)
    bool: the true correspondences among the valid planes (at most one per row and column); valid1
    (B, K1), valid2 (B, K2) bool. The ground-truth entries are the matches, the dustbin column for
    every valid view-1 plane without a match and the dustbin row for every such view-2 plane (corner
    excluded). Returns {"matching": 2 * mean of -min(log P, 0) over those entries}.
    """
    B, K1, K2 = matches.shape
    if matches.dtype != torch.bool or tuple(log_assignment.shape) != (B, K1 + 1, K2 + 1):
        raise ValueError(f"matches, log_assignment: expected a bool (B, K1, K2) and (B, K1 + 1, K2 + 1), got "
                         f"{matches.dtype} {tuple(matches.shape)} and {tuple(log_assignment.shape)}")
    if tuple(valid1.shape) != (B, K1) or tuple(valid2.shape) != (B, K2):
        raise ValueError(f"valid1, valid2: expected shapes {(B, K1)} and {(B, K2)}, got {tuple(valid1.shape)} and {tuple(valid2.shape)}")
    if bool((matches & ~(valid1[:, :, None] & valid2[:, None, :])).any()):
        raise ValueError("matches: a match involves a padded plane")
    if bool((matches.sum(2) > 1).any()) or bool((matches.sum(1) > 1).any()):
        raise ValueError("matches: a plane has more than one match")
    gt = torch.zeros(B, K1 + 1, K2 + 1, dtype=torch.bool, device=matches.device)
    gt[:, :K1, :K2] = matches
    gt[:, :K1, K2] = valid1 & ~matches.any(2)
    gt[:, K1, :K2] = valid2 & ~matches.any(1)
    if not bool(gt.any()):
        raise ValueError("matches, valid1, valid2: no ground-truth entry (no valid plane)")
    nll = -log_assignment[gt].clamp(max=0.0)
    return {"matching": MATCHING_WEIGHT * nll.mean()}


def total(terms: dict) -> torch.Tensor:
    """The sum of the (already weighted) loss terms."""
    if not terms:
        raise ValueError("terms: empty")
    return torch.stack([v for v in terms.values()]).sum()
