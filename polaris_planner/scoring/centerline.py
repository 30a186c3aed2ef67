"""Route-following candidates for the hybrid planner: the centerline of the ego's route lane driven with
a few IDM speed profiles and a stop, as PDM-Closed proposes its candidates.

They are scored beside the network's modes by the same scorer, so they are driven only where they
score better, typically where every mode drifts off the road or none keeps moving. Built from the
network's own input (its lanes, route flags, speed limits and traffic lights, ego frame), so no map
query is added; the leader is whichever agent box (as the scorer moves the agents) lies on the path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np
from scipy.spatial import cKDTree

from polaris_planner.contract import MapElementType, PolarisSample, TrafficLightState
from polaris_planner.evaluation.baselines import LaneFollowingConfig, LaneGraph, along_lane, reach
from polaris_planner.features.snapshot import MapElement
from polaris_planner.scoring.scene import AgentBoxes, EgoShape
from polaris_planner.worlds.geometry import smoothstep5

ROUTE = "route"  # the roadblock id given to the sample's route lanes (the sample keeps only a flag)


@dataclass(frozen=True)
class CenterlineConfig:
    """IDM constants are ours, close to the devkit's IDM planner (headway 1.5 s, braking 3 m/s^2)."""

    speed_fractions: Tuple[float, ...] = (0.5, 0.8, 1.0)  # IDM target speeds, fractions of the lane's limit
    stop: bool = True  # also a candidate braking to a stand at `comfortable_deceleration`
    default_speed_limit: float = 13.4  # m/s where the route lane has none (30 mph)
    max_acceleration: float = 1.5
    comfortable_deceleration: float = 3.0
    max_deceleration: float = 4.0  # IDM's braking is clipped here (nuPlan's comfort bound is 4.05)
    headway_s: float = 1.5
    min_gap: float = 2.0  # m between the ego's front and the leader's back when standing
    exponent: float = 4.0
    lateral_margin: float = 0.3  # m beyond the two half widths within which an agent is on the path
    path_spacing: float = 1.0  # m between the samples the agents are projected onto
    successor_gap: float = 1.0  # m between one lane segment's end and the next one's start
    projection_stride: int = 5  # agents are projected onto the path every this many steps, interpolated between
    idm_update_steps: int = 1  # IDM's acceleration is evaluated every this many steps and held between
    # where the ego's lane ends before the path's length (a merge), the path changes to a route lane
    # beside it (centre within `lane_change_reach`) that goes on, over `lane_change_s` x speed (at
    # least `min_lane_change` m, at most the ego's lane's remaining length)
    lane_change_reach: float = 4.5
    lane_change_s: float = 3.0
    min_lane_change: float = 15.0

    def __post_init__(self) -> None:
        if not all(f > 0 for f in self.speed_fractions):
            raise ValueError(f"CenterlineConfig.speed_fractions must all be > 0, got {self.speed_fractions}")
        if self.projection_stride < 1 or self.idm_update_steps < 1:
            raise ValueError("CenterlineConfig.projection_stride and idm_update_steps must be >= 1")
        for name in ("default_speed_limit", "max_acceleration", "comfortable_deceleration", "max_deceleration",
                     "path_spacing"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CenterlineConfig.{name} must be > 0, got {getattr(self, name)}")

    @property
    def count(self) -> int:
        return len(self.speed_fractions) + int(self.stop)


@dataclass(frozen=True)
class RoutePath:
    """The route lane's centerline ahead of the ego, ego frame, sampled `spacing` apart from the ego's
    projection onto it, with the speed limit there and the arc lengths of red-light stop lines."""

    xy: np.ndarray  # (P, 2)
    heading: np.ndarray  # (P,)
    spacing: float
    speed_limit: float  # m/s
    stops: np.ndarray  # (R,) arc lengths

    def at(self, distances: np.ndarray) -> np.ndarray:
        """Positions (..., 2) at arc lengths, straight on past the last sample."""
        arc = np.arange(len(self.xy)) * self.spacing
        beyond = np.maximum(distances - arc[-1], 0.0)[..., None]
        xy = np.stack([np.interp(distances, arc, self.xy[:, 0]), np.interp(distances, arc, self.xy[:, 1])], axis=-1)
        return xy + beyond * np.array([np.cos(self.heading[-1]), np.sin(self.heading[-1])])


def route_path(sample: PolarisSample, speed: float, horizon_s: float,
               config: CenterlineConfig = CenterlineConfig()) -> RoutePath:
    """The centerline the candidates drive: the route lane the ego is on (else the nearest lane of its
    direction) and its successors, route ones first (`baselines.LaneGraph` on the sample's segments),
    as far as the fastest candidate can reach from `speed` within `horizon_s`."""
    lanes = np.flatnonzero(np.isin(sample.map_type, (int(MapElementType.LANE), int(MapElementType.LANE_CONNECTOR)))
                           & sample.map_valid & (sample.map_points_valid.sum(axis=1) >= 2))
    route = lanes[sample.map_on_route[lanes]]
    # the route's lanes alone where there are any (the graph's cost grows with its size), else every lane
    elements = [MapElement(str(i), MapElementType(int(sample.map_type[i])),
                           sample.map_points_xy[i][sample.map_points_valid[i]].astype(np.float64),
                           roadblock_id=ROUTE if sample.map_on_route[i] else None) for i in (route if len(route) else lanes)]
    graph = LaneGraph(elements, LaneFollowingConfig(successor_gap_m=config.successor_gap))
    limit = _speed_limit_here(sample, lanes, config.default_speed_limit)
    length = max(speed, max(config.speed_fractions) * limit) * horizon_s + 0.5 * config.max_acceleration * horizon_s**2
    arc = np.arange(int(np.ceil(length / config.path_spacing)) + 2) * config.path_spacing
    xy, heading = _lane_path(graph, speed, arc, config)
    return RoutePath(xy, heading, config.path_spacing, limit, _red_stops(sample, lanes, xy, config))


def _lane_path(graph: LaneGraph, speed: float, arc: np.ndarray, config: CenterlineConfig) -> Tuple[np.ndarray, np.ndarray]:
    """Positions and headings at the arc lengths along the ego's lane (straight ahead without one),
    blended into a neighbouring route lane where the ego's lane ends first (`lane_change_reach`)."""
    origin, route = np.zeros(3), {ROUTE}
    ranked = graph.ranked(range(len(graph.lanes)), origin)
    if not ranked:
        return np.stack([arc, np.zeros_like(arc)], axis=-1), np.zeros(len(arc))
    _, lane, s0, _ = ranked[0]
    own = along_lane(graph, lane, s0, route, origin, arc)
    needed = float(arc[-1])
    own_reach = reach(graph, lane, s0, route, needed)
    if own_reach >= needed:
        return own
    reaches = [(reach(graph, i, s, route, needed), i, s) for _, i, s, distance in ranked[1:]
               if distance <= config.lane_change_reach]
    further = [entry for entry in reaches if entry[0] > own_reach + config.min_lane_change]
    if not further:
        return own
    _, other, s_other = further[0]  # the cheapest of those that go on
    target = along_lane(graph, other, s_other, route, origin, arc)
    span = float(np.clip(config.lane_change_s * speed, config.min_lane_change, max(own_reach, config.min_lane_change)))
    weight = smoothstep5(arc / span)
    xy = (1.0 - weight[:, None]) * own[0] + weight[:, None] * target[0]
    step = np.diff(xy, axis=0)
    heading = np.append(np.arctan2(step[:, 1], step[:, 0]), np.arctan2(step[-1, 1], step[-1, 0]))
    return xy, heading


def _speed_limit_here(sample: PolarisSample, lanes: np.ndarray, default: float) -> float:
    """The limit of the route lane nearest the ego (of any lane where no route lane is in view)."""
    route = lanes[sample.map_on_route[lanes]]
    rows = route if len(route) else lanes
    if len(rows) == 0:
        return default
    distance = np.where(sample.map_points_valid[rows], np.linalg.norm(sample.map_points_xy[rows], axis=-1), np.inf)
    row = rows[int(distance.min(axis=1).argmin())]
    limited = sample.map_has_speed_limit[row] and sample.map_speed_limit[row] > 0
    return float(sample.map_speed_limit[row]) if limited else default


def _red_stops(sample: PolarisSample, lanes: np.ndarray, path: np.ndarray, config: CenterlineConfig) -> np.ndarray:
    """Arc lengths where a red-lit lane connector that the path follows begins (its first and a later
    point lie on the path)."""
    red = lanes[(sample.map_traffic_light[lanes] == int(TrafficLightState.RED))
                & (sample.map_type[lanes] == int(MapElementType.LANE_CONNECTOR))]
    stops = []
    for row in red:
        points = sample.map_points_xy[row][sample.map_points_valid[row]].astype(np.float64)
        probe = points[[0, min(len(points) - 1, 3)]]
        distance = np.linalg.norm(probe[:, None] - path[None], axis=-1)
        if (distance.min(axis=1) <= config.path_spacing).all():
            stops.append(float(distance[0].argmin() * config.path_spacing))
    return np.asarray(stops, dtype=np.float64)


def _obstacles(path: RoutePath, agents: AgentBoxes, ego: EgoShape, config: CenterlineConfig) -> Tuple[np.ndarray, ...]:
    """Per agent and step (N, S): the arc length of its centre and its back along the path, its speed
    along the path (per step), and whether it is on the path (laterally within the half widths and the
    margin). Projected every `projection_stride` steps and interpolated between (the boxes move smoothly)."""
    steps = agents.xy.shape[1]
    if agents.count == 0:
        empty = np.zeros((0, steps))
        return empty, empty, empty, empty.astype(bool)
    coarse = np.unique(np.append(np.arange(0, steps, config.projection_stride), steps - 1))
    centre, back, lateral, limit = (np.stack([np.interp(np.arange(steps), coarse, row) for row in values])
                                    for values in _project(path, agents, ego, coarse, config))
    speed = np.gradient(centre, axis=1) if steps > 1 else np.zeros_like(centre)
    return centre, back, speed, np.abs(lateral) <= limit


def _project(path: RoutePath, agents: AgentBoxes, ego: EgoShape, states: np.ndarray,
             config: CenterlineConfig) -> Tuple[np.ndarray, ...]:
    """At the given states (N, len(states)): centre and back arc length, lateral offset and the largest
    offset at which the agent still touches the ego's lane (inf-free: beyond the path's end it is -1)."""
    xy, agent_heading = agents.xy[:, states], agents.heading[:, states]
    nearest = cKDTree(path.xy).query(xy.reshape(-1, 2))[1].reshape(xy.shape[:2])  # (N, S')
    offset = xy - path.xy[nearest]
    heading = path.heading[nearest]
    along = offset[..., 0] * np.cos(heading) + offset[..., 1] * np.sin(heading)
    lateral = -offset[..., 0] * np.sin(heading) + offset[..., 1] * np.cos(heading)
    centre = nearest * path.spacing + along
    relative = agent_heading - heading
    half_length = 0.5 * (np.abs(np.cos(relative)) * agents.length[:, None] + np.abs(np.sin(relative)) * agents.width[:, None])
    half_width = 0.5 * (np.abs(np.sin(relative)) * agents.length[:, None] + np.abs(np.cos(relative)) * agents.width[:, None])
    beyond_end = (nearest == len(path.xy) - 1) & (along > path.spacing)
    limit = np.where(beyond_end, -1.0, half_width + 0.5 * ego.width + config.lateral_margin)
    return centre, centre - half_length, lateral, limit


def centerline_candidates(path: RoutePath, agents: AgentBoxes, ego: EgoShape, speed: float, dt: float,
                          steps: int, config: CenterlineConfig = CenterlineConfig()) -> np.ndarray:
    """Ego-frame rear-axle positions (J, steps, 2), `dt` apart from `dt` on, of driving the path with
    each IDM target speed (`speed_fractions` x the limit; the leader: the nearest agent on the path
    ahead of the rear axle, or a red-light stop line), then braking to a stand (`stop`).

    `agents`: boxes over at least `steps + 1` states `dt` apart (state 0: now)."""
    if agents.xy.shape[1] < steps + 1:
        raise ValueError(f"agent boxes cover {agents.xy.shape[1]} states, the candidates need {steps + 1}")
    centre, back, along_speed, on_path = _obstacles(path, agents, ego, config)
    # red-light stop lines join as standing obstacles of no length, and one that is never on the path
    # keeps the leader defined
    stops = np.repeat(np.append(path.stops, np.inf)[:, None], centre.shape[1], axis=1)
    centre, back = np.concatenate([centre, stops]), np.concatenate([back, stops])
    along_speed = np.concatenate([along_speed / dt, np.zeros_like(stops)])
    on_path = np.concatenate([on_path, np.isfinite(stops)])
    front = ego.rear_axle_to_center + 0.5 * ego.length
    target = np.asarray(config.speed_fractions, dtype=np.float64) * path.speed_limit  # (J,)
    s = np.zeros(len(target))
    v = np.full(len(target), max(speed, 0.0))
    distances = np.zeros((config.count, steps))
    root = 2.0 * np.sqrt(config.max_acceleration * config.comfortable_deceleration)
    rows = np.arange(len(target))
    for k in range(0, steps, config.idm_update_steps):
        ahead = on_path[None, :, k] & (centre[None, :, k] > s[:, None])  # (J, N + R) ahead of the rear axle
        gap = np.where(ahead, back[None, :, k] - (s[:, None] + front), np.inf)
        leader = gap.argmin(axis=1)
        nearest_gap = gap[rows, leader]
        closing = v - along_speed[leader, k]
        desired = config.min_gap + np.maximum(0.0, v * config.headway_s + v * closing / root)
        interaction = np.where(np.isfinite(nearest_gap), (desired / np.maximum(nearest_gap, 0.1)) ** 2, 0.0)
        accel = config.max_acceleration * (1.0 - (v / target) ** config.exponent - interaction)
        accel = np.maximum(np.minimum(accel, config.max_acceleration), -config.max_deceleration)
        for step in range(k, min(k + config.idm_update_steps, steps)):  # the acceleration held, never reversing
            new_v = np.maximum(v + accel * dt, 0.0)
            s = s + 0.5 * (v + new_v) * dt
            v = new_v
            distances[: len(target), step] = s
    if config.stop:
        t = np.arange(1, steps + 1) * dt
        moving = np.minimum(t, max(speed, 0.0) / config.comfortable_deceleration)
        distances[-1] = max(speed, 0.0) * moving - 0.5 * config.comfortable_deceleration * moving**2
    return path.at(distances)
