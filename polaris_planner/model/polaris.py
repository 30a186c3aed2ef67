"""The Polaris network: contract batch -> multi-modal ego/focal trajectories and agents' futures."""

from __future__ import annotations

import torch
import torch.nn as nn
from torch import Tensor

from polaris_planner.contract import ContractError, PolarisBatch
from polaris_planner.geometry.polar import cartesian_to_polar, polar_to_cartesian, wrap_angle
from polaris_planner.model.agent_encoder import AgentEncoder
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.decoder import AgentFutureHead, ProposalDecoder
from polaris_planner.model.inputs import (
    TokenGeometry,
    agent_step_features,
    map_change_features,
    map_point_features,
)
from polaris_planner.model.map_encoder import MapEncoder
from polaris_planner.model.outputs import PolarisOutput, StageOutput, top_mode
from polaris_planner.model.refinement import RefinementStage
from polaris_planner.model.route_light import RouteLightQuery
from polaris_planner.model.scene_encoder import SceneEncoder


class Polaris(nn.Module):
    """Agent encoder (MLP + Mamba) and map encoder (PointNets) -> scene encoder (relative-embedding
    transformer) -> proposal decoder -> refinement stages; plus a head for the other agents' futures,
    and (nuPlan) the route's light added to the decoder's mode queries.

    Reads only the `PolarisBatch` contract and converts its ego-frame Cartesian data to polar
    features itself (see `model.inputs`).
    """

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        self.config = config
        self.agent_encoder = AgentEncoder(config)
        self.map_encoder = MapEncoder(config)
        self.scene_encoder = SceneEncoder(config)
        self.route_light = RouteLightQuery(config) if config.route_light_query else None
        self.decoder = ProposalDecoder(config)
        self.refinements = nn.ModuleList(RefinementStage(config) for _ in range(config.refinement_stages))
        self.agent_head = AgentFutureHead(config)
        for name, module in self.named_modules():
            if not name.startswith(("agent_encoder.mamba", "route_light")):
                _init_weights(module)

    def forward(self, batch: PolarisBatch) -> PolarisOutput:
        self._check(batch)
        cfg = self.config
        geometry = TokenGeometry.from_batch(batch)
        agents = self.agent_encoder(
            agent_step_features(batch, cfg.coordinates, cfg.motion_change_embedding),
            batch.agent_history_valid,
            batch.agent_valid,
            batch.agent_type,
        )
        lanes = self.map_encoder(
            map_point_features(batch, cfg.coordinates),
            batch.map_points_valid,
            map_change_features(batch, cfg.coordinates) if cfg.lane_change_embedding else None,
            batch.map_type,
            batch.map_on_route,
            batch.map_speed_limit,
            batch.map_has_speed_limit,
            batch.map_traffic_light,
        )
        scene = self.scene_encoder(torch.cat([agents, lanes], dim=1), geometry)
        query_context = self.route_light(batch) if self.route_light is not None else None
        modes, trajectory, logits = self.decoder(scene, geometry.valid, query_context)
        stages = [self._stage(trajectory, logits)]
        for refinement in self.refinements:
            modes, trajectory, logits = refinement(modes, trajectory, scene, geometry)
            stages.append(self._stage(trajectory, logits))
        num_agents = agents.shape[1]
        others = self.agent_head(scene[:, 1:num_agents])
        others_polar, others_xy = self._both(others)
        best = top_mode(stages[-1])
        return PolarisOutput(
            stages=stages,
            agents_polar=torch.cat([best.polar[:, None], others_polar], dim=1),
            agents_cartesian=torch.cat([best.cartesian[:, None], others_xy], dim=1),
        )

    def reseed_refinement_stage(self, stage: int) -> None:
        """Overwrite refinement stage `stage` (1-based, as in the 'refine2' logs) with a copy of stage
        `stage - 1`. All stages share one architecture and refine the stage before them, so a live
        stage is a trained starting point for one whose head has died (training.head_health)."""
        count = len(self.refinements)
        if not 2 <= stage <= count:
            raise ValueError(
                f"reseeding copies refinement stage k - 1 into stage k, so k must be in 2..{count} for this "
                f"network's {count} refinement stage(s); got {stage}"
            )
        self.refinements[stage - 1].load_state_dict(self.refinements[stage - 2].state_dict())

    def _both(self, raw: Tensor) -> tuple[Tensor, Tensor]:
        """Raw head output in the configured coordinates -> (polar, Cartesian)."""
        if self.config.coordinates == "polar":
            polar = torch.stack([raw[..., 0], wrap_angle(raw[..., 1])], dim=-1)
            return polar, polar_to_cartesian(raw)
        return cartesian_to_polar(raw), raw

    def _stage(self, raw: Tensor, logits: Tensor) -> StageOutput:
        polar, xy = self._both(raw)
        return StageOutput(polar=polar, cartesian=xy, logits=logits)

    def _check(self, batch: PolarisBatch) -> None:
        steps = batch.agent_history_xy.shape[2]
        if steps != self.config.history_steps:
            raise ContractError(
                f"agent_history_xy has {steps} history steps, the model was configured for {self.config.history_steps}"
            )
        points = batch.map_points_xy.shape[2]
        if self.config.lane_change_embedding and points < 2:
            raise ContractError(f"map elements need >= 2 points for the lane-change input, got {points}")
        if batch.agent_valid.shape[1] < 1 or not bool(batch.agent_valid[:, 0].all()):
            raise ContractError("agent 0 (ego/focal) must exist in every sample (agent_valid[:, 0])")


def _init_weights(module: nn.Module) -> None:
    """Xavier-uniform linear weights and zero biases (the authors' choice). Not applied to the Mamba
    blocks, which keep their own initialisation (the selective scan's step sizes depend on it), nor to
    the route-light query, whose output starts at zero."""
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
