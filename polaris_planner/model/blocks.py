"""Small building blocks: MLPs, stochastic depth, and the decoder's plain pre-norm attention block."""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn as nn
from torch import Tensor


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    """Linear -> GELU -> Linear: the network's standard two-layer embedding / head."""
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))


class DropPath(nn.Module):
    """Stochastic depth: drop a residual branch for whole samples during training."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        shape = (x.shape[0],) + (1,) * (x.dim() - 1)
        return x * x.new_empty(shape).bernoulli_(keep).div_(keep)


class FeedForward(nn.Module):
    """fc1 -> GELU -> dropout -> fc2 -> dropout (the transformer MLP)."""

    def __init__(self, dim: int, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_dim, dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class AttentionBlock(nn.Module):
    """Pre-norm transformer block; self-attention, or cross-attention when `context` is given.

    Query and context share `norm1`, as in the authors' decoder, so a cross block has the same
    parameters as a self block.
    """

    def __init__(self, dim: int, num_heads: int, ff_dim: int, dropout: float, drop_path: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.drop_path1 = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = FeedForward(dim, ff_dim, dropout)
        self.drop_path2 = DropPath(drop_path)

    def forward(self, x: Tensor, context: Optional[Tensor] = None, context_valid: Optional[Tensor] = None) -> Tensor:
        """x (B, Q, D); context (B, N, D) or None for self-attention; context_valid (B, N) bool."""
        q = self.norm1(x)
        kv = q if context is None else self.norm1(context)
        padding = None if context_valid is None else ~context_valid
        attended = self.attn(q, kv, kv, key_padding_mask=padding, need_weights=False)[0]
        x = x + self.drop_path1(attended)
        return x + self.drop_path2(self.mlp(self.norm2(x)))


def masked_max(x: Tensor, valid: Tensor, dim: int) -> Tensor:
    """Max over `dim` of the entries where `valid`; 0 where none is valid (padding gives no signal)."""
    filled = x.masked_fill(~valid.unsqueeze(-1), float("-inf"))
    pooled = filled.amax(dim=dim)
    any_valid = valid.any(dim=dim).unsqueeze(-1)
    return torch.where(any_valid, pooled, torch.zeros_like(pooled))
