"""Route-light query: the light that governs the ego's route, given to the decoder's mode queries.

Map tokens carry every element's light state, yet networks trained on them plan the same at red and
at green (docs/planner.md): the light has to pass three scene-encoder layers and a cross-attention
before it can move the ego's plan. This part gives the state of the nearest light on the route ahead,
and where its stop line lies, a direct path into every mode query.
"""

from __future__ import annotations

import torch.nn as nn
from torch import Tensor

from polaris_planner.contract import PolarisBatch
from polaris_planner.model.blocks import mlp
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.inputs import route_light_dim, route_light_features


class RouteLightQuery(nn.Module):
    """Batch -> (B, D) addition to the mode queries. Its output layer starts at zero, so adding the
    part to a trained network changes nothing until it is trained (`config.GROWABLE_FIELDS`)."""

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        self.num_states = config.num_traffic_light_states
        self.distance_scale = config.route_light_distance_scale
        self.embed = mlp(route_light_dim(self.num_states), config.hidden_dim, config.hidden_dim)
        nn.init.xavier_uniform_(self.embed[0].weight)
        nn.init.zeros_(self.embed[0].bias)
        nn.init.zeros_(self.embed[2].weight)
        nn.init.zeros_(self.embed[2].bias)

    def forward(self, batch: PolarisBatch) -> Tensor:
        return self.embed(route_light_features(batch, self.num_states, self.distance_scale))
