"""Counterfactual probes: what a trained network's top mode does when one input is changed.

Open-loop averages are dominated by frames that drive straight on, and they always feed the network
the expert's past. Closed loop depends on two behaviours they hide (docs/experiments.md), probed here on
the same frames with one input changed at a time:
- light response: at frames where the ego stands before a red light on its route, how far the top
  mode gets from where the ego stands, as the frame is and with every red light turned green. A
  network that reads the lights plans further on green; one that ignores them plans the same, and in
  closed loop waits for a cue it never gets (or copies the start from its own past).
- drift response: the top mode's sideways distance from the expert's path when the ego's current
  pose is moved off it, with the ego's past moved rigidly or drifting into the offset
  (`features.augment.perturb_ego`). A network that recovers stays near the path it was moved off;
  one that extrapolates its past follows the offset heading.
Each probe scores the proposal (first stage) and the refined modes (last stage, what the planner
drives).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from polaris_planner.contract import PolarisSample, TrafficLightState
from polaris_planner.evaluation.inference import predict_modes
from polaris_planner.features.augment import drop_ego_history, perturb_ego
from polaris_planner.model.inputs import standing_route_light
from polaris_planner.time_sampling import DT

STAGES = ("proposal", "refined")


@dataclass(frozen=True)
class ProbeConfig:
    """Horizons and offsets of the probes (ours)."""

    horizons_s: Tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)
    stopped_speed: float = 0.3  # m/s: the ego counts as standing below this
    offset_m: float = 1.0  # sideways offset of the drift probe
    offset_rad: float = 0.1  # heading offset of the drift probe
    ego_history_steps: Optional[int] = None  # as the planner option: past steps the network sees (None: all)
    batch_size: int = 16

    def __post_init__(self) -> None:
        if not self.horizons_s or min(self.horizons_s) < DT:
            raise ValueError(f"horizons_s must be non-empty and each >= {DT} s, got {self.horizons_s}")
        if self.ego_history_steps is not None and self.ego_history_steps < 0:
            raise ValueError(f"ego_history_steps must be >= 0 or None, got {self.ego_history_steps}")

    def horizon_steps(self, future_steps: int) -> List[int]:
        """Future indices of the horizons; a clear error for one beyond the future."""
        steps = [int(round(h / DT)) - 1 for h in self.horizons_s]
        if max(steps) >= future_steps:
            raise ValueError(f"horizon {max(self.horizons_s)} s lies beyond the {future_steps * DT:.1f} s future")
        return steps


def with_lights(sample: PolarisSample, old: TrafficLightState, new: TrafficLightState) -> PolarisSample:
    """A copy of the sample with every map element whose light is `old` set to `new`."""
    out = sample.copy()
    out.map_traffic_light[(sample.map_traffic_light == int(old)) & sample.map_valid] = int(new)
    return out


def stands_at_red(sample: PolarisSample, stopped_speed: float) -> bool:
    """The ego stands (current speed below `stopped_speed`) and the light that governs its route ahead
    is red, as the network's route-light query reads it (`model.inputs.standing_route_light`)."""
    return standing_route_light(sample, stopped_speed) == TrafficLightState.RED


def distance_from_start(xy: np.ndarray) -> np.ndarray:
    """(..., F, 2) ego-frame paths -> (..., F) straight-line distance of each point from where the ego
    stands; unlike the length along the path, the small jitter of a standing plan does not add up."""
    return np.linalg.norm(xy, axis=-1)


def sideways_error(xy: np.ndarray, expert_xy: np.ndarray, expert_heading: np.ndarray) -> np.ndarray:
    """(..., F) distance of each point from the expert's point at the same time, across the expert's
    heading there: how far off the expert's path a plan has gone sideways."""
    normal = np.stack([-np.sin(expert_heading), np.cos(expert_heading)], axis=-1)
    return np.abs(((xy - expert_xy) * normal).sum(axis=-1))


def _mean_per_horizon(values: np.ndarray, valid: np.ndarray) -> List[float]:
    """(N, H) values -> per horizon the mean over the samples whose expert future is observed there."""
    return [float(values[valid[:, k], k].mean()) if valid[:, k].any() else float("nan") for k in range(values.shape[1])]


def _network_view(samples: Sequence[PolarisSample], config: ProbeConfig) -> List[PolarisSample]:
    if config.ego_history_steps is None:
        return list(samples)
    return [drop_ego_history(s, config.ego_history_steps) for s in samples]


def _top_modes(model: torch.nn.Module, samples: Sequence[PolarisSample], config: ProbeConfig) -> Dict[str, np.ndarray]:
    """(N, F, 2) top mode of the proposal and of the last stage per sample."""
    modes = predict_modes(model, _network_view(samples, config), config.batch_size)
    return {
        "proposal": np.stack([m.proposal_xy[np.argmax(m.proposal_prob)] for m in modes]),
        "refined": np.stack([m.refined_xy[np.argmax(m.refined_prob)] for m in modes]),
    }


def light_response(model: torch.nn.Module, samples: Sequence[PolarisSample], config: ProbeConfig = ProbeConfig()) -> dict:
    """Distance from the start of the expert and of each stage's top mode at each horizon, averaged over
    the samples where the ego stands at a red light, as they are ("red") and with red turned green."""
    stopped = [s for s in samples if stands_at_red(s, config.stopped_speed)]
    result: dict = {"frames": len(stopped), "horizons_s": list(config.horizons_s)}
    if not stopped:
        return result
    steps = config.horizon_steps(stopped[0].target_xy.shape[1])
    expert = distance_from_start(np.stack([s.target_xy[0] for s in stopped]).astype(np.float64))
    result["expert"] = _mean_per_horizon(expert[:, steps], np.stack([s.target_valid[0] for s in stopped])[:, steps])
    conditions = {"red": stopped, "red_to_green": [with_lights(s, TrafficLightState.RED, TrafficLightState.GREEN)
                                                   for s in stopped]}
    for name, condition in conditions.items():
        top = _top_modes(model, condition, config)
        result[name] = {stage: distance_from_start(top[stage].astype(np.float64))[:, steps].mean(axis=0).tolist()
                        for stage in STAGES}
    return result


def drift_response(model: torch.nn.Module, samples: Sequence[PolarisSample], config: ProbeConfig = ProbeConfig()) -> dict:
    """Sideways error of each stage's top mode from the expert's path at each horizon, averaged over
    the samples: as they are, turned by `offset_rad`, and moved `offset_m` left and turned with the
    past moved rigidly ("shifted_rigid") or drifting into the offset ("shifted_drift")."""
    result: dict = {"frames": len(samples), "horizons_s": list(config.horizons_s)}
    if not samples:
        return result
    steps = config.horizon_steps(samples[0].target_xy.shape[1])
    dy, dyaw = config.offset_m, config.offset_rad
    conditions = {
        "as_is": list(samples),
        "turned": [perturb_ego(s, 0.0, 0.0, dyaw, 1.0) for s in samples],
        "shifted_rigid": [perturb_ego(s, 0.0, dy, dyaw, 1.0, "rigid") for s in samples],
        "shifted_drift": [perturb_ego(s, 0.0, dy, dyaw, 1.0, "drift") for s in samples],
    }
    for name, condition in conditions.items():
        top = _top_modes(model, condition, config)
        expert_xy = np.stack([s.target_xy[0] for s in condition]).astype(np.float64)
        expert_heading = np.stack([s.target_heading[0] for s in condition]).astype(np.float64)
        valid = np.stack([s.target_valid[0] for s in condition])[:, steps]
        result[name] = {}
        for stage in STAGES:
            error = sideways_error(top[stage].astype(np.float64), expert_xy, expert_heading)[:, steps]
            result[name][stage] = _mean_per_horizon(error, valid)
    return result
