"""The NOPE-SAC plane matcher: attentional GNN descriptors, S = S_e + S_g, Sinkhorn with a learnable dustbin.

Paper Sec. 3.2 and Eq. (4); the layer-by-layer behaviour is the official ``MatchingHead``
(research/nopesac_official.md section 5):

* descriptors: a 1x1 projection of each plane's 256-d appearance embedding, 9 x (self, cross)
  attention layers (view 2 attends to the already updated view 1), another 1x1 projection;
* S_e = <desc1_i, desc2_j> / 16; S_g = -angle_deg / 8 - offset_diff / 4 under the given pose, without
  gradient (``learned.geometry.normal_angle_and_offset``, offsets clamped to [1e-10, 5] m);
* log-domain Sinkhorn, 200 iterations, with one learnable dustbin score filling the extra row and
  column (corner included), marginals from the valid plane counts;
* a pair is matched when it is the maximum of its row and of its column of the inner block and its
  probability exceeds 0.2.

Batching: views are padded to the largest plane count with validity masks; padding gets no
attention weight and no transport mass, so every pair's result equals its unpadded computation.
The numpy core's counterparts are ``planegeom.geometric_affinity``, ``planegeom.sinkhorn`` and
``planegeom.mutual_matches``.

Convention: planes n*d in each view's OpenCV frame; the pose (q, t) is camera 1 in camera 2's
Habitat frame, q = (w, x, y, z) used as given (``learned.geometry``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from . import _checks
from .geometry import normal_angle_and_offset, quat_wxyz_to_matrix
from .layers import AttentionLayer

__all__ = ["MatcherOutput", "PlaneMatcher", "log_sinkhorn", "mutual_assignment"]

#: stands in for -inf in the transport problem so that padding stays finite (and gradients too)
_PAD_SCORE = -1e9


@dataclass(frozen=True, eq=False)
class MatcherOutput:
    """The matcher's result for B pairs of views with K1 and K2 (padded) planes.

    desc1 (B, K1, 256), desc2 (B, K2, 256): plane descriptors; score_app (B, K1, K2): S_e;
    normal_angle_deg, offset_diff (B, K1, K2): the geometric terms (degrees; metres, clamped);
    scores (B, K1, K2): S = S_e + S_g; log_assignment (B, K1 + 1, K2 + 1): Sinkhorn's log P with the
    dustbin last, -inf where a padded plane is involved; assignment (B, K1, K2) bool: the matches.
    """

    desc1: torch.Tensor
    desc2: torch.Tensor
    score_app: torch.Tensor
    normal_angle_deg: torch.Tensor
    offset_diff: torch.Tensor
    scores: torch.Tensor
    log_assignment: torch.Tensor
    assignment: torch.Tensor


def _lse(x: torch.Tensor, dim: int) -> torch.Tensor:
    return torch.logsumexp(x, dim=dim)


def log_sinkhorn(scores: torch.Tensor, dustbin: torch.Tensor, valid1: torch.Tensor, valid2: torch.Tensor,
                 iters: int = 200) -> torch.Tensor:
    """Log-domain optimal transport with a dustbin row and column (section 5.4, SuperGlue-style).

    scores (B, K1, K2); dustbin: scalar tensor alpha (learnable); valid1 (B, K1), valid2 (B, K2) bool.
    With n1, n2 the valid counts and norm = -log(n1 + n2): log mu = [norm] * n1 + [log n2 + norm],
    log nu = [norm] * n2 + [log n1 + norm]; ``iters`` alternating updates from zero potentials.
    Returns log P = Z + u + v - norm (B, K1 + 1, K2 + 1), -inf on entries of padded planes (and on a
    dustbin whose marginal is empty). The constants are computed in the working dtype (the official
    code rounds them to float32, about 1e-7).
    """
    B, K1, K2 = scores.shape
    dtype, device = scores.dtype, scores.device
    yes = torch.ones(B, 1, dtype=torch.bool, device=device)
    n1 = valid1.sum(-1).to(dtype)
    n2 = valid2.sum(-1).to(dtype)
    rows_ok = torch.cat([valid1, (n2 > 0)[:, None]], dim=1)
    cols_ok = torch.cat([valid2, (n1 > 0)[:, None]], dim=1)
    inside = torch.cat([valid1, yes], 1)[:, :, None] & torch.cat([valid2, yes], 1)[:, None, :]

    alpha = dustbin.to(dtype).expand(B, 1, 1)
    Z = torch.cat([torch.cat([scores, alpha.expand(B, K1, 1)], dim=2), alpha.expand(B, 1, K2 + 1)], dim=1)
    Z = torch.where(inside, Z, torch.full_like(Z, _PAD_SCORE))

    pad = torch.tensor(_PAD_SCORE, dtype=dtype, device=device)
    norm = -torch.log((n1 + n2).clamp(min=1.0))
    log_n1 = torch.where(n1 > 0, torch.log(n1.clamp(min=1.0)), pad)
    log_n2 = torch.where(n2 > 0, torch.log(n2.clamp(min=1.0)), pad)
    log_mu = torch.cat([torch.where(valid1, norm[:, None], pad), (log_n2 + norm)[:, None]], dim=1)
    log_nu = torch.cat([torch.where(valid2, norm[:, None], pad), (log_n1 + norm)[:, None]], dim=1)

    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - _lse(Z + v[:, None, :], dim=2)
        v = log_nu - _lse(Z + u[:, :, None], dim=1)
    log_p = Z + u[:, :, None] + v[:, None, :] - norm[:, None, None]
    ok = rows_ok[:, :, None] & cols_ok[:, None, :]
    return log_p.masked_fill(~ok, float("-inf"))


def mutual_assignment(log_assignment: torch.Tensor, threshold: float = 0.2) -> torch.Tensor:
    """Mutual maxima of the inner block of log P (B, K1 + 1, K2 + 1) with probability above ``threshold``.

    Returns a bool assignment (B, K1, K2), at most one match per row and column (section 5.5; the
    official ``get_assignment_matrix``, batched).
    """
    inner = log_assignment[:, :-1, :-1]
    B, K1, K2 = inner.shape
    out = torch.zeros(B, K1, K2, dtype=torch.bool, device=inner.device)
    if K1 == 0 or K2 == 0:
        return out
    best_col = inner.argmax(dim=2)  # (B, K1)
    best_row = inner.argmax(dim=1)  # (B, K2)
    rows = torch.arange(K1, device=inner.device)
    mutual = torch.gather(best_row, 1, best_col) == rows
    strong = torch.exp(inner.max(dim=2).values) > threshold
    keep = mutual & strong
    b, i = torch.nonzero(keep, as_tuple=True)
    out[b, i, best_col[b, i]] = True
    return out


class PlaneMatcher(nn.Module):
    """Plane matching between two views (paper Sec. 3.2); official attribute in brackets.

    ``app_proj`` [planeApp_proj] 1x1 Conv1d embedding_dim (256) -> dim (256); ``gnn`` [gnn] 18 ``AttentionLayer``s,
    alternating self / cross; ``desc_proj`` [planeDesc_proj] 1x1 Conv1d; ``dustbin`` [bin_score] the
    learnable Sinkhorn dustbin score (initialised to 1). Options: the geometric weights (1/8 per
    degree, 1/4 per metre), the offset clamp (5 m), Sinkhorn iterations (200) and the match
    threshold (0.2), all official defaults.
    """

    def __init__(self, dim: int = 256, num_heads: int = 8, num_rounds: int = 9, *, embedding_dim: int = 256,
                 normal_weight: float = 1.0 / 8.0, offset_weight: float = 1.0 / 4.0, max_offset: float = 5.0,
                 sinkhorn_iters: int = 200, threshold: float = 0.2):
        super().__init__()
        for name, v in (("dim", dim), ("num_heads", num_heads), ("num_rounds", num_rounds), ("embedding_dim", embedding_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        self.dim = dim
        self.embedding_dim = embedding_dim
        self.app_proj = nn.Conv1d(embedding_dim, dim, kernel_size=1)
        self.gnn = nn.Module()
        self.gnn.layers = nn.ModuleList(AttentionLayer(dim, num_heads) for _ in range(2 * num_rounds))
        for p in self.gnn.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        self.desc_proj = nn.Conv1d(dim, dim, kernel_size=1)
        self.dustbin = nn.Parameter(torch.tensor(1.0))
        self.normal_weight = normal_weight
        self.offset_weight = offset_weight
        self.max_offset = max_offset
        self.sinkhorn_iters = sinkhorn_iters
        self.threshold = threshold

    @staticmethod
    def _pointwise(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
        """A 1x1 Conv1d applied to (B, K, C) rows as the linear map it is (also for K = 0)."""
        return F.linear(x, conv.weight[..., 0], conv.bias)

    def describe(self, app1: torch.Tensor, app2: torch.Tensor, valid1: torch.Tensor, valid2: torch.Tensor):
        """Descriptors (B, K1, dim), (B, K2, dim) from appearance embeddings (B, K1 / K2, embedding_dim)."""
        x1, x2 = self._pointwise(self.app_proj, app1), self._pointwise(self.app_proj, app2)
        for i, layer in enumerate(self.gnn.layers):
            if i % 2 == 0:  # self
                x1, x2 = layer(x1, x1, valid1), layer(x2, x2, valid2)
            else:  # cross, sequential: view 2 attends to the updated view 1
                x1 = layer(x1, x2, valid2)
                x2 = layer(x2, x1, valid1)
        return self._pointwise(self.desc_proj, x1), self._pointwise(self.desc_proj, x2)

    def forward(self, app1, app2, p1, p2, q, t, valid1=None, valid2=None) -> MatcherOutput:
        """Match the planes of B view pairs.

        app1 (B, K1, embedding_dim), app2 (B, K2, embedding_dim): appearance embeddings; p1 (B, K1, 3), p2 (B, K2, 3):
        planes n*d (OpenCV, metres); q (B, 4) unit, t (B, 3): the pose the geometric term uses
        (Habitat; the AIM reconstruction in the full model); valid1 (B, K1), valid2 (B, K2): optional
        bool masks, False for padding (default: all valid). Returns a ``MatcherOutput``.
        """
        p = self.dustbin
        dt, dev = p.dtype, p.device
        app1 = _checks.tensor(app1, "app1", trailing=(self.embedding_dim,), ndim=3, dtype=dt, device=dev)
        app2 = _checks.tensor(app2, "app2", trailing=(self.embedding_dim,), ndim=3, dtype=dt, device=dev)
        p1 = _checks.tensor(p1, "p1", trailing=(3,), ndim=3, dtype=dt, device=dev)
        p2 = _checks.tensor(p2, "p2", trailing=(3,), ndim=3, dtype=dt, device=dev)
        q = _checks.unit_quaternions(_checks.tensor(q, "q", trailing=(4,), ndim=2, dtype=dt, device=dev), "q")
        t = _checks.tensor(t, "t", trailing=(3,), ndim=2, dtype=dt, device=dev)
        B = _checks.same_batch(app1=app1, app2=app2, p1=p1, p2=p2, q=q, t=t)
        K1, K2 = app1.shape[1], app2.shape[1]
        if p1.shape[1] != K1 or p2.shape[1] != K2:
            raise ValueError(f"p1, p2: expected {K1} and {K2} planes to match app1, app2, got {p1.shape[1]} and {p2.shape[1]}")
        valid1 = torch.ones(B, K1, dtype=torch.bool, device=dev) if valid1 is None else _checks.bool_mask(valid1, "valid1", (B, K1), dev)
        valid2 = torch.ones(B, K2, dtype=torch.bool, device=dev) if valid2 is None else _checks.bool_mask(valid2, "valid2", (B, K2), dev)
        _checks.nonzero_planes(p1, valid1, "p1")
        _checks.nonzero_planes(p2, valid2, "p2")

        d1, d2 = self.describe(app1, app2, valid1, valid2)
        score_app = torch.einsum("bic,bjc->bij", d1, d2) / math.sqrt(self.dim)
        with torch.no_grad():
            fill = p1.new_tensor([0.0, 0.0, 1.0])
            safe1 = torch.where(valid1[..., None], p1, fill)
            safe2 = torch.where(valid2[..., None], p2, fill)
            R = quat_wxyz_to_matrix(q)[:, None, None]
            angle, offset = normal_angle_and_offset(safe1[:, :, None], safe2[:, None, :], R, t[:, None, None])
            offset = offset.clamp(1e-10, self.max_offset)
        scores = score_app - self.offset_weight * offset - self.normal_weight * angle
        log_p = log_sinkhorn(scores, self.dustbin, valid1, valid2, self.sinkhorn_iters)
        return MatcherOutput(d1, d2, score_app, angle, offset, scores, log_p, mutual_assignment(log_p, self.threshold))
