"""The NOPE-SAC pose-refinement head: AIM, one-plane pose hypotheses, hypothesis scoring and fusion.

Paper Sec. 4 (one-plane pose hypotheses, Eq. (16) costs, the four fusions); the layer-by-layer
behaviour is the official ``PlaneCameraHead`` (research/nopesac_official.md sections 2.1 to 2.11):

1. AIM: the initial pose (q, t) is embedded by RotEnc / TransEnc and decoded again by the shared
   LinearRot / LinearTrans; that reconstruction (q0, t0) is the initial pose from then on.
2. Per correspondence, G reads 8 numbers (view 1 warped by (q0, t0), view 2), E_r and E_t embed
   them, D_r and D_t decode them together with the initial-pose features into a one-plane pose
   (an absolute pose, through the same shared linear heads).
3. Hypotheses 0..m (row 0 the initial pose) are scored from exp(-cost) against all m
   correspondences by two MLPs whose input is a fixed 50 columns wide.
4. Fusion: Soft (score-weighted pose features), Avg, Min-Cost, Max-Score.

Two switches give the paper's ablation tab:cam_AIM_warpPlane_ab (both on by default, the standard
head; see ``PoseHead``): ``aim=False`` replaces step 1 by a linear embedding of the initial pose, which is
used as given; ``warp_planes=False`` feeds G the local planes of step 2 unwarped.

Beyond the paper, ``scoring="set"`` replaces step 3's fixed-width MLPs by ``SetScorer``: a set
function of the hypothesis' per-correspondence costs, invariant to their order and to padding.

Batching: pairs with different numbers of correspondences are computed on their valid rows only
(``sum m`` G rows and ``sum (m + 1)`` scoring rows instead of 50 and 51 per pair); the scoring MLP
still sees its 50 columns, zero beyond m, so the official weights apply unchanged.

Convention: poses are camera 1 in camera 2's **Habitat** frame, (t metres, q = (w, x, y, z)),
``X2 = R(q) X1 + t``; planes are n*d in each view's OpenCV frame (``learned.geometry``).
Refiners convert from the toolkit's OpenCV ``PairProblem`` with ``planegeom.adapters``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from planegeom.oneplane_ransac import FUSIONS

from . import _checks
from .geometry import geometry_rows, hypothesis_costs, local_geometry_rows, normal_angle_and_offset, quat_wxyz_to_matrix
from .layers import MLP

__all__ = ["FUSIONS", "NUM_QUERIES", "SCORINGS", "AimOutput", "PoseHeadOutput", "PoseHead", "SetScorer"]

#: the official MODEL.SEM_SEG_HEAD.NUM_OBJECT_QUERIES: at most 50 correspondences, the scoring MLPs' input width
NUM_QUERIES = 50
#: added to the initial translation before TransEnc, as the official code does
AIM_T_EPS = 1e-10
#: hypothesis scorings: the official fixed-width MLP over the 50 cost columns, or the permutation-invariant ``SetScorer``
SCORINGS = ("mlp50", "set")


@dataclass(frozen=True, eq=False)
class AimOutput:
    """The AIM reconstruction of B initial poses (Habitat axes): the pose the refinement starts from.

    q_used (B, 4): the input rotation flipped to w >= 0 (w = 0 is kept); q (B, 4), t (B, 3): the
    reconstruction q0 = normalise(LinearRot(ReLU(RotEnc(q_used)))), t0 = LinearTrans(ReLU(TransEnc(t +
    1e-10))), not sign-canonicalised; feat_rot, feat_trans (B, pose_dim): the features f_r0, f_t0.
    For a head with ``aim=False``: q = q_used and t the given translation, and the features are linear
    in them (``PoseHead.rot_embed`` / ``trans_embed``), with no reconstruction.
    """

    q_used: torch.Tensor
    q: torch.Tensor
    t: torch.Tensor
    feat_rot: torch.Tensor
    feat_trans: torch.Tensor


@dataclass(frozen=True, eq=False)
class PoseHeadOutput:
    """Everything the head computes for B pairs, padded to M = max(num_matches) (Habitat axes).

    num_matches (B,); hyp_valid (B, M + 1) bool (rows 0..m); geo_rows (B, M, 8) and sig (B, M): G's
    input and the sign test (zeros in padding); hyp_q (B, M + 1, 4), hyp_t (B, M + 1, 3): row 0 the
    AIM pose, rows 1..m the one-plane hypotheses; hyp_feat_rot, hyp_feat_trans (B, M + 1, 256): their
    features (row 0 f_r0 / f_t0); cost_rot, cost_trans (B, M + 1, M): Eq. (16), zero outside rows 0..m
    and columns 0..m-1; score_logit_rot / _trans and score_rot / _trans (B, M + 1): logits and the
    softmax over rows 0..m (zero elsewhere; clamped and renormalised in training mode);
    normal_angle_deg, offset_diff (B, M + 1, M): the official diagnostics (no gradient);
    poses: fusion name (``FUSIONS``) -> (q (B, 4), t (B, 3)) the fused pose.
    """

    aim: AimOutput
    num_matches: torch.Tensor
    hyp_valid: torch.Tensor
    geo_rows: torch.Tensor
    sig: torch.Tensor
    hyp_q: torch.Tensor
    hyp_t: torch.Tensor
    hyp_feat_rot: torch.Tensor
    hyp_feat_trans: torch.Tensor
    cost_rot: torch.Tensor
    cost_trans: torch.Tensor
    score_logit_rot: torch.Tensor
    score_logit_trans: torch.Tensor
    score_rot: torch.Tensor
    score_trans: torch.Tensor
    normal_angle_deg: torch.Tensor
    offset_diff: torch.Tensor
    poses: dict


class SetScorer(nn.Module):
    """A permutation-invariant hypothesis scorer (beyond the paper; replaces one fixed 50-column MLP).

    Each valid correspondence j of a hypothesis contributes the features (exp(-cost_rot_j),
    exp(-cost_trans_j)) (Eq. (16) costs), embedded by ``phi`` (2 -> hidden -> hidden, ReLU after
    each); the valid embeddings are pooled by masked mean, masked max and masked sum / ``num_queries``
    (the sum keeps the count of agreeing planes, which the mean loses), and ``rho`` (3 * hidden ->
    hidden -> out_dim) then ``out`` (out_dim -> 1) give the logit. Invalid (padding) columns never
    enter, so the logit depends only on the set of valid correspondences. A hypothesis without any
    valid correspondence pools to zeros.
    """

    def __init__(self, hidden_dim: int, out_dim: int, num_queries: int):
        super().__init__()
        self.num_queries = num_queries
        self.phi = MLP(2, hidden_dim, hidden_dim, 2)
        self.rho = MLP(3 * hidden_dim, hidden_dim, out_dim, 2)
        self.out = nn.Linear(out_dim, 1)

    def forward(self, cost_rot: torch.Tensor, cost_trans: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """Logits (H,) from costs cost_rot, cost_trans (H, M) (unitless, >= 0) with valid columns ``cols`` (H, M) bool."""
        x = torch.stack([torch.exp(-cost_rot), torch.exp(-cost_trans)], dim=-1)
        h = F.relu(self.phi(x))  # (H, M, hidden), >= 0
        w = cols[..., None].to(h.dtype)
        count = w.sum(1)  # (H, 1)
        total = (h * w).sum(1)
        mean = total / count.clamp(min=1.0)
        peak = h.masked_fill(~cols[..., None], 0.0).amax(1) if h.shape[1] else torch.zeros_like(total)
        pooled = torch.cat([mean, peak, total / self.num_queries], dim=-1)
        return self.out(self.rho(pooled))[:, 0]


def _scatter_rows(rows: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Place (P, ...) rows at the True entries of ``mask`` (B, K) in row-major order; zeros elsewhere."""
    out = rows.new_zeros(mask.shape + rows.shape[1:])
    return out.masked_scatter(mask.reshape(mask.shape + (1,) * (rows.ndim - 1)), rows)


class PoseHead(nn.Module):
    """The NOPE-SAC refinement head (AIM, G, E_r, E_t, D_r, D_t, hypothesis scoring, fusion).

    Submodules (paper symbol -> official attribute, research/nopesac_official.md section 2.1):
    ``rot_enc`` RotEnc (rot_emb_proj), ``trans_enc`` TransEnc (trans_emb_proj), ``linear_rot``
    LinearRot (rots), ``linear_trans`` LinearTrans (trans), ``g_in`` then ``g_out`` G (geo_encoder,
    geo_proj_s1; no activation between), ``e_r`` E_r (decoder_rot), ``e_t_in`` then ``e_t_out`` E_t
    (geo_proj_s2 on [g, e_r], decoder_tran), ``d_r`` D_r (decoder_rot2), ``d_t`` D_t (decoder_tran2),
    ``rot_score_mlp`` / ``rot_score_out`` and ``trans_score_mlp`` / ``trans_score_out`` the
    hypothesis-scoring layers (normal/param_score_proj, rot/trans_score_reg); with ``scoring="set"``
    (beyond the paper, no official counterpart) ``rot_score_set`` / ``trans_score_set`` (``SetScorer``)
    replace those four.
    ``learned.load_official_state_dict`` loads the official weights into it.

    The ablation switches of the paper's tab:cam_AIM_warpPlane_ab (Sec. 5.7, "Arbitrary Initialization
    Module" and "Plane Warping for Correspondence Embedding"); both True is the standard head:

    * ``aim=False``: the initial pose is not embedded by the AIM (no ``rot_enc`` / ``trans_enc``). The
      official code then takes f_r0 / f_t0 from the image-based RIM (research/nopesac_official.md
      sections 2.2 and 3.1): the features its own initial pose is decoded from by linear layers, so they
      carry that pose linearly. There is no RIM here (the initial pose comes with the problem, without
      image features), so its stand-in is one learned linear map per part, ``rot_embed`` (4 -> pose_dim)
      and ``trans_embed`` (3 -> pose_dim), of the given pose: the ablation keeps the pose information and
      drops the AIM's deep encoder and its reconstruction. (With constant features the head has no way
      to regress an absolute pose, as one warped plane pair fixes only the residual of the start pose;
      trained so, it ended at 22.4° Soft rotation against 11.3° initial; learned/weights/README.md.)
      The start pose is the initial pose as given (w >= 0), as the official non-AIM path starts from
      the RIM pose itself: it warps G's input, is hypothesis 0 and the no-correspondence output. There
      is no L_rec to train (``learned.losses.reconstruction_loss`` refuses such a head).
    * ``warp_planes=False``: G reads each correspondence's local planes [n1, d1, n2, d2] (OpenCV, no
      warp, no flip; ``learned.geometry.local_geometry_rows``) instead of view 1 warped by the start
      pose, the official ``WARP_PLANE_IN_CAM_REF_ON = False`` branch (section 2.3). The hypotheses'
      costs still warp by each hypothesis (Eq. (16)); only G's input changes.

    Train / eval mode follows the official forward / inference: in eval mode a pair with no
    correspondence returns the AIM pose and one with a single correspondence its hypothesis, whatever
    the fusion, and Avg includes the initial pose; in training mode scores are clamped to [0.01, 0.9]
    and renormalised, Avg is over rows 1..m only, and there are no special cases.
    """

    def __init__(self, num_queries: int = NUM_QUERIES, *, pose_dim: int = 256, geo_dim: int = 1024,
                 decoder_dim: int = 512, score_hidden: int = 128, score_dim: int = 64, scoring: str = "mlp50",
                 aim: bool = True, warp_planes: bool = True):
        """Widths (official sizes by default; ``learned.configs`` builds reduced ones): pose_dim the pose
        features f_r, f_t (256); geo_dim G's and E_t's first part (1024); decoder_dim the hidden width of
        E_r, E_t's second part, D_r and D_t (512); score_hidden / score_dim the scoring MLPs' (128 / 64).
        scoring: "mlp50" (the official fixed-width MLPs) or "set" (``SetScorer``, same widths).
        aim, warp_planes: the ablation switches (True, True: the paper's head; see the class docstring)."""
        super().__init__()
        if scoring not in SCORINGS:
            raise ValueError(f"scoring: expected one of {', '.join(SCORINGS)}, got {scoring!r}")
        for name, v in (("aim", aim), ("warp_planes", warp_planes)):
            if not isinstance(v, bool):
                raise ValueError(f"{name}: expected True or False, got {v!r}")
        self.scoring = scoring
        self.uses_aim, self.warp_planes = aim, warp_planes
        for name, v in (("num_queries", num_queries), ("pose_dim", pose_dim), ("geo_dim", geo_dim),
                        ("decoder_dim", decoder_dim), ("score_hidden", score_hidden), ("score_dim", score_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        self.num_queries = num_queries
        P, G, D = pose_dim, geo_dim, decoder_dim
        self.linear_trans = nn.Linear(P, 3)
        self.linear_rot = nn.Linear(P, 4)
        if aim:
            self.rot_enc = MLP(4, P, P, 6)
            self.trans_enc = MLP(3, P, P, 6)
        else:
            self.rot_embed = nn.Linear(4, P)
            self.trans_embed = nn.Linear(3, P)
        self.g_in = MLP(8, G, G, 6)
        self.g_out = MLP(G, G, G, 3)
        self.e_r = MLP(G, D, P, 6)
        self.e_t_in = MLP(G + P, G, G, 3)
        self.e_t_out = MLP(G, D, P, 6)
        self.d_r = MLP(2 * P, D, P, 3)
        self.d_t = MLP(2 * P, D, P, 3)
        if scoring == "mlp50":
            self.rot_score_mlp = MLP(num_queries, score_hidden, score_dim, 3)
            self.rot_score_out = nn.Linear(score_dim, 1)
            self.trans_score_mlp = MLP(num_queries, score_hidden, score_dim, 3)
            self.trans_score_out = nn.Linear(score_dim, 1)
        else:
            self.rot_score_set = SetScorer(score_hidden, score_dim, num_queries)
            self.trans_score_set = SetScorer(score_hidden, score_dim, num_queries)

    # ---------------------------------------------------------------------------------- pieces
    def _decode(self, feat_rot: torch.Tensor, feat_trans: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The shared heads: q = normalise(LinearRot(f_r)) (..., 4), t = LinearTrans(f_t) (..., 3)."""
        return F.normalize(self.linear_rot(feat_rot), dim=-1), self.linear_trans(feat_trans)

    def aim(self, q_init, t_init) -> AimOutput:
        """AIM reconstruction of initial poses q_init (B, 4) unit (w, x, y, z) and t_init (B, 3) metres (Habitat).

        With ``aim=False``: the given pose (q flipped to w >= 0) with features linear in it."""
        p = next(self.parameters())
        q = _checks.unit_quaternions(_checks.tensor(q_init, "q_init", trailing=(4,), ndim=2, dtype=p.dtype, device=p.device), "q_init")
        t = _checks.tensor(t_init, "t_init", trailing=(3,), ndim=2, dtype=p.dtype, device=p.device)
        _checks.same_batch(q_init=q, t_init=t)
        q_used = q * torch.where(q[:, :1] >= 0, 1.0, -1.0).to(q.dtype)
        if not self.uses_aim:
            return AimOutput(q_used, q_used, t, self.rot_embed(q_used), self.trans_embed(t))
        feat_rot = F.relu(self.rot_enc(q_used))
        feat_trans = F.relu(self.trans_enc(t + AIM_T_EPS))
        q0, t0 = self._decode(feat_rot, feat_trans)
        return AimOutput(q_used, q0, t0, feat_rot, feat_trans)

    def _scores(self, mlp: MLP, out: nn.Linear, cost: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """Logits (H,) from costs (H, M) with valid columns ``cols`` (H, M), the MLP's input padded to its width."""
        x = torch.exp(-cost) * cols
        x = F.pad(x, (0, mlp.in_features - x.shape[1]))
        return out(mlp(x))[:, 0]

    def _softmax_rows(self, logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Softmax of (B, K) logits over the valid rows; in training clamped to [0.01, 0.9] and renormalised."""
        s = torch.softmax(logits.masked_fill(~valid, float("-inf")), dim=-1)
        if self.training:
            s = torch.where(valid, s.clamp(0.01, 0.9), torch.zeros_like(s))
            s = s / (s.sum(-1, keepdim=True) + 1e-10)
        return s

    # ---------------------------------------------------------------------------------- forward
    def forward(self, q_init, t_init, p1, p2, num_matches) -> PoseHeadOutput:
        """Refine B initial poses with their matched planes.

        q_init (B, 4), t_init (B, 3): initial poses (Habitat); p1, p2 (B, N, 3): matched planes n*d
        of views 1 and 2 (OpenCV, metres), row j of p1 paired with row j of p2; num_matches (B,) int:
        the first num_matches[b] rows of pair b are its correspondences (at most 50), the rest is
        ignored (it must still be finite). Returns a ``PoseHeadOutput``.
        """
        return self.refine(self.aim(q_init, t_init), p1, p2, num_matches)

    def refine(self, aim: AimOutput, p1, p2, num_matches) -> PoseHeadOutput:
        """``forward`` from an AIM output (the end-to-end model runs the matcher between the two)."""
        if not isinstance(aim, AimOutput):
            raise ValueError(f"aim: expected an AimOutput, got {type(aim).__name__}")
        dtype, device = aim.q.dtype, aim.q.device
        p1 = _checks.tensor(p1, "p1", trailing=(3,), ndim=3, dtype=dtype, device=device)
        p2 = _checks.tensor(p2, "p2", trailing=(3,), ndim=3, dtype=dtype, device=device)
        B = _checks.same_batch(aim=aim.q, p1=p1, p2=p2)
        if p1.shape != p2.shape:
            raise ValueError(f"p1, p2: expected the same shape (B, N, 3), got {tuple(p1.shape)} and {tuple(p2.shape)}")
        m = _checks.counts(num_matches, "num_matches", batch=B, max_count=p1.shape[1], limit=self.num_queries, device=device)
        M = int(m.max()) if B else 0
        p1, p2 = p1[:, :M], p2[:, :M]
        col_valid = torch.arange(M, device=device) < m[:, None]  # (B, M)
        _checks.nonzero_planes(p1, col_valid, "p1")
        _checks.nonzero_planes(p2, col_valid, "p2")
        if self.training and B and int(m.min()) == 0:
            raise ValueError("num_matches: the training forward needs at least one correspondence per pair "
                             "(the official Avg and self-consistency terms divide by m)")
        hyp_valid = torch.arange(M + 1, device=device) <= m[:, None]  # (B, M + 1)

        # One-plane hypotheses, on the valid rows only (row-major: pair, then correspondence).
        pair_of_row = torch.arange(B, device=device).repeat_interleave(m)
        q0, t0 = aim.q.detach(), aim.t.detach()  # the official forward detaches the warp's pose
        if self.warp_planes:
            rows, sig_rows = geometry_rows(p1[col_valid], p2[col_valid], quat_wxyz_to_matrix(q0)[pair_of_row], t0[pair_of_row])
        else:
            rows, sig_rows = local_geometry_rows(p1[col_valid], p2[col_valid])
        g = self.g_out(self.g_in(rows))
        e_r = self.e_r(g)
        e_t = self.e_t_out(self.e_t_in(torch.cat([g, e_r], dim=-1)))
        h_r = F.relu(self.d_r(torch.cat([aim.feat_rot[pair_of_row], e_r], dim=-1)))
        h_t = F.relu(self.d_t(torch.cat([aim.feat_trans[pair_of_row], e_t], dim=-1)))
        q_rows, t_rows = self._decode(h_r, h_t)

        first = torch.zeros_like(hyp_valid)
        first[:, 0] = True
        later = hyp_valid & ~first
        feat_rot = _scatter_rows(aim.feat_rot, first) + _scatter_rows(h_r, later)
        feat_trans = _scatter_rows(aim.feat_trans, first) + _scatter_rows(h_t, later)
        hyp_q = _scatter_rows(aim.q, first) + _scatter_rows(q_rows, later)
        hyp_t = _scatter_rows(aim.t, first) + _scatter_rows(t_rows, later)

        # Costs and scores of the valid hypotheses against their pair's correspondences.
        pair_of_hyp = torch.arange(B, device=device).repeat_interleave(m + 1)
        fill = p1.new_tensor([0.0, 0.0, 1.0])  # a harmless plane in the padding columns, masked below
        cols = col_valid[pair_of_hyp]
        hp1 = torch.where(cols[..., None], p1[pair_of_hyp], fill)
        hp2 = torch.where(cols[..., None], p2[pair_of_hyp], fill)
        hq, ht = hyp_q[hyp_valid], hyp_t[hyp_valid]
        c_rot, c_trans = hypothesis_costs(hp1, hp2, quat_wxyz_to_matrix(hq), ht)
        c_rot, c_trans = c_rot * cols, c_trans * cols
        if self.scoring == "mlp50":
            z_rot = self._scores(self.rot_score_mlp, self.rot_score_out, c_rot, cols)
            z_trans = self._scores(self.trans_score_mlp, self.trans_score_out, c_trans, cols)
        else:
            z_rot = self.rot_score_set(c_rot, c_trans, cols)
            z_trans = self.trans_score_set(c_rot, c_trans, cols)
        logit_rot, logit_trans = _scatter_rows(z_rot, hyp_valid), _scatter_rows(z_trans, hyp_valid)
        s_rot, s_trans = self._softmax_rows(logit_rot, hyp_valid), self._softmax_rows(logit_trans, hyp_valid)
        with torch.no_grad():
            angle, offset = normal_angle_and_offset(hp1, hp2, quat_wxyz_to_matrix(hq)[:, None], ht[:, None])
            angle, offset = _scatter_rows(angle * cols, hyp_valid), _scatter_rows(offset * cols, hyp_valid)

        cost_rot, cost_trans = _scatter_rows(c_rot, hyp_valid), _scatter_rows(c_trans, hyp_valid)
        poses = self._fuse(aim, m, hyp_valid, hyp_q, hyp_t, feat_rot, feat_trans, cost_rot, cost_trans, s_rot, s_trans)
        return PoseHeadOutput(
            aim=aim, num_matches=m, hyp_valid=hyp_valid,
            geo_rows=_scatter_rows(rows, col_valid), sig=_scatter_rows(sig_rows, col_valid),
            hyp_q=hyp_q, hyp_t=hyp_t, hyp_feat_rot=feat_rot, hyp_feat_trans=feat_trans,
            cost_rot=cost_rot, cost_trans=cost_trans,
            score_logit_rot=logit_rot, score_logit_trans=logit_trans, score_rot=s_rot, score_trans=s_trans,
            normal_angle_deg=angle, offset_diff=offset, poses=poses)

    def _fuse(self, aim, m, hyp_valid, hyp_q, hyp_t, feat_rot, feat_trans, cost_rot, cost_trans, s_rot, s_trans):
        """The four fusions (paper Sec. 4.2; official semantics of section 2.7, or 2.11 in training)."""
        B = m.shape[0]
        batch = torch.arange(B, device=m.device)

        def weighted(w_rot, w_trans):
            return self._decode((w_rot[..., None] * feat_rot).sum(1), (w_trans[..., None] * feat_trans).sum(1))

        def rows(i_rot, i_trans):
            return hyp_q[batch, i_rot], hyp_t[batch, i_trans]

        if self.training:
            w_avg = (hyp_valid & (torch.arange(hyp_valid.shape[1], device=m.device) > 0)).to(feat_rot.dtype)
            w_avg = w_avg / m[:, None].to(feat_rot.dtype)
        else:
            # 1 / ((m + 1) + 1e-10) over rows 0..m, as the official inference
            w_avg = hyp_valid.to(feat_rot.dtype) / ((m[:, None] + 1).to(feat_rot.dtype) + 1e-10)
        inf = torch.tensor(float("inf"), dtype=cost_rot.dtype, device=m.device)
        poses = {
            "soft": weighted(s_rot, s_trans),
            "avg": weighted(w_avg, w_avg),
            "min-cost": rows(torch.where(hyp_valid, cost_rot.sum(-1), inf).argmin(-1),
                             torch.where(hyp_valid, cost_trans.sum(-1), inf).argmin(-1)),
            "max-score": rows(torch.where(hyp_valid, s_rot, -inf).argmax(-1), torch.where(hyp_valid, s_trans, -inf).argmax(-1)),
        }
        if not self.training:
            none, one = (m == 0)[:, None], (m == 1)[:, None]
            single = (hyp_q[:, min(1, hyp_q.shape[1] - 1)], hyp_t[:, min(1, hyp_t.shape[1] - 1)])
            for name, (q, t) in poses.items():
                q = torch.where(none, aim.q, torch.where(one, single[0], q))
                t = torch.where(none, aim.t, torch.where(one, single[1], t))
                poses[name] = (q, t)
        assert set(poses) == set(FUSIONS)
        return poses
