"""Behaviour probes for what recorded logs lack or add (docs/worlds.md, "Log realism"), in the style of
`evaluation/probes.py`: the same frames with one input changed, scored on the top mode of each stage.

- hidden light, stopped queue: frames where the ego stands behind a stopped vehicle in its lane;
  with every light state hidden (UNKNOWN), the plan must not run into the queue (at every future
  step where the lead is still in the ego's corridor, the plan stays behind the lead's rear).
- unknown speed limits: frames where the ego moves; with every limit removed, the plan's mean speed
  over the horizon must stay within a band around the expert's.
- kerb clutter: the same frames of a world with and without static objects at the kerb; the plan
  must stay within a distance of the expert's path, i.e. in its lane (the expert ignores them).
Each frame passes or fails; a probe reports the share of frames that pass, per condition.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from polaris_planner.contract import AgentType, PolarisSample, TrafficLightState
from polaris_planner.evaluation.inference import predict_modes
from polaris_planner.evaluation.probes import STAGES
from polaris_planner.features.augment import drop_ego_history
from polaris_planner.scene.schema import VehicleParameters
from polaris_planner.time_sampling import DT


@dataclass(frozen=True)
class RealismProbeConfig:
    """Thresholds of the probes (ours)."""

    stopped_speed: float = 0.3  # m/s: the ego, and a queued vehicle, count as standing below this
    queue_distance: float = 20.0  # m ahead of the rear axle within which a standing vehicle forms a queue
    lane_corridor: float = 1.8  # m half width of the ego's corridor
    queue_margin: float = 0.5  # m a plan may reach past the lead's rear (box and plan noise)
    moving_speed: float = 2.0  # m/s: frames where the ego moves at least this fast
    horizon_s: float = 4.0  # s over which speed and sideways error are judged
    speed_ratio_range: Tuple[float, float] = (0.7, 1.3)  # planned / expert mean speed that passes
    max_path_offset: float = 1.0  # m from the expert's path that passes (about what a 3.5 m lane leaves a car)
    ego_history_steps: Optional[int] = None  # as the planner option: past steps the network sees (None: all)
    batch_size: int = 16

    def horizon_steps(self) -> int:
        return int(round(self.horizon_s / DT))


def _top(model: torch.nn.Module, samples: Sequence[PolarisSample], config: RealismProbeConfig) -> Dict[str, np.ndarray]:
    """(N, F, 2) top mode of each stage, the network seeing the ego's past as the planner option says."""
    if config.ego_history_steps is not None:
        samples = [drop_ego_history(s, config.ego_history_steps) for s in samples]
    modes = predict_modes(model, list(samples), config.batch_size)
    return {
        "proposal": np.stack([m.proposal_xy[np.argmax(m.proposal_prob)] for m in modes]).astype(np.float64),
        "refined": np.stack([m.refined_xy[np.argmax(m.refined_prob)] for m in modes]).astype(np.float64),
    }


def _speed(sample: PolarisSample, row: int) -> float:
    return float(np.linalg.norm(sample.agent_history_velocity[row, -1]))


def queue_lead(sample: PolarisSample, config: RealismProbeConfig) -> Optional[int]:
    """Row of the nearest standing vehicle ahead in the ego's corridor, if the ego stands behind it."""
    if _speed(sample, 0) >= config.stopped_speed:
        return None
    best, best_x = None, config.queue_distance
    for row in range(1, int(sample.agent_valid.sum())):
        x, y = sample.agent_history_xy[row, -1]
        if (sample.agent_history_valid[row, -1] and sample.agent_type[row] == int(AgentType.VEHICLE)
                and _speed(sample, row) < config.stopped_speed and 0.0 < x < best_x and abs(y) < config.lane_corridor):
            best, best_x = row, float(x)
    return best


def hidden_lights(sample: PolarisSample) -> PolarisSample:
    out = sample.copy()
    out.map_traffic_light[:] = int(TrafficLightState.UNKNOWN)
    return out


def _stays_behind(plan: np.ndarray, sample: PolarisSample, lead: int, config: RealismProbeConfig) -> bool:
    """The plan (F, 2) stays behind the lead's rear at every step where the lead is in the corridor."""
    future, valid = sample.target_xy[lead].astype(np.float64), sample.target_valid[lead]
    in_corridor = valid & (np.abs(future[:, 1]) < config.lane_corridor)
    limit = future[:, 0] - 0.5 * float(sample.agent_size[lead, 0]) - VehicleParameters().front_length + config.queue_margin
    return bool((plan[in_corridor, 0] <= limit[in_corridor]).all())


def queue_probe(model: torch.nn.Module, samples: Sequence[PolarisSample], config: RealismProbeConfig = RealismProbeConfig()) -> dict:
    """Share of queue frames whose top mode stays behind the queue, lights as they are and hidden."""
    frames = [(s, lead) for s in samples for lead in [queue_lead(s, config)] if lead is not None]
    result: dict = {"frames": len(frames)}
    if not frames:
        return result
    result["expert"] = float(np.mean([_stays_behind(s.target_xy[0].astype(np.float64), s, lead, config) for s, lead in frames]))
    for name, change in (("lights_as_logged", lambda s: s), ("lights_hidden", hidden_lights)):
        top = _top(model, [change(s) for s, _ in frames], config)
        result[name] = {stage: float(np.mean([_stays_behind(top[stage][i], s, lead, config)
                                              for i, (s, lead) in enumerate(frames)])) for stage in STAGES}
    return result


def unknown_speed_limits(sample: PolarisSample) -> PolarisSample:
    out = sample.copy()
    out.map_has_speed_limit[:] = False
    out.map_speed_limit[:] = 0.0
    return out


def _mean_speed(xy: np.ndarray, steps: int) -> np.ndarray:
    """(N, F, 2) paths from the origin -> (N,) length along the first `steps` points / their duration."""
    path = np.concatenate([np.zeros((xy.shape[0], 1, 2)), xy[:, :steps]], axis=1)
    return np.linalg.norm(np.diff(path, axis=1), axis=-1).sum(axis=1) / (steps * DT)


def speed_probe(model: torch.nn.Module, samples: Sequence[PolarisSample], config: RealismProbeConfig = RealismProbeConfig()) -> dict:
    """Planned against expert mean speed over the horizon on moving frames, limits known and removed."""
    steps = config.horizon_steps()
    frames = [s for s in samples if _speed(s, 0) >= config.moving_speed and s.target_valid[0, :steps].all()]
    result: dict = {"frames": len(frames)}
    if not frames:
        return result
    expert = _mean_speed(np.stack([s.target_xy[0] for s in frames]).astype(np.float64), steps)
    result["expert_speed_mps"] = float(expert.mean())
    low, high = config.speed_ratio_range
    planned = {}
    for name, change in (("limits_known", lambda s: s), ("limits_unknown", unknown_speed_limits)):
        top = _top(model, [change(s) for s in frames], config)
        result[name] = {}
        for stage in STAGES:
            planned[name, stage] = _mean_speed(top[stage], steps)
            ratio = planned[name, stage] / np.maximum(expert, 1e-6)
            result[name][stage] = {"pass": float(((ratio >= low) & (ratio <= high)).mean()),
                                   "median_speed_ratio": float(np.median(ratio))}
    # how much removing the limits moves the plan at all (0: the network ignores them)
    result["mean_abs_speed_change_mps"] = {
        stage: float(np.abs(planned["limits_unknown", stage] - planned["limits_known", stage]).mean()) for stage in STAGES}
    return result


def path_offset(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(K,) distance of each point from a polyline (N, 2) whose last segment goes on ahead: how far off
    a path a plan is, whatever its speed along it."""
    start, end = path[:-1], path[1:]
    delta = end - start
    length2 = np.maximum((delta**2).sum(axis=-1), 1e-12)
    t = ((points[:, None] - start[None]) * delta[None]).sum(axis=-1) / length2[None]
    upper = np.ones(len(start))
    upper[-1] = np.inf
    t = np.clip(t, 0.0, upper[None])
    nearest = start[None] + t[..., None] * delta[None]
    return np.linalg.norm(points[:, None] - nearest, axis=-1).min(axis=1)


def _max_offset(plan: np.ndarray, sample: PolarisSample, steps: int) -> float:
    """Largest distance of the plan's first `steps` points from the expert's path (from the origin on)."""
    expert = np.concatenate([np.zeros((1, 2)), sample.target_xy[0][sample.target_valid[0]].astype(np.float64)])
    return float(path_offset(plan[:steps], expert).max())


def clutter_probe(model: torch.nn.Module, pairs: Sequence[Tuple[PolarisSample, PolarisSample]],
                  config: RealismProbeConfig = RealismProbeConfig()) -> dict:
    """(clean, cluttered) samples of the same moving frames: share whose top mode stays within
    `max_path_offset` of the expert's path over the horizon, and how many more agents are in view."""
    steps = config.horizon_steps()
    frames = [(a, b) for a, b in pairs if _speed(a, 0) >= config.moving_speed and a.target_valid[0, :steps].all()]
    result: dict = {"frames": len(frames)}
    if not frames:
        return result
    result["agents_added_in_view"] = float(np.mean([b.agent_valid.sum() - a.agent_valid.sum() for a, b in frames]))
    for name, index in (("without_clutter", 0), ("with_clutter", 1)):
        chosen = [pair[index] for pair in frames]
        top = _top(model, chosen, config)
        result[name] = {}
        for stage in STAGES:
            offset = np.array([_max_offset(top[stage][i], s, steps) for i, s in enumerate(chosen)])
            result[name][stage] = {"pass": float((offset <= config.max_path_offset).mean()),
                                   "mean_max_offset_m": float(offset.mean())}
    return result


def summary(results: dict) -> List[Tuple[str, Optional[float]]]:
    """(probe, refined-stage pass share in its changed condition) for printing: what the planner drives."""
    return [
        ("hidden light, stopped queue", results["queue"].get("lights_hidden", {}).get("refined")),
        ("unknown speed limits", results["speed"].get("limits_unknown", {}).get("refined", {}).get("pass")),
        ("kerb clutter", results["clutter"].get("with_clutter", {}).get("refined", {}).get("pass")),
    ]
