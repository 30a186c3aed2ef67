"""Trajectory decoding: mode queries attend to the scene; heads give per-step coordinates and scores."""

from __future__ import annotations

from typing import Optional, Tuple

import torch
import torch.nn as nn
from torch import Tensor

from polaris_planner.model.blocks import AttentionBlock, mlp
from polaris_planner.model.config import PolarisConfig


class TrajectoryHead(nn.Module):
    """Mode features (B, K, D) -> trajectories (B, K, F, 2) and score logits (B, K).

    One MLP per output coordinate (r and theta in the polar setting, x and y in the Cartesian
    ablation): absolute positions in the scene frame for every future step.
    """

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        d, f = config.hidden_dim, config.future_steps
        self.coordinate_heads = nn.ModuleList(mlp(d, config.head_hidden_dim, f) for _ in range(2))
        self.score = mlp(d, config.score_hidden_dim, 1)

    def forward(self, modes: Tensor) -> Tuple[Tensor, Tensor]:
        trajectory = torch.stack([head(modes) for head in self.coordinate_heads], dim=-1)
        return trajectory, self.score(modes).squeeze(-1)


def attention_blocks(config: PolarisConfig, count: int) -> nn.ModuleList:
    """`count` plain pre-norm attention blocks of the decoder's width."""
    return nn.ModuleList(
        AttentionBlock(config.hidden_dim, config.num_heads, config.decoder_ff_dim, config.dropout, config.drop_path)
        for _ in range(count)
    )


class ProposalDecoder(nn.Module):
    """Ego/focal token + K learned mode embeddings -> cross-attention to the scene -> self-attention
    among modes -> proposal trajectories and scores."""

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        self.mode_embed = nn.Embedding(config.num_modes, config.hidden_dim)
        self.cross_blocks = attention_blocks(config, config.decoder_cross_blocks)
        self.self_blocks = attention_blocks(config, config.decoder_self_blocks)
        self.head = TrajectoryHead(config)

    def forward(
        self, scene: Tensor, scene_valid: Tensor, query_context: Optional[Tensor] = None
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """scene (B, N, D) with token 0 the ego/focal agent, optional (B, D) context added to every mode
        query (the route light) -> (mode features, trajectories, logits)."""
        modes = scene[:, :1] + self.mode_embed.weight[None]
        if query_context is not None:
            modes = modes + query_context[:, None]
        for block in self.cross_blocks:
            modes = block(modes, scene, scene_valid)
        for block in self.self_blocks:
            modes = block(modes)
        trajectory, logits = self.head(modes)
        return modes, trajectory, logits


class AgentFutureHead(nn.Module):
    """Single-mode futures of the other agents from their scene tokens: (B, A, D) -> (B, A, F, 2)."""

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        self.future_steps = config.future_steps
        self.mlp = mlp(config.hidden_dim, config.head_hidden_dim, 2 * config.future_steps)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.mlp(tokens).view(*tokens.shape[:-1], self.future_steps, 2)
