"""Hyperparameters of the Polaris network and its objective, with the paper's ablation switches.

Defaults are the paper's Argoverse 2 configuration (hidden 128, 8 heads, 3 encoder layers, 6 modes,
2 refinement stages, 5 s history, 6 s future); layer widths the paper does not state follow the
authors' release so that the parameter count (4,435,235 unidirectional) and state-dict layout match.
`PolarisConfig.nuplan()` and `PolarisConfig.argoverse2()` are the two presets; values marked "ours"
are not given by the paper for nuPlan and were chosen by this project.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Dict, Literal

from polaris_planner.time_sampling import AV2_FUTURE, AV2_HISTORY, FUTURE_STEPS, HISTORY_STEPS

Coordinates = Literal["polar", "cartesian"]
Attention = Literal["relative", "vanilla"]
LossCoordinates = Literal["polar", "cartesian", "both"]

_CHOICES: Dict[str, tuple] = {
    "coordinates": ("polar", "cartesian"),
    "relation_coordinates": ("polar", "cartesian"),
    "attention": ("relative", "vanilla"),
    "loss_coordinates": ("polar", "cartesian", "both"),
}

# Fields that shape training only (regularisation and objective), not the parameters or the inference
# output: a run that starts from a checkpoint's weights may set them anew.
TRAINING_FIELDS = ("dropout", "drop_path", "label_smoothing", "loss_coordinates")

# Switches that add a top-level part to a trained network without changing what it computes at first
# (the part's output starts at zero): a run that starts from a checkpoint's weights may turn them on,
# and the new part then trains from zero. Switch -> the part it adds.
GROWABLE_FIELDS: Dict[str, str] = {"route_light_query": "route_light"}

# The network's top-level parts in forward order (`Polaris`'s children): the units a run may train alone.
NETWORK_PARTS = ("agent_encoder", "map_encoder", "scene_encoder", "route_light", "decoder", "refinements", "agent_head")


@dataclass
class PolarisConfig:
    """Everything that shapes the network and the loss; checkpoints store it as a dict."""

    # --- widths (paper: hidden 128, GELU, LayerNorm, dropout 0.2) ---
    hidden_dim: int = 128
    num_heads: int = 8
    relative_ff_dim: int = 256  # feed-forward of the relative-embedding layers (paper: 256)
    decoder_ff_dim: int = 512  # feed-forward of the decoder's plain attention blocks (authors' release)
    head_hidden_dim: int = 256  # hidden width of the trajectory heads (authors' release)
    score_hidden_dim: int = 64  # hidden width of the mode-score heads (authors' release)
    agent_mlp_dim: int = 64  # agent step MLP 10 -> 64 -> hidden (authors' release)
    lane_point_dim: int = 128  # PointNet first layer width (authors' release)
    lane_pool_dim: int = 256  # PointNet pooled feature width (authors' release)
    dropout: float = 0.2
    drop_path: float = 0.2  # stochastic depth of the decoder blocks (authors' release)

    # --- sequence lengths and counts ---
    history_steps: int = AV2_HISTORY.num_steps  # Argoverse 2: 5 s at 10 Hz
    future_steps: int = AV2_FUTURE.num_steps  # Argoverse 2: 6 s at 10 Hz
    num_modes: int = 6
    num_agent_types: int = 4  # contract.AgentType
    num_map_types: int = 3  # contract.MapElementType
    num_traffic_light_states: int = 4  # contract.TrafficLightState

    # --- encoder ---
    encoder_layers: int = 3
    mamba_layers: int = 3
    mamba_d_state: int = 16
    mamba_d_conv: int = 4
    mamba_expand: int = 2
    bidirectional: bool = False  # the paper's 4.4M parameters are unidirectional
    map_attributes: bool = False  # embed on-route, speed limit, traffic light (the planner needs them; AV2 has none)
    speed_limit_scale: float = 30.0  # m/s that map to 1.0 in the speed-limit input (ours)
    # The state of the light that governs the ego's route ahead, and where its stop line lies, added to
    # the decoder's mode queries (ours; needs map_attributes). Without it the light reaches the plan only
    # through the map tokens, which no network trained here learnt to read (docs/planner.md).
    route_light_query: bool = False
    route_light_distance_scale: float = 50.0  # metres that map to 1.0 in the route-light input (ours)

    # --- decoder and refinement ---
    decoder_cross_blocks: int = 2
    decoder_self_blocks: int = 2
    refinement_stages: int = 2  # paper ablation: 0..3
    refinement_layers: int = 2  # relative layers per refinement stage
    refinement_self_blocks: int = 2
    # metres per unit of r and dr in the refinement's re-encoding of the previous stage's trajectory
    # (ours; 1.0 = raw metres as in the authors' release; its encoding then outweighs the mode feature
    # it is added to by 2.5-9x in a young network)
    refinement_distance_scale: float = 1.0

    # --- ablation switches (paper section "Ablation study") ---
    coordinates: Coordinates = "polar"  # representation of inputs and outputs
    relation_coordinates: Coordinates = "polar"  # representation of the pairwise relative edges
    attention: Attention = "relative"  # "vanilla": plain attention without pairwise edges
    motion_change_embedding: bool = True  # agent velocity / velocity-change inputs
    lane_change_embedding: bool = True  # second PointNet on adjacent lane-point differences
    loss_coordinates: LossCoordinates = "both"

    # --- objective ---
    label_smoothing: float = 0.2

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"PolarisConfig.{name} must be one of {allowed}, got {value!r}")
        positive = (
            "hidden_dim", "num_heads", "relative_ff_dim", "decoder_ff_dim", "head_hidden_dim",
            "score_hidden_dim", "agent_mlp_dim", "lane_point_dim", "lane_pool_dim", "history_steps",
            "future_steps", "num_modes", "num_agent_types", "num_map_types", "num_traffic_light_states",
            "mamba_layers", "mamba_d_state", "mamba_d_conv", "mamba_expand",
        )
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PolarisConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.hidden_dim % self.num_heads:
            raise ValueError(f"hidden_dim {self.hidden_dim} is not divisible by num_heads {self.num_heads}")
        for name in ("encoder_layers", "decoder_cross_blocks", "decoder_self_blocks", "refinement_self_blocks"):
            if getattr(self, name) < 0:
                raise ValueError(f"PolarisConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.refinement_stages <= 3:
            raise ValueError(f"refinement_stages must be in 0..3 (the paper's ablation), got {self.refinement_stages}")
        if self.refinement_stages and self.refinement_layers < 1:
            raise ValueError("refinement_layers must be >= 1 when refinement stages are used")
        for name in ("dropout", "drop_path", "label_smoothing"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"PolarisConfig.{name} must be in [0, 1), got {getattr(self, name)}")
        if self.speed_limit_scale <= 0:
            raise ValueError(f"speed_limit_scale must be > 0, got {self.speed_limit_scale}")
        if self.route_light_query and not self.map_attributes:
            raise ValueError("route_light_query reads the map's light and route attributes: it needs map_attributes")
        if self.route_light_distance_scale <= 0:
            raise ValueError(f"route_light_distance_scale must be > 0, got {self.route_light_distance_scale}")
        if self.refinement_distance_scale <= 0:
            raise ValueError(f"refinement_distance_scale must be > 0, got {self.refinement_distance_scale}")

    @property
    def num_stages(self) -> int:
        """Proposal plus refinement stages: each produces trajectories and scores and is trained."""
        return 1 + self.refinement_stages

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Dict[str, Any]) -> "PolarisConfig":
        """Inverse of `to_dict`; unknown keys are an error so that a stale checkpoint says so."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown PolarisConfig keys: {', '.join(unknown)}")
        return cls(**values)

    @classmethod
    def argoverse2(cls, **overrides: Any) -> "PolarisConfig":
        """The paper's Argoverse 2 setting: 5 s history (50 steps), 6 s future (60 steps)."""
        return cls(**{"history_steps": AV2_HISTORY.num_steps, "future_steps": AV2_FUTURE.num_steps, "map_attributes": False,
                      **overrides})

    @classmethod
    def nuplan(cls, **overrides: Any) -> "PolarisConfig":
        """Our nuPlan setting (the paper gives no nuPlan hyperparameters beyond the network's).

        history 21 steps = 2 s at 10 Hz plus the current step (ours); future 80 steps = nuPlan's 8 s
        planning horizon at 10 Hz (ours); map attributes on, since a planner must see the route, speed
        limits and traffic lights (ours); the route's light reaches the mode queries directly (ours).
        """
        return cls(**{"history_steps": HISTORY_STEPS + 1, "future_steps": FUTURE_STEPS, "map_attributes": True,
                      "route_light_query": True, **overrides})
