"""Building blocks of the NOPE-SAC heads: the official MLP and one attentional GNN layer.

Both keep the official parameter layout (``layers.{i}`` for the MLP; ``q_proj``, ``k_proj``,
``v_proj``, ``merge``, ``mlp.0``, ``mlp.2``, ``norm1``, ``norm2`` for the attention layer), so that
an official state_dict maps onto them by a prefix rename alone (research/nopesac_official.md
sections 2.1, 5.2 and 7).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["MLP", "AttentionLayer"]


class MLP(nn.Module):
    """``num_layers`` Linear layers in -> hidden -> ... -> hidden -> out, a ReLU after each but the last.

    The official ``MLP(i, h, o, L)`` (research/nopesac_official.md section 2.1), initialised with
    detectron2's ``c2_xavier_fill`` (Kaiming-uniform with a = 1, zero bias) as the official heads are.
    Input (..., in_dim) -> output (..., out_dim).
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers: expected at least 1, got {num_layers}")
        dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        for layer in self.layers:
            nn.init.kaiming_uniform_(layer.weight, a=1)
            nn.init.zeros_(layer.bias)

    @property
    def in_features(self) -> int:
        return self.layers[0].in_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = F.relu(x)
        return x


class AttentionLayer(nn.Module):
    """One LoFTR-style message-passing layer: x + norm2(mlp([x, norm1(merge(attention(x, source)))])).

    Multi-head softmax attention (``num_heads`` heads of ``dim // num_heads`` channels, scale
    1/sqrt(head dim)), projections without bias, no dropout (paper Sec. 3.2; research/nopesac_official.md
    section 5.2). x: (B, L, dim) queries; source: (B, S, dim); source_valid: optional (B, S) bool,
    False for padding keys, which then get no attention weight. Returns (B, L, dim).
    """

    #: logit given to masked keys (the official training masks use the same value)
    MASKED_LOGIT = -1e12

    def __init__(self, dim: int = 256, num_heads: int = 8):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"num_heads: {num_heads} does not divide dim {dim}")
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, dim, bias=False)
        self.k_proj = nn.Linear(dim, dim, bias=False)
        self.v_proj = nn.Linear(dim, dim, bias=False)
        self.merge = nn.Linear(dim, dim, bias=False)
        self.mlp = nn.Sequential(nn.Linear(2 * dim, 2 * dim, bias=False), nn.ReLU(True), nn.Linear(2 * dim, dim, bias=False))
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, source: torch.Tensor, source_valid: torch.Tensor | None = None) -> torch.Tensor:
        B, L, C = x.shape
        S = source.shape[1]
        h = self.num_heads
        q = self.q_proj(x).view(B, L, h, C // h)
        k = self.k_proj(source).view(B, S, h, C // h)
        v = self.v_proj(source).view(B, S, h, C // h)
        logits = torch.einsum("blhd,bshd->bhls", q, k) / math.sqrt(C // h)
        if source_valid is not None:
            logits = logits.masked_fill(~source_valid[:, None, None, :], self.MASKED_LOGIT)
        attn = torch.softmax(logits, dim=-1)
        message = torch.einsum("bhls,bshd->blhd", attn, v).reshape(B, L, C)
        message = self.norm1(self.merge(message))
        message = self.norm2(self.mlp(torch.cat([x, message], dim=-1)))
        return x + message
