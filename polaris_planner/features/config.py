"""Configuration of the feature extraction and of the training-time copycat counter-measures.

The paper gives no nuPlan feature hyperparameters; every default below is OUR choice (labelled), picked
to match the sizes used elsewhere in the project (ego + 32 agents x 21 steps, 80 map segments x 20 points).
`FeatureConfig` defines what a cached sample means, so caches and checkpoints record it;
`AugmentationConfig` is training-only and never part of a cache's identity.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Dict, Mapping

from polaris_planner.time_sampling import FUTURE_STEPS, HISTORY_STEPS


@dataclass(frozen=True)
class FeatureConfig:
    """What `build_sample` extracts from a snapshot."""

    history_steps: int = HISTORY_STEPS  # ours: 2 s at 10 Hz before the current step, so T = 21
    future_steps: int = FUTURE_STEPS  # 8 s at 10 Hz (nuPlan's planning horizon)
    max_agents: int = 32  # ours: nearest agents besides the ego, so A <= 33
    agent_radius: float = 100.0  # ours (m): agents farther than this from the ego are left out
    map_radius: float = 100.0  # ours (m): map elements whose polyline is farther than this are left out
    max_map_elements: int = 80  # ours: nearest map segments kept
    points_per_element: int = 20  # ours, as Argoverse 2 lane segments in the paper's code
    max_segment_length: float = 20.0  # ours (m): lanes are cut so that a segment's mid point is local
    fixed_size: bool = False  # pad A and M to their maxima (constant shapes) instead of leaving it to collate

    def __post_init__(self) -> None:
        for name in ("history_steps", "future_steps", "max_agents", "max_map_elements"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"FeatureConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.points_per_element < 2:
            raise ValueError(f"FeatureConfig.points_per_element must be >= 2, got {self.points_per_element}")
        for name in ("agent_radius", "map_radius", "max_segment_length"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"FeatureConfig.{name} must be > 0, got {getattr(self, name)}")

    @property
    def history_length(self) -> int:
        """Steps per history including the current one (the contract's T)."""
        return self.history_steps + 1

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "FeatureConfig":
        """Inverse of `to_dict`; unknown keys are an error so a stale cache cannot be misread."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown FeatureConfig keys: {', '.join(unknown)}")
        return cls(**dict(values))

    def differences(self, other: "FeatureConfig") -> Dict[str, tuple]:
        """Fields whose values differ, as name -> (self, other); used to explain cache mismatches."""
        mine, theirs = self.to_dict(), other.to_dict()
        return {k: (mine[k], theirs[k]) for k in mine if mine[k] != theirs[k]}


PERTURB_HISTORY_MODES = ("rigid", "drift")


@dataclass(frozen=True)
class AugmentationConfig:
    """Counter-measures against the copycat shortcut (an imitation planner extrapolating its own past).

    Off by default, and must stay off at inference. Both act on a finished sample, so a dataset can
    draw them afresh every epoch from cached features.
    """

    perturb_probability: float = 0.0  # chance of moving the ego's current state off the expert's
    max_position_offset: float = 1.0  # ours (m): uniform in [-max, max] along each ego axis
    max_heading_offset: float = 0.15  # ours (rad), about 8.6 degrees
    max_speed_fraction: float = 0.2  # ours: current velocity scaled by a factor in [1 - f, 1 + f]
    history_dropout_probability: float = 0.0  # chance of hiding the ego's past (current step kept)
    perturb_history: str = "rigid"  # "rigid": the ego's past moves with it; "drift": it bends into the offset

    def __post_init__(self) -> None:
        for name in ("perturb_probability", "history_dropout_probability"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"AugmentationConfig.{name} must lie in [0, 1], got {value}")
        for name in ("max_position_offset", "max_heading_offset", "max_speed_fraction"):
            if float(getattr(self, name)) < 0.0:
                raise ValueError(f"AugmentationConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.perturb_history not in PERTURB_HISTORY_MODES:
            raise ValueError(f"AugmentationConfig.perturb_history must be one of {PERTURB_HISTORY_MODES}, "
                             f"got {self.perturb_history!r}")
        if self.max_speed_fraction > 1.0:
            raise ValueError(f"AugmentationConfig.max_speed_fraction must be <= 1, got {self.max_speed_fraction}")

    @property
    def enabled(self) -> bool:
        return self.perturb_probability > 0.0 or self.history_dropout_probability > 0.0
