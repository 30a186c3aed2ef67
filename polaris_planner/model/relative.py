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
At CPU inference the compiled kernels go further, one query row at a time: its edge embedding (first
layer), products, memories, attention and edge update run in cache, and the updated edges are written
over the old ones.
Parameter names and shapes are those of a plain implementation (`proj_memory.0`, `multihead_attn.*`).
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.kernels import derived_weights, fused_inference, gelu, linear
from polaris_planner.model.blocks import Linear, mlp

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
        self.linear1 = Linear(dim, ff_dim)
        self.linear2 = Linear(ff_dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)
        self.attn_dropout = dropout

    def forward(
        self, query: Tensor, key: Tensor, edges: List[Tensor], blocks: List[slice], key_valid: Optional[Tensor],
        edge_embed: Optional[nn.Sequential] = None,
    ) -> Tuple[Tensor, List[Tensor]]:
        """query (B, Q, D), key (B, N, D), edges: blocks (B, rows, N, E) matching `blocks`; with
        `edge_embed` (the transformer's edge MLP, for its first layer) the blocks are the edge inputs
        (B, rows, N, C), which the layer embeds first.

        Returns updated queries (B, Q, D) and the updated edge blocks (the inputs when not updating). At
        CPU inference the edges are embedded row by row inside the kernel pass, and the updated edges
        are written over the input blocks, which are then returned.
        """
        b, q_len, d = query.shape
        h, dh = self.num_heads, d // self.num_heads
        memory_linear = self.proj_memory[0]
        e = self.edge_dim
        key_term = linear(key, memory_linear.weight[:, e:e + d])  # (B, N, D), once per token
        query_term = linear(query, memory_linear.weight[:, e + d:], memory_linear.bias)  # (B, Q, D)
        w_q, w_k, w_v = self.multihead_attn.in_proj_weight.chunk(3, dim=0)
        b_q, _, b_v = self.multihead_attn.in_proj_bias.chunk(3, dim=0)
        q = linear(query, w_q, b_q).view(b * q_len, h, dh) * (1.0 / math.sqrt(dh))
        # Key projection folded into the query: per-head queries in memory space (B, Q, H, D), as one
        # batched product over the heads (cheaper to issue than the einsum at these sizes).
        q_mem = torch.bmm(q.transpose(0, 1), w_k.view(h, dh, d)).transpose(0, 1).reshape(b, q_len, h, d)
        kernels = fused_inference(query, key, *edges)
        if kernels is None:
            if edge_embed is not None:
                edges = [edge_embed(edge_input) for edge_input in edges]
            contexts, weight_sums, edges = self._pair_blocks(edges, blocks, key_term, query_term, q_mem, key_valid)
        else:
            contexts, weight_sums, edges = self._pair_blocks_fused(kernels, edges, blocks, key_term, query_term,
                                                                   q_mem, key_valid, edge_embed)
        # Value projection after the weighted sum (exact: it is linear); its bias scales with the
        # total weight, which is 1 except under attention dropout.
        context = torch.cat(contexts, dim=1).view(b * q_len, h, d).transpose(0, 1)
        values = torch.bmm(context, w_v.view(h, dh, d).transpose(1, 2)).transpose(0, 1).reshape(b, q_len, h, dh)
        values = values + b_v.view(h, dh) * torch.cat(weight_sums, dim=1)
        out_proj = self.multihead_attn.out_proj
        attended = linear(values.reshape(b, q_len, d), out_proj.weight, out_proj.bias)
        x = self.norm2(query + self.dropout(attended))
        x = self.norm3(x + self.dropout(self.linear2(self.dropout(gelu(self.linear1(x))))))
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

    def _pair_blocks_fused(
        self, kernels: Any, edges: List[Tensor], blocks: List[slice], key_term: Tensor, query_term: Tensor,
        q_mem: Tensor, key_valid: Optional[Tensor], edge_embed: Optional[nn.Sequential],
    ) -> Tuple[List[Tensor], List[Tensor], List[Tensor]]:
        """`_pair_blocks` for inference in one kernel pass per block (`relative_layer_rows_`): each query
        row's edge embedding (with `edge_embed`), products, memories, attention and edge update run
        while the row is in cache, and the updated edges are written over the old ones."""
        valid = key_term.new_ones(key_term.shape[:2], dtype=torch.bool) if key_valid is None else key_valid.contiguous()
        memory_norm = self.proj_memory[1]
        memory_weight_t, update_weight_t = derived_weights(self, self._transposed_pair_weights)
        update: Tuple[Any, ...] = (None, None, None, None, 0.0, None, None, 0.0)
        if self.update_edge:
            norm = self.proj_edge[1]
            update = (update_weight_t, self.proj_edge[0].bias, norm.weight, norm.bias, norm.eps,
                      self.norm_edge.weight, self.norm_edge.bias, self.norm_edge.eps)
        embed: Tuple[Any, ...] = ()
        if edge_embed is not None:
            first, last = edge_embed[0], edge_embed[2]
            first_t, last_t = derived_weights(
                edge_embed, lambda: (first.weight.t().contiguous(), last.weight.t().contiguous())
            )
            embed = (first_t, first.bias, last_t, last.bias)
        key_term = key_term.contiguous()
        contexts, weight_sums, out_edges = [], [], []
        for rows, edge in zip(blocks, edges):
            edge_input = None
            if embed:
                edge_input, edge = edge.contiguous(), edge.new_empty(edge.shape[:-1] + (self.edge_dim,))
            context, weight_sum = kernels.relative_layer_rows_(
                edge, memory_weight_t, key_term, query_term[:, rows].contiguous(), memory_norm.weight,
                memory_norm.bias, memory_norm.eps, q_mem[:, rows].contiguous(), valid, *update, edge_input, *embed,
            )
            contexts.append(context)
            weight_sums.append(weight_sum)
            out_edges.append(edge)
        return contexts, weight_sums, out_edges

    def _transposed_pair_weights(self) -> Tuple[Tensor, Optional[Tensor]]:
        """The edge projection's and edge update's weights as the kernels' products take them."""
        memory_weight_t = self.proj_memory[0].weight[:, :self.edge_dim].t().contiguous()
        return memory_weight_t, (self.proj_edge[0].weight.t().contiguous() if self.update_edge else None)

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
        edges = [edge_input[:, rows] for rows in blocks]  # embedded by the first layer
        for index, layer in enumerate(self.layers):
            query, edges = layer(query, query if key is None else key, edges, blocks, key_valid,
                                 edge_embed=self.edge_embed if index == 0 else None)
        return query
