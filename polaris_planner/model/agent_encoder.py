"""Agent encoder: per-step motion states -> MLP -> Mamba over the history -> one token per agent."""

from __future__ import annotations

import torch
import torch.nn as nn
from torch import Tensor

from polaris_planner.model.blocks import mlp
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.inputs import agent_step_dim
from polaris_planner.model.mamba import MambaEncoder


class AgentEncoder(nn.Module):
    """(B, A, T, C) step features + masks -> (B, A, D) agent tokens (zeros for padded agents).

    Only agents that exist are run through the sequence model (padding costs nothing and cannot leak);
    the token is the output at each agent's last valid history step, plus its type embedding.
    """

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        d = config.hidden_dim
        in_dim = agent_step_dim(config.coordinates, config.motion_change_embedding)
        self.step_embed = mlp(in_dim, config.agent_mlp_dim, d)
        self.mamba = MambaEncoder(
            d,
            num_layers=config.mamba_layers,
            d_state=config.mamba_d_state,
            d_conv=config.mamba_d_conv,
            expand=config.mamba_expand,
            bidirectional=config.bidirectional,
        )
        self.type_embed = nn.Parameter(torch.empty(config.num_agent_types, d))
        nn.init.normal_(self.type_embed, std=0.02)

    def forward(self, steps: Tensor, step_valid: Tensor, agent_valid: Tensor, agent_type: Tensor) -> Tensor:
        b, a, t, _ = steps.shape
        flat_valid = agent_valid.reshape(b * a)
        x = self.step_embed(steps.reshape(b * a, t, -1)[flat_valid])
        valid = step_valid.reshape(b * a, t)[flat_valid]
        # Last valid step of each sequence (the current step when the agent is observed now).
        steps_idx = torch.arange(t, device=x.device).expand_as(valid)
        last = torch.where(valid, steps_idx, 0).amax(dim=1)
        tokens = self.mamba(x, valid, steps=last)
        out = tokens.new_zeros(b * a, tokens.shape[-1])
        out[flat_valid] = tokens
        out = out.view(b, a, -1)
        return out + self.type_embed[agent_type] * agent_valid[..., None]
