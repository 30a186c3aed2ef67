"""Statistics of what the network sees, to compare recorded logs with procedural worlds.

Two levels: the source map (`map_source_stats`: lane lengths and stored point spacing, which the
feature extraction hides partly by cutting and resampling) and the network's inputs themselves
(`sample_stats`, over `PolarisSample`s built by `features.build_sample`, so every artefact that
reaches the network shows up here and nothing that does not). Plain numpy, no torch.
"""

from __future__ import annotations

from typing import Dict, List, Sequence

import numpy as np

from polaris_planner.contract import AgentType, MapElementType, PolarisSample, TrafficLightState
from polaris_planner.scene.polylines import arc_length
from polaris_planner.scene.schema import MapData

STATIONARY_SPEED = 0.2  # m/s: agents slower than this now count as standing
QUANTILES = (0.1, 0.5, 0.9)


def _quantiles(values: np.ndarray) -> List[float]:
    """p10, median, p90 (NaN for an empty set, so a missing quantity is visible, not zero)."""
    if values.size == 0:
        return [float("nan")] * len(QUANTILES)
    return [float(q) for q in np.quantile(values, QUANTILES)]


def _share(mask: np.ndarray) -> float:
    return float(mask.mean()) if mask.size else float("nan")


def map_source_stats(map_data: MapData) -> Dict[str, object]:
    """Lane and connector lengths and point spacing as stored, before the features cut and resample them."""
    lanes = list(map_data.lanes)
    lengths = np.array([arc_length(lane.centerline)[-1] for lane in lanes])
    spacing = np.concatenate([np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1) for lane in lanes]) if lanes else np.zeros(0)
    return {
        "lanes": len(lanes),
        "lane_length_m": _quantiles(lengths),
        "point_spacing_m": _quantiles(spacing),
        "speed_limit_known": _share(np.array([lane.speed_limit is not None for lane in lanes])),
        "light_controlled": _share(np.array([lane.traffic_light_controlled for lane in lanes])),
        "crosswalks": len(map_data.crosswalks),
    }


def _token_lengths(sample: PolarisSample) -> np.ndarray:
    points = sample.map_points_xy.astype(np.float64)
    steps = np.linalg.norm(np.diff(points, axis=1), axis=-1) * (sample.map_points_valid[:, 1:] & sample.map_points_valid[:, :-1])
    return steps.sum(axis=1)


def _jitter(sample: PolarisSample) -> np.ndarray:
    """|x_t - 2 x_{t-1} + x_{t-2}| (m) over three consecutive observed steps of the non-ego agents:
    10 Hz boxes of smooth motion give millimetres, detector noise centimetres."""
    xy = sample.agent_history_xy[1:].astype(np.float64)
    valid = sample.agent_history_valid[1:]
    both = valid[:, 2:] & valid[:, 1:-1] & valid[:, :-2]
    second = np.linalg.norm(xy[:, 2:] - 2.0 * xy[:, 1:-1] + xy[:, :-2], axis=-1)
    return second[both & sample.agent_valid[1:, None]]


def sample_stats(samples: Sequence[PolarisSample], max_segment_length: float) -> Dict[str, object]:
    """Per-frame counts and pooled distributions of the network's inputs over `samples`."""
    if not samples:
        raise ValueError("sample_stats needs at least one sample")
    tokens, lengths, lane_on_route, lane_known, lane_limit, connector_light, route_per_frame = [], [], [], [], [], [], []
    type_counts = {t.name.lower(): [] for t in MapElementType}
    agent_counts = {t.name.lower(): [] for t in AgentType}
    standing, history_valid, gaps, current_missing, jitter = [], [], [], [], []
    for sample in samples:
        valid = sample.map_valid
        tokens.append(int(valid.sum()))
        kind = sample.map_type[valid]
        for t in MapElementType:
            type_counts[t.name.lower()].append(int((kind == t).sum()))
        is_lane = valid & (sample.map_type != MapElementType.CROSSWALK)
        lengths.append(_token_lengths(sample)[is_lane])
        lane_on_route.append(sample.map_on_route[is_lane])
        route_per_frame.append(int(sample.map_on_route[is_lane].sum()))
        lane_known.append(sample.map_has_speed_limit[is_lane])
        lane_limit.append(sample.map_speed_limit[is_lane & sample.map_has_speed_limit])
        connector = valid & (sample.map_type == MapElementType.LANE_CONNECTOR)
        connector_light.append(sample.map_traffic_light[connector] != TrafficLightState.UNKNOWN)
        agents = sample.agent_valid.copy()
        agents[0] = False  # the ego
        types = sample.agent_type[agents]
        for t in AgentType:
            agent_counts[t.name.lower()].append(int((types == t).sum()))
        speed = np.linalg.norm(sample.agent_history_velocity[agents, -1], axis=-1)
        now = sample.agent_history_valid[agents, -1]
        standing.append((speed < STATIONARY_SPEED)[now])
        observed = sample.agent_history_valid[agents]
        history_valid.append(observed.reshape(-1))
        # a gap: unobserved steps between two observed ones (a track that vanished and came back)
        first = np.argmax(observed, axis=1)
        last = observed.shape[1] - 1 - np.argmax(observed[:, ::-1], axis=1)
        span = np.arange(observed.shape[1])[None]
        inside = (span >= first[:, None]) & (span <= last[:, None])
        gaps.append((inside & ~observed).any(axis=1))
        current_missing.append(~now)
        jitter.append(_jitter(sample))
    lengths_all = np.concatenate(lengths)
    return {
        "frames": len(samples),
        "map_tokens_per_frame": float(np.mean(tokens)),
        "map_tokens_by_type_per_frame": {k: float(np.mean(v)) for k, v in type_counts.items()},
        "lane_token_length_m": _quantiles(lengths_all),
        "lane_token_point_spacing_m": _quantiles(lengths_all / (sample.map_points_xy.shape[1] - 1)),
        "lane_tokens_at_max_length": _share(lengths_all >= 0.98 * max_segment_length),
        "lane_tokens_on_route": _share(np.concatenate(lane_on_route)),
        "on_route_tokens_per_frame": float(np.mean(route_per_frame)),
        "lane_tokens_with_speed_limit": _share(np.concatenate(lane_known)),
        "speed_limit_mps": _quantiles(np.concatenate(lane_limit)),
        "connector_tokens_with_light_state": _share(np.concatenate(connector_light)),
        "agents_per_frame": {k: float(np.mean(v)) for k, v in agent_counts.items()},
        "agents_standing_now": _share(np.concatenate(standing)),
        "agent_history_steps_observed": _share(np.concatenate(history_valid)),
        "agents_with_history_gap": _share(np.concatenate(gaps)),
        "agents_unobserved_now": _share(np.concatenate(current_missing)),
        "agent_jitter_m": _quantiles(np.concatenate(jitter)),
    }
