"""From a simulation log in the local frame to a `Scenario` in global coordinates.

The whole world is rotated and moved by a random ~1e5 m offset (as UTM coordinates are), so that
code which forgets to work relative to the ego in float64 fails visibly in tests. Optional
perception-like imperfections (box noise, short dropouts, a sensing range) are applied to the
logged tracks only: the simulation itself ran on the true states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List

import numpy as np

from polaris_planner.scene.kinematics import rotate
from polaris_planner.scene.schema import (
    EgoTrack,
    Scenario,
    ScenarioMetadata,
    TrackType,
    Tracks,
    TrafficLights,
)
from polaris_planner.time_sampling import DT, STEP_US
from polaris_planner.worlds.agents import Cast
from polaris_planner.worlds.config import PerceptionConfig, WorldConfig
from polaris_planner.worlds.geometry import wrap_angle
from polaris_planner.worlds.simulation import SimulationLog
from polaris_planner.worlds.topologies import Topology

BASE_TIMESTAMP_US = 1_620_000_000_000_000  # May 2021, within nuPlan's logging period


@dataclass(frozen=True)
class GlobalTransform:
    """x_global = R(angle) x_local + offset."""

    angle: float
    offset: np.ndarray

    def points(self, xy: np.ndarray) -> np.ndarray:
        return rotate(xy, self.angle) + self.offset

    def vectors(self, xy: np.ndarray) -> np.ndarray:
        return rotate(xy, self.angle)

    def headings(self, heading: np.ndarray) -> np.ndarray:
        return wrap_angle(heading + self.angle)


def random_transform(rng: np.random.Generator, offset_range: tuple) -> GlobalTransform:
    magnitude = rng.uniform(*offset_range, size=2)
    signs = rng.choice([-1.0, 1.0], size=2)
    return GlobalTransform(float(rng.uniform(-math.pi, math.pi)), magnitude * signs)


def export_scenario(
    topo: Topology,
    cast: Cast,
    log: SimulationLog,
    metadata: ScenarioMetadata,
    start_index: int,
    mission_goal_local: np.ndarray,
    config: WorldConfig,
    rng: np.random.Generator,
) -> Scenario:
    transform = random_transform(rng, config.offset_range)
    steps = log.speed.shape[1]
    ego_pose = np.concatenate([transform.points(log.ref_xy[0]), transform.headings(log.heading[0])[:, None]], axis=1)
    speed = log.speed[0]
    ego = EgoTrack(
        pose=ego_pose,
        velocity=np.stack([speed, np.zeros(steps)], axis=1),
        acceleration=np.stack([log.accel[0], speed**2 * log.curvature[0]], axis=1),
    )
    tracks = _tracks(cast, log, transform, config.perception, rng)
    world = topo.world
    light_lanes = sorted(world.signal_group)
    groups = np.array([world.signal_group[i] for i in light_lanes], dtype=np.int64)
    status = log.light_status[:, groups] if len(groups) else np.zeros((steps, 0), dtype=np.int64)
    goal = np.array([*transform.points(mission_goal_local[:2]), float(transform.headings(mission_goal_local[2]))])
    return Scenario(
        metadata=metadata,
        timestamps_us=BASE_TIMESTAMP_US + np.arange(steps, dtype=np.int64) * STEP_US,
        start_index=start_index,
        ego=ego,
        tracks=tracks,
        map=world.to_map_data(metadata.map_name, transform.points, config.map_spacing),
        traffic_lights=TrafficLights(lane_ids=light_lanes, status=status.astype(np.int64)),
        route_roadblock_ids=list(log.ego_route),
        mission_goal=goal,
    )


def _tracks(cast: Cast, log: SimulationLog, transform: GlobalTransform, perception: PerceptionConfig, rng) -> Tracks:
    steps = log.speed.shape[1]
    ids: List[str] = []
    types, sizes, poses, velocities, valid = [], [], [], [], []
    for k, vehicle in enumerate(cast.vehicles[1:], start=1):
        ids.append(f"vehicle-{k:03d}")
        types.append(int(TrackType.VEHICLE))
        sizes.append([vehicle.length, vehicle.width, vehicle.height])
        heading = log.heading[k]
        poses.append(np.concatenate([log.center_xy[k], heading[:, None]], axis=1))
        velocities.append(log.speed[k][:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1))
        valid.append(log.active[k])
    for k, item in enumerate(cast.statics):
        ids.append(f"static-{k:03d}")
        types.append(int(item.track_type))
        sizes.append([item.length, item.width, item.height])
        poses.append(np.tile([item.center[0], item.center[1], item.heading], (steps, 1)))
        velocities.append(np.zeros((steps, 2)))
        valid.append(np.ones(steps, dtype=bool))
    for k, ped in enumerate(cast.pedestrians):
        ids.append(f"pedestrian-{k:03d}")
        types.append(int(ped.track_type))
        sizes.append([ped.length, ped.width, ped.height])
        velocity = log.ped_velocity[k]
        heading = _pedestrian_heading(velocity, ped.waypoints)
        poses.append(np.concatenate([log.ped_xy[k], heading[:, None]], axis=1))
        velocities.append(velocity)
        valid.append(np.ones(steps, dtype=bool))
    count = len(ids)
    pose = np.stack(poses) if count else np.zeros((0, steps, 3))
    velocity = np.stack(velocities) if count else np.zeros((0, steps, 2))
    valid_arr = np.stack(valid) if count else np.zeros((0, steps), dtype=bool)
    pose, velocity, valid_arr = observe_tracks(pose, velocity, valid_arr, log.ref_xy[0], perception, rng)
    global_pose = np.concatenate([transform.points(pose[..., :2]), transform.headings(pose[..., 2])[..., None]], axis=-1)
    return Tracks(
        track_ids=ids,
        types=np.asarray(types, dtype=np.int64),
        size=np.asarray(sizes, dtype=np.float64).reshape(count, 3),
        pose=global_pose,
        velocity=transform.vectors(velocity),
        valid=valid_arr,
    )


def _pedestrian_heading(velocity: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    """Walking direction; while standing, the last walking direction (or the first leg's)."""
    first = waypoints[1] - waypoints[0]
    current = math.atan2(first[1], first[0])
    heading = np.empty(len(velocity))
    for t, v in enumerate(velocity):
        if np.hypot(v[0], v[1]) > 0.05:
            current = math.atan2(v[1], v[0])
        heading[t] = current
    return heading


def observe_tracks(pose, velocity, valid, ego_xy, perception: PerceptionConfig, rng):
    """Tracks (N, T, ...) as perceived: box noise, short dropouts and a sensing range around the ego's
    positions `ego_xy` (T, 2), each only when configured (no draw from `rng` otherwise)."""
    pose, velocity, valid = pose.copy(), velocity.copy(), valid.copy()
    if perception.position_noise > 0:
        pose[..., :2] += rng.normal(0.0, perception.position_noise, pose[..., :2].shape)
    if perception.heading_noise > 0:
        pose[..., 2] += rng.normal(0.0, perception.heading_noise, pose[..., 2].shape)
    if perception.velocity_noise > 0:
        velocity += rng.normal(0.0, perception.velocity_noise, velocity.shape)
    if perception.dropout_rate > 0:
        steps = valid.shape[1]
        for k in range(valid.shape[0]):
            count = rng.poisson(perception.dropout_rate * steps * DT)
            for _ in range(count):
                start = int(rng.integers(steps))
                length = int(round(rng.uniform(*perception.dropout_duration) / DT))
                valid[k, start : start + length] = False
    if perception.perception_range is not None:
        distance = np.linalg.norm(pose[..., :2] - ego_xy[None], axis=-1)
        valid &= distance <= perception.perception_range
    return pose, velocity, valid
