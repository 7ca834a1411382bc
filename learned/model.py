"""The NOPE-SAC two-view model without its image parts: AIM -> plane matcher -> one-plane refinement -> post-filter.

The official ``PlaneCameraHead.inference_Joint`` wiring (research/nopesac_official.md sections 2.2
and 2.9) with the initial pose given instead of the image-based RIM: the matcher's geometric term
uses the AIM reconstruction, the matched pairs enter the refinement in ``torch.nonzero`` order
(sorted by view-1 index), and the final pose of each fusion filters the assignment (normals within
45 degrees, offsets within 1 m) without being recomputed.

Convention: as ``learned.pose_head`` (Habitat poses, OpenCV n*d planes).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from . import _checks
from .geometry import post_filter
from .matcher import MatcherOutput, PlaneMatcher
from .pose_head import PoseHead, PoseHeadOutput

__all__ = ["NopeSAC", "NopeSACOutput", "matched_pairs"]


@dataclass(frozen=True, eq=False)
class NopeSACOutput:
    """Result for B view pairs with K1 and K2 (padded) planes.

    matching: the ``MatcherOutput``; pairs (B, M, 2) long: the matched (i, j), sorted by i, padded
    with -1 (M = the largest number of matches); head: the ``PoseHeadOutput`` on those pairs;
    assignment_post: fusion name -> (B, K1, K2) bool, the assignment after the post-filter with that
    fusion's final pose; keep: fusion name -> (B, M) bool, the same per matched pair.
    """

    matching: MatcherOutput
    pairs: torch.Tensor
    head: PoseHeadOutput
    assignment_post: dict
    keep: dict


def matched_pairs(assignment: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(pairs (B, M, 2) long padded with -1, counts (B,)) of a bool assignment (B, K1, K2), row-major order."""
    b, i, j = torch.nonzero(assignment, as_tuple=True)
    B = assignment.shape[0]
    counts = torch.bincount(b, minlength=B)
    M = int(counts.max()) if B else 0
    valid = torch.arange(M, device=assignment.device) < counts[:, None]
    pairs = torch.full((B, M, 2), -1, dtype=torch.long, device=assignment.device)
    pairs[valid] = torch.stack([i, j], dim=-1)
    return pairs, counts


class NopeSAC(nn.Module):
    """``pose_head`` (a ``PoseHead``) and ``matcher`` (a ``PlaneMatcher``) run as the official inference does."""

    def __init__(self, pose_head: PoseHead | None = None, matcher: PlaneMatcher | None = None):
        super().__init__()
        self.pose_head = PoseHead() if pose_head is None else pose_head
        self.matcher = PlaneMatcher() if matcher is None else matcher

    def forward(self, q_init, t_init, p1, p2, app1, app2, valid1=None, valid2=None) -> NopeSACOutput:
        """Match and refine B view pairs.

        q_init (B, 4) unit, t_init (B, 3): initial poses (Habitat, camera 1 in camera 2); p1 (B, K1, 3),
        p2 (B, K2, 3): all planes n*d of each view (OpenCV, metres); app1 (B, K1, 256), app2
        (B, K2, 256): their appearance embeddings; valid1, valid2: optional bool masks of real planes.
        """
        aim = self.pose_head.aim(q_init, t_init)
        match = self.matcher(app1, app2, p1, p2, aim.q, aim.t, valid1, valid2)
        dtype, device = aim.q.dtype, aim.q.device
        p1 = _checks.tensor(p1, "p1", trailing=(3,), ndim=3, dtype=dtype, device=device)
        p2 = _checks.tensor(p2, "p2", trailing=(3,), ndim=3, dtype=dtype, device=device)
        pairs, counts = matched_pairs(match.assignment)
        valid = pairs[..., 0] >= 0
        batch = torch.arange(pairs.shape[0], device=device)[:, None]
        i, j = pairs[..., 0].clamp(min=0), pairs[..., 1].clamp(min=0)
        if pairs.shape[1]:
            pp1, pp2 = p1[batch, i], p2[batch, j]
        else:
            pp1 = pp2 = p1.new_zeros(pairs.shape[0], 0, 3)
        head = self.pose_head.refine(aim, pp1, pp2, counts)
        keep, post = {}, {}
        for name, (q, t) in head.poses.items():
            k = post_filter(pp1, pp2, q[:, None], t[:, None]) & valid
            keep[name] = k
            a = torch.zeros_like(match.assignment)
            a[batch.expand_as(i)[k], i[k], j[k]] = True
            post[name] = a
        return NopeSACOutput(match, pairs, head, post, keep)
