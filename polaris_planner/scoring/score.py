"""A closed-loop score for each candidate ego future, with the structure of nuPlan's CLS.

score = at-fault collision x drivable area x driving direction x making progress
        x (5 progress + 5 time-to-collision + 4 speed limit + 2 comfort) / 16

with the devkit's thresholds (../shared/reference/nuplan_metrics.md) evaluated on a short simulated
horizon instead of a whole scenario. Two terms cannot be the devkit's own at planning time and are
approximated: progress is measured along the route lanes the network sees and normalised by the best
mode that passes the multipliers (there is no expert to compare with), and "at fault" is reduced to
its main cases (the ego moving into an agent ahead of its rear axle, or into one that stands still).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np
from scipy.spatial import cKDTree

from polaris_planner.scoring.scene import AgentBoxes, DrivableArea, EgoRollouts, EgoShape, LanePoints
from polaris_planner.worlds.geometry import box_corners, boxes_overlap, to_frame


@dataclass(frozen=True)
class ScoringConfig:
    """Thresholds are nuPlan's metric parameters unless marked ours."""

    horizon_steps: int = 40  # ours: 4 s simulated at 0.1 s (PDM-Closed scores the same horizon)
    drivable_radius: float = 80.0  # ours: m around the ego whose drivable polygons are fetched
    stopped_speed: float = 0.05  # m/s; a standing ego is not at fault
    static_collision_multiplier: float = 0.5
    drivable_tolerance: float = 0.3  # m a corner may stand outside
    direction_window_s: float = 1.0
    direction_full: float = 2.0  # m backwards within the window still 1
    direction_half: float = 6.0  # m backwards within the window still 0.5
    min_progress: float = 2.0  # m; below it progress ratios are 1
    making_progress_ratio: float = 0.2
    lane_reach: float = 5.0  # ours: m from a lane point within which the ego counts as on that lane
    # ours: m the ego's centre may stand off its lane's centerline and still be within that lane (a 3.5 m
    # lane, a 2.3 m wide ego); a side contact is at fault only outside (the devkit: in several lanes)
    in_lane_offset: float = 0.6
    rear_angle_deg: float = 150.0  # an agent this far round from the ego's heading is behind it
    bumper_depth: float = 0.01  # m: the ego's front bumper as a box this deep
    ttc_bound_s: float = 0.95
    ttc_ahead_angle_deg: float = 30.0  # agents this close to the ego's heading count for TTC (any not behind it off its lane)
    ttc_probe_s: Tuple[float, ...] = (0.3, 0.6, 0.9)  # ours: constant-velocity look-ahead probes within the bound
    speed_tolerance: float = 2.23  # m/s over which the violation integral is normalised per second
    max_lon_accel: float = 2.40
    min_lon_accel: float = -4.05
    max_lat_accel: float = 4.89
    max_jerk: float = 8.37
    max_lon_jerk: float = 4.13
    max_yaw_rate: float = 0.95
    max_yaw_accel: float = 1.93
    weights: Tuple[float, float, float, float] = (5.0, 5.0, 4.0, 2.0)  # progress, TTC, speed limit, comfort


@dataclass(frozen=True)
class ModeScores:
    """Per mode (K,): the score, its terms, and the first step that failed a hard multiplier."""

    score: np.ndarray
    collision: np.ndarray
    drivable: np.ndarray
    direction: np.ndarray
    making_progress: np.ndarray
    progress: np.ndarray  # ratio to the best passing mode
    ttc: np.ndarray
    speed_limit: np.ndarray
    comfort: np.ndarray
    first_failure: np.ndarray  # step of the first at-fault collision or drivable-area exit; S if none

    @property
    def acceptable(self) -> np.ndarray:
        return self.score > 0.0


def score_modes(ego: EgoRollouts, shape: EgoShape, agents: AgentBoxes, lanes: LanePoints,
                drivable: DrivableArea, config: ScoringConfig = ScoringConfig()) -> ModeScores:
    """Score K simulated ego futures against agents over the same steps, the lanes and the drivable area."""
    centre = np.stack([ego.x + shape.rear_axle_to_center * np.cos(ego.heading),
                       ego.y + shape.rear_axle_to_center * np.sin(ego.heading)], axis=-1)  # (K, S, 2)
    corners = box_corners(centre, ego.heading, shape.length, shape.width)  # (K, S, 4, 2)
    agents = _within_reach(agents, centre, ego, shape, config)
    nearest, near, route_nearest, route_near = _nearest_lane_points(centre, lanes, config.lane_reach)
    in_lane = _within_lane(centre, lanes, nearest, near, config)
    collision, collision_step = _collisions(ego, centre, shape, corners, agents, in_lane, config)
    distance = drivable.outside_distance(corners).max(axis=-1)  # (K, S)
    # where the ego already stands outside, only going further out counts (no plan can undo the present)
    limit = np.where(distance[:, :1] < config.drivable_tolerance, config.drivable_tolerance,
                     distance[:, :1] + config.drivable_tolerance)
    outside = distance >= limit
    drivable_ok = ~outside.any(axis=1)
    drivable_step = np.where(drivable_ok, ego.steps, outside.argmax(axis=1))
    direction = _direction_multiplier(_progress_along(centre, lanes.direction, nearest, near), ego.dt, config)
    # metres along the route's lanes (along any lane where no route lane is in view)
    route_progress = _progress_along(centre, lanes.direction, route_nearest, route_near).sum(axis=1)
    passing = (collision > 0) & drivable_ok & (direction > 0)
    best = route_progress[passing].max() if passing.any() else route_progress.max()
    if best > config.min_progress:
        progress = np.clip(route_progress / best, 0.0, 1.0)
        making = (progress >= config.making_progress_ratio).astype(float)
    else:
        progress, making = np.ones(len(route_progress)), np.ones(len(route_progress))
    ttc = _ttc_ok(ego, centre, agents, shape, in_lane, config).astype(float)
    speed = _speed_limit_score(ego, lanes, nearest, near, config)
    comfort = _comfortable(ego, config).astype(float)
    w = np.asarray(config.weights)
    weighted = (w[0] * progress + w[1] * ttc + w[2] * speed + w[3] * comfort) / w.sum()
    multipliers = collision * drivable_ok * direction * making
    return ModeScores(
        score=multipliers * weighted, collision=collision, drivable=drivable_ok.astype(float), direction=direction,
        making_progress=making, progress=progress, ttc=ttc, speed_limit=speed, comfort=comfort,
        first_failure=np.minimum(np.where(collision > 0, ego.steps, collision_step), drivable_step),
    )


def _within_reach(agents: AgentBoxes, centre: np.ndarray, ego: EgoRollouts, shape: EgoShape,
                  config: ScoringConfig) -> AgentBoxes:
    """The agents that come close enough to some rollout, at the same step, to touch it or to enter its
    time-to-collision probes (the others cannot change any term)."""
    if agents.count == 0:
        return agents
    probe = max(config.ttc_probe_s, default=0.0)
    speeds = np.linalg.norm(np.gradient(agents.xy, ego.dt, axis=1), axis=-1).max(axis=1)  # (N,)
    reach = (np.hypot(shape.length, shape.width) + np.hypot(agents.length, agents.width)) / 2 \
        + probe * (ego.speed.max() + speeds) + shape.rear_axle_to_center
    gap = np.linalg.norm(centre[:, None] - agents.xy[None], axis=-1).min(axis=(0, 2))  # (N,)
    keep = gap <= reach
    return AgentBoxes(agents.xy[keep], agents.heading[keep], agents.length[keep], agents.width[keep],
                      agents.static_object[keep])


def _within_lane(centre: np.ndarray, lanes: LanePoints, nearest: np.ndarray, near: np.ndarray,
                 config: ScoringConfig) -> np.ndarray:
    """Whether the ego's centre (K, S) stands within `in_lane_offset` of its nearest lane's centerline."""
    if len(lanes.xy) == 0:
        return np.zeros(centre.shape[:-1], dtype=bool)
    delta = centre - lanes.xy[nearest]
    direction = lanes.direction[nearest]
    offset = np.abs(direction[..., 0] * delta[..., 1] - direction[..., 1] * delta[..., 0])
    return near & (offset <= config.in_lane_offset)


def _collisions(ego: EgoRollouts, centre: np.ndarray, shape: EgoShape, corners: np.ndarray, agents: AgentBoxes,
                in_lane: np.ndarray, config: ScoringConfig) -> Tuple[np.ndarray, np.ndarray]:
    """Collision multiplier (K,) and the step of the first at-fault contact with a non-static agent.

    Each agent counts once, at its first contact (as the devkit counts each track's collision once).
    Agents that already overlap the ego now are left out (no plan can avoid them). At fault, as the
    devkit classifies a contact: the ego moves, and the agent stands still, or it is not behind the ego
    (within `rear_angle_deg` of its heading, seen from the rear axle) and either touches the ego's front
    bumper or touches its side while the ego is not within its lane (`in_lane`, (K, S)).
    """
    count = ego.x.shape[0]
    if agents.count == 0:
        return np.ones(count), np.full(count, ego.steps)
    agent_corners = box_corners(agents.xy, agents.heading, agents.length[:, None], agents.width[:, None])  # (N, S, 4, 2)
    overlap = boxes_overlap(corners[:, None], agent_corners[None])  # (K, N, S)
    overlap &= ~overlap[:, :, :1]
    first = overlap.argmax(axis=2)  # (K, N) first contact
    tracks = np.arange(agents.count)[None]
    ego_xy = np.stack([np.take_along_axis(ego.x, first, axis=1), np.take_along_axis(ego.y, first, axis=1)], axis=-1)
    heading = np.take_along_axis(ego.heading, first, axis=1)
    agent_xy = agents.xy[tracks, first]  # (K, N, 2)
    relative = to_frame(agent_xy, ego_xy, heading)
    behind = np.abs(np.arctan2(relative[..., 1], relative[..., 0])) > np.deg2rad(config.rear_angle_deg)
    bumper_centre = np.take_along_axis(centre, first[..., None], axis=1) \
        + (0.5 * (shape.length - config.bumper_depth)) * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    bumper = box_corners(bumper_centre, heading, config.bumper_depth, shape.width)
    front = boxes_overlap(bumper, agent_corners[tracks, first])
    agent_speed = np.linalg.norm(np.gradient(agents.xy, ego.dt, axis=1), axis=-1)  # (N, S)
    standing = agent_speed[tracks, first] < config.stopped_speed
    moving = np.take_along_axis(ego.speed, first, axis=1) > config.stopped_speed
    side_at_fault = ~np.take_along_axis(in_lane, first, axis=1)
    at_fault = overlap.any(axis=2) & moving & (standing | (~behind & (front | side_at_fault)))  # (K, N)
    hard = at_fault & ~agents.static_object[None]
    soft = (at_fault & agents.static_object[None]).any(axis=1)
    hard_any = hard.any(axis=1)
    multiplier = np.where(hard_any, 0.0, np.where(soft, config.static_collision_multiplier, 1.0))
    first_hard = np.where(hard, first, ego.steps).min(axis=1)
    return multiplier, first_hard


def _nearest_lane_points(points: np.ndarray, lanes: LanePoints, reach: float) -> Tuple[np.ndarray, ...]:
    """For each point (K, S, 2): the nearest lane point and whether it is within `reach`, then the same
    among route lanes (any lane where no route lane is in view). A k-d tree per subset: the brute-force
    distance table (K, S, Q) was the scorer's largest cost."""
    shape = points.shape[:-1]
    if len(lanes.xy) == 0:
        nothing = np.zeros(shape, dtype=int), np.zeros(shape, dtype=bool)
        return nothing + nothing
    flat = points.reshape(-1, 2)
    found = []
    for subset in (None, np.flatnonzero(lanes.on_route) if lanes.on_route.any() else None):
        candidates = lanes.xy if subset is None else lanes.xy[subset]
        distance, index = cKDTree(candidates).query(flat)
        index = index if subset is None else subset[index]
        found += [index.reshape(shape), (distance <= reach).reshape(shape)]
    return tuple(found)


def _progress_along(centre: np.ndarray, direction: np.ndarray, nearest: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Per step (K, S - 1), the displacement along the direction of the lane point nearest its start."""
    step = np.diff(centre, axis=1)
    lane_direction = direction[nearest[:, :-1]]
    return np.where(near[:, :-1], (step * lane_direction).sum(axis=-1), 0.0)


def _direction_multiplier(along: np.ndarray, dt: float, config: ScoringConfig) -> np.ndarray:
    """1 / 0.5 / 0 by the most progress made against the lane direction within any window."""
    window = max(1, int(round(config.direction_window_s / dt)))
    cumulative = np.concatenate([np.zeros((along.shape[0], 1)), np.cumsum(along, axis=1)], axis=1)
    span = min(window, along.shape[1])
    backwards = np.maximum(-(cumulative[:, span:] - cumulative[:, :-span]).min(axis=1), 0.0)
    return np.where(backwards < config.direction_full, 1.0, np.where(backwards < config.direction_half, 0.5, 0.0))


def _ttc_ok(ego: EgoRollouts, centre: np.ndarray, agents: AgentBoxes, shape: EgoShape, in_lane: np.ndarray,
            config: ScoringConfig) -> np.ndarray:
    """Whether no step brings the moving ego, projected at constant velocity for up to the TTC bound,
    into an agent projected the same way (K,). The agents that count are the devkit's: those within
    `ttc_ahead_angle_deg` of the ego's heading seen from its rear axle and, while the ego is not within
    its lane, any that is not behind it (the devkit adds intersections, which the lanes do not mark)."""
    count = ego.x.shape[0]
    if agents.count == 0:
        return np.ones(count, dtype=bool)
    agent_velocity = np.gradient(agents.xy, ego.dt, axis=1)  # (N, S, 2)
    forward = np.stack([np.cos(ego.heading), np.sin(ego.heading)], axis=-1)
    relative = to_frame(agents.xy[None], np.stack([ego.x, ego.y], axis=-1)[:, None], ego.heading[:, None])
    angle = np.abs(np.arctan2(relative[..., 1], relative[..., 0]))
    cone = (angle < np.deg2rad(config.ttc_ahead_angle_deg)) \
        | (~in_lane[:, None] & (angle <= np.deg2rad(config.rear_angle_deg)))
    relevant = cone & (ego.speed[:, None] > config.stopped_speed)  # (K, N, S)
    agent_now = box_corners(agents.xy, agents.heading, agents.length[:, None], agents.width[:, None])
    ego_now = box_corners(centre, ego.heading, shape.length, shape.width)
    already = boxes_overlap(ego_now[:, None, :1], agent_now[None, :, :1])  # (K, N, 1): overlapping now
    violated = np.zeros(count, dtype=bool)
    for probe in config.ttc_probe_s:
        if probe > config.ttc_bound_s:
            continue
        ego_box = ego_now + (forward * (ego.speed * probe)[..., None])[:, :, None]
        agent_box = agent_now + (agent_velocity * probe)[:, :, None]
        hit = boxes_overlap(ego_box[:, None], agent_box[None]) & relevant & ~already
        violated |= hit.any(axis=(1, 2))
    return ~violated


def _speed_limit_score(ego: EgoRollouts, lanes: LanePoints, nearest: np.ndarray, near: np.ndarray,
                       config: ScoringConfig) -> np.ndarray:
    """1 - (integral of speed over the nearest lane's limit) / (tolerance x duration), floored at 0."""
    if len(lanes.xy) == 0:
        return np.ones(ego.x.shape[0])
    limit = np.where(near, lanes.speed_limit[nearest], np.inf)
    over = np.maximum(ego.speed - limit, 0.0)[:, 1:]
    duration = (ego.steps - 1) * ego.dt
    return np.maximum(0.0, 1.0 - over.sum(axis=1) * ego.dt / (config.speed_tolerance * duration))


def _comfortable(ego: EgoRollouts, config: ScoringConfig) -> np.ndarray:
    """All of nuPlan's comfort bounds held at every simulated step (K,)."""
    dt = ego.dt
    lon = ego.acceleration
    lat = ego.speed * ego.yaw_rate
    lon_jerk = np.gradient(lon, dt, axis=1)
    jerk = np.hypot(lon_jerk, np.gradient(lat, dt, axis=1))
    yaw_accel = np.gradient(ego.yaw_rate, dt, axis=1)
    ok = ((lon > config.min_lon_accel) & (lon < config.max_lon_accel) & (np.abs(lat) < config.max_lat_accel)
          & (jerk < config.max_jerk) & (np.abs(lon_jerk) < config.max_lon_jerk)
          & (np.abs(ego.yaw_rate) < config.max_yaw_rate) & (np.abs(yaw_accel) < config.max_yaw_accel))
    return ok.all(axis=1)
