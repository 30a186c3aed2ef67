"""Polar relationship refinement: re-encode the previous stage's trajectories and let each mode's
endpoint relate to every scene token through relative-embedding layers; output new absolute ones."""

from __future__ import annotations

from typing import Tuple

import torch
import torch.nn as nn
from torch import Tensor

from polaris_planner.geometry.polar import cartesian_to_polar, polar_to_cartesian
from polaris_planner.model.blocks import mlp
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.decoder import TrajectoryHead, attention_blocks
from polaris_planner.model.inputs import TokenGeometry, pair_edges, relation_dim
from polaris_planner.model.relative import RelativeTransformer


def trajectory_step_features(trajectory: Tensor, coordinates: str, distance_scale: float = 1.0) -> Tensor:
    """(B, K, F, 2) trajectory -> (B, K, F * C) per-step re-encoding input (step -1 is the origin).

    Polar: (r, dr, cos theta, sin theta, cos dtheta, sin dtheta); Cartesian: (x, y, dx, dy); distances
    (r, dr, x, y, dx, dy) divided by `distance_scale` metres.
    """
    previous = torch.cat([torch.zeros_like(trajectory[..., :1, :]), trajectory[..., :-1, :]], dim=-2)
    delta = trajectory - previous
    if coordinates == "polar":
        r, theta, dtheta = trajectory[..., 0], trajectory[..., 1], delta[..., 1]
        parts = [r / distance_scale, delta[..., 0] / distance_scale, torch.cos(theta), torch.sin(theta),
                 torch.cos(dtheta), torch.sin(dtheta)]
        features = torch.stack(parts, dim=-1)
    else:
        features = torch.cat([trajectory, delta], dim=-1) / distance_scale
    return features.flatten(-2)


def step_feature_dim(coordinates: str) -> int:
    return 6 if coordinates == "polar" else 4


def endpoint_geometry(trajectory: Tensor, coordinates: str) -> TokenGeometry:
    """Each mode's last point as a keypoint; its heading is its polar angle (the paper's choice)."""
    end = trajectory[..., -1, :]
    if coordinates == "polar":
        polar, xy = end, polar_to_cartesian(end)
    else:
        polar, xy = cartesian_to_polar(end), end
    valid = torch.ones(end.shape[:-1], dtype=torch.bool, device=end.device)
    return TokenGeometry(xy=xy, polar=polar, heading=polar[..., 1], valid=valid)


class RefinementStage(nn.Module):
    """One refinement: (previous mode features, previous trajectories) -> refined ones and scores."""

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        self.config = config
        d = config.hidden_dim
        self.re_input = mlp(step_feature_dim(config.coordinates) * config.future_steps, config.head_hidden_dim, d)
        if config.attention == "relative":
            self.relative = RelativeTransformer(
                d, relation_dim(config.relation_coordinates), config.refinement_layers, config.num_heads,
                config.relative_ff_dim, config.dropout,
            )
        else:
            self.cross_blocks = attention_blocks(config, config.refinement_layers)
        self.self_blocks = attention_blocks(config, config.refinement_self_blocks)
        self.head = TrajectoryHead(config)

    def forward(
        self, modes: Tensor, previous: Tensor, scene: Tensor, geometry: TokenGeometry
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """modes (B, K, D), previous (B, K, F, 2) in output coordinates, scene (B, N, D)."""
        coords = self.config.coordinates
        previous = previous.detach()  # each stage learns to refine, not to move the stage before it
        step_features = trajectory_step_features(previous, coords, self.config.refinement_distance_scale)
        modes = modes + self.re_input(step_features)
        if self.config.attention == "relative":
            edges = pair_edges(self.config.relation_coordinates, endpoint_geometry(previous, coords), geometry)
            modes = self.relative(modes, scene, edges, geometry.valid)
        else:
            for block in self.cross_blocks:
                modes = block(modes, scene, geometry.valid)
        for block in self.self_blocks:
            modes = block(modes)
        trajectory, logits = self.head(modes)
        return modes, trajectory, logits
