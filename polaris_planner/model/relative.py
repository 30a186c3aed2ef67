"""Relative Embedding Transformer: attention over per-pair memories built from [edge, key, query].

The paper's layer, for query i and key j with edge e_ij:

    m_ij  = GELU(LN(W [e_ij, x_j, x_i] + b))                       (pair memory)
    e_ij <- LN(e_ij + GELU(LN(W_e m_ij + b_e)))                     (residual edge update, not in the last layer)
    x_i  <- LN(x_i + MHA(q = x_i, k = v = m_i.))                    then a post-norm feed-forward block.

Computed here without changing the mathematics (outputs equal to float rounding):
- W [e, x_j, x_i] = W_e' e_ij + (W_k' x_j) + (W_q' x_i + b): the token terms are projected once per
  token and broadcast, instead of once per pair;
- the key projection is folded into the query: q_h . (K_h m_ij + c_h) = (K_h^T q_h) . m_ij + const(j),
  and the constant drops out of the softmax;
- the value projection is applied after the weighted sum over j: sum_j a_ij (V_h m_ij + d_h)
  = V_h (sum_j a_ij m_ij) + d_h sum_j a_ij.
So the only N x N x D tensors are the memory itself and the edges; no key or value tensor of that size
exists. Keys marked invalid get zero attention weight: a padded token changes nothing.

Every pair-sized step of a layer depends only on its query row, so the pairs are processed in blocks
of query rows (`ROW_BLOCK_PAIRS` pairs each) and the edges are kept as a list of such blocks: each
block's temporaries (~4 MB) stay in cache and are recycled by the allocator, instead of
10-50 MB tensors that are page-faulted afresh on every call (what made batch 8 slower per sample).
The CPU inference engine (`polaris_planner.kernels.engine`) computes the same layer one query row at a
time in compiled code; this module is the definition it is tested against, and what training runs.
Parameter names and shapes are those of a plain implementation (`proj_memory.0`, `multihead_attn.*`).
"""

from __future__ import annotations

import math
from typing import List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.model.blocks import mlp

# Pairs per row block: 8192 pairs x 128 channels x 4 bytes = 4 MB per block tensor. Measured (scene
# encoder, N = 113, quiet machine, ms per sample): 2048 / 8192 / 32768 pairs / unblocked gave 56 / 55 /
# 62 / 63 at batch 1 on 1 thread, 33 / 31 / 37 / 58 at batch 8 on 2 threads; unblocked, the
# temporaries are page-faulted afresh on every call.
ROW_BLOCK_PAIRS = 8192


def row_blocks(batch: int, rows: int, keys: int) -> List[slice]:
    """Slices of query rows, as few as keep batch x rows_per_block x keys at most about
    ROW_BLOCK_PAIRS, and of equal size (57 + 56 rows rather than 72 + 41 at N = 113: ~2 % faster)."""
    count = max(1, math.ceil(batch * rows * keys / ROW_BLOCK_PAIRS))
    per_block = max(1, math.ceil(rows / count))
    return [slice(start, min(start + per_block, rows)) for start in range(0, rows, per_block)]


class RelativeAttentionLayer(nn.Module):
    """One relative-embedding layer: queries (B, Q, D) attend over keys (B, N, D) through edges
    (B, Q, N, E), given as row blocks (see `row_blocks`)."""

    def __init__(self, dim: int, edge_dim: int, num_heads: int, ff_dim: int, dropout: float, update_edge: bool) -> None:
        super().__init__()
        self.dim, self.edge_dim, self.num_heads = dim, edge_dim, num_heads
        self.update_edge = update_edge
        # Input order [edge, key token, query token], as in the paper's concatenation.
        self.proj_memory = nn.Sequential(nn.Linear(edge_dim + 2 * dim, dim), nn.LayerNorm(dim), nn.GELU())
        if update_edge:
            self.proj_edge = nn.Sequential(nn.Linear(dim, edge_dim), nn.LayerNorm(edge_dim), nn.GELU())
            self.norm_edge = nn.LayerNorm(edge_dim)
        # Used as a parameter container (in_proj_weight, in_proj_bias, out_proj): the attention itself
        # is computed in folded form below.
        self.multihead_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(dim, ff_dim)
        self.linear2 = nn.Linear(ff_dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)
        self.attn_dropout = dropout

    def forward(
        self, query: Tensor, key: Tensor, edges: List[Tensor], blocks: List[slice], key_valid: Optional[Tensor]
    ) -> Tuple[Tensor, List[Tensor]]:
        """query (B, Q, D), key (B, N, D), edges: embedded edge blocks (B, rows, N, E) matching `blocks`.

        Returns updated queries (B, Q, D) and the updated edge blocks (the inputs when not updating).
        """
        b, q_len, d = query.shape
        h, dh = self.num_heads, d // self.num_heads
        memory_linear = self.proj_memory[0]
        e = self.edge_dim
        key_term = F.linear(key, memory_linear.weight[:, e:e + d])  # (B, N, D), once per token
        query_term = F.linear(query, memory_linear.weight[:, e + d:], memory_linear.bias)  # (B, Q, D)
        w_q, w_k, w_v = self.multihead_attn.in_proj_weight.chunk(3, dim=0)
        b_q, _, b_v = self.multihead_attn.in_proj_bias.chunk(3, dim=0)
        q = F.linear(query, w_q, b_q).view(b * q_len, h, dh) * (1.0 / math.sqrt(dh))
        # Key projection folded into the query: per-head queries in memory space (B, Q, H, D), as one
        # batched product over the heads (cheaper to issue than the einsum at these sizes).
        q_mem = torch.bmm(q.transpose(0, 1), w_k.view(h, dh, d)).transpose(0, 1).reshape(b, q_len, h, d)
        contexts, weight_sums, edges = self._pair_blocks(edges, blocks, key_term, query_term, q_mem, key_valid)
        # Value projection after the weighted sum (exact: it is linear); its bias scales with the
        # total weight, which is 1 except under attention dropout.
        context = torch.cat(contexts, dim=1).view(b * q_len, h, d).transpose(0, 1)
        values = torch.bmm(context, w_v.view(h, dh, d).transpose(1, 2)).transpose(0, 1).reshape(b, q_len, h, dh)
        values = values + b_v.view(h, dh) * torch.cat(weight_sums, dim=1)
        out_proj = self.multihead_attn.out_proj
        attended = F.linear(values.reshape(b, q_len, d), out_proj.weight, out_proj.bias)
        x = self.norm2(query + self.dropout(attended))
        x = self.norm3(x + self.dropout(self.linear2(self.dropout(F.gelu(self.linear1(x))))))
        return x, edges

    def _pair_blocks(
        self, edges: List[Tensor], blocks: List[slice], key_term: Tensor, query_term: Tensor, q_mem: Tensor,
        key_valid: Optional[Tensor],
    ) -> Tuple[List[Tensor], List[Tensor], List[Tensor]]:
        """Per row block: its memories, its attention (context, weight sum) and its updated edges."""
        mask = None if key_valid is None else ~key_valid[:, None, :, None]  # (B, 1, N, 1)
        w_edge = self.proj_memory[0].weight[:, :self.edge_dim]
        contexts, weight_sums, new_edges = [], [], []
        for rows, edge in zip(blocks, edges):
            memory = torch.matmul(edge, w_edge.t())  # the one per-pair projection
            memory += key_term[:, None]
            memory += query_term[:, rows, None]
            memory = self.proj_memory[2](self.proj_memory[1](memory))
            if self.update_edge:
                update = self.proj_edge(memory)
                update += edge
                new_edges.append(self.norm_edge(update))
            context, weight_sum = self._attend(q_mem[:, rows], memory, mask)
            contexts.append(context)
            weight_sums.append(weight_sum)
        return contexts, weight_sums, (new_edges if self.update_edge else edges)

    def _attend(self, q_mem: Tensor, memory: Tensor, mask: Optional[Tensor]) -> Tuple[Tensor, Tensor]:
        """Attention weights of one row block over its memories and the weighted memory sum."""
        b, rows, n, d = memory.shape
        h = self.num_heads
        mem = memory.reshape(b * rows, n, d)
        # (keys x heads) layout: the large operand is read untransposed, which GEMM kernels prefer.
        scores = torch.bmm(mem, q_mem.reshape(b * rows, h, d).transpose(1, 2)).view(b, rows, n, h)
        if mask is not None:
            scores = scores.masked_fill(mask, float("-inf"))
        weights = torch.softmax(scores, dim=2)
        if self.training and self.attn_dropout > 0.0:
            weights = F.dropout(weights, self.attn_dropout)
        context = torch.bmm(weights.reshape(b * rows, n, h).transpose(1, 2), mem).view(b, rows, h, d)
        return context, weights.sum(dim=2)[..., None]


class RelativeTransformer(nn.Module):
    """Edge embedding MLP + a stack of relative layers; edges are updated in all but the last layer."""

    def __init__(
        self, dim: int, edge_in_dim: int, num_layers: int, num_heads: int, ff_dim: int, dropout: float
    ) -> None:
        super().__init__()
        self.edge_embed = mlp(edge_in_dim, dim, dim)
        self.layers = nn.ModuleList(
            RelativeAttentionLayer(dim, dim, num_heads, ff_dim, dropout, update_edge=i < num_layers - 1)
            for i in range(num_layers)
        )

    def forward(self, query: Tensor, key: Optional[Tensor], edge_input: Tensor, key_valid: Optional[Tensor]) -> Tensor:
        """query (B, Q, D); key (B, N, D), or None for self-attention among the queries (keys follow
        the queries' updates layer by layer); edge_input (B, Q, N, E); key_valid (B, N) bool."""
        b, q_len, n, _ = edge_input.shape
        blocks = row_blocks(b, q_len, n)
        edges = [self.edge_embed(edge_input[:, rows]) for rows in blocks]
        for layer in self.layers:
            query, edges = layer(query, query if key is None else key, edges, blocks, key_valid)
        return query
