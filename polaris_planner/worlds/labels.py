"""Training samples from states the ego visited off the log, labelled by the any-state expert.

Closed-loop training (DAgger) records where a planner drove and asks the expert what to do from
there. `labelled_scenario` turns one visited state into a short scenario file that the existing
training pipeline reads unchanged: the log's window around the visited row (map, road users and
lights as logged, non-reactive), with the ego's track replaced by the states the planner visited
before it (its own past, as the network sees it closed loop) and, after it, the expert's plan from
there. Its only trainable step is the visited one: `history_steps` rows before it, `future_steps`
after it (features.cache.SamplingConfig picks exactly that step), so the log's own expert never
labels a state the planner visited.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from polaris_planner.scene.schema import EgoTrack, Scenario, Tracks, TrafficLights
from polaris_planner.time_sampling import DT, HISTORY_STEPS
from polaris_planner.worlds.expert import WorldExpert


def visited_token(token: str, row: int, tag: str) -> str:
    """A 16-hex-digit token of a visited state: its scenario, row and the rollout's tag."""
    return hashlib.sha256(f"{token}:{row}:{tag}".encode()).hexdigest()[:16]


def labelled_scenario(
    scenario: Scenario,
    expert: WorldExpert,
    row: int,
    past_pose: np.ndarray,
    past_speed: np.ndarray,
    past_accel: np.ndarray,
    tag: str = "dagger",
) -> Scenario:
    """The window [row - HISTORY_STEPS, row + plan] of `scenario` with the ego's visited states
    (`past_*`: HISTORY_STEPS + 1 rows ending with the state at `row`; pose rear axle x, y, heading)
    followed by the expert's plan from the state at `row`."""
    past_pose = np.asarray(past_pose, dtype=np.float64)
    if past_pose.shape != (HISTORY_STEPS + 1, 3) or len(past_speed) != HISTORY_STEPS + 1 or len(past_accel) != HISTORY_STEPS + 1:
        raise ValueError(f"visited states must have {HISTORY_STEPS + 1} rows (history and the current), got pose {past_pose.shape}")
    first = row - HISTORY_STEPS
    if first < 0 or row + expert.horizon_steps >= scenario.num_steps:
        raise ValueError(f"row {row} leaves no full history and expert future inside the log's {scenario.num_steps} steps")
    plan = expert.plan(row, past_pose[-1], float(past_speed[-1]), float(past_accel[-1]))
    window = slice(first, row + expert.horizon_steps + 1)
    pose = np.concatenate([past_pose, plan.pose[1:]])
    speed = np.concatenate([np.asarray(past_speed, dtype=np.float64), plan.speed[1:]])
    accel = np.concatenate([np.asarray(past_accel, dtype=np.float64), plan.accel[1:]])
    yaw_rate = np.gradient(np.unwrap(pose[:, 2]), DT)
    ego = EgoTrack(
        pose=pose,
        velocity=np.stack([speed, np.zeros_like(speed)], axis=1),
        acceleration=np.stack([accel, speed * yaw_rate], axis=1),  # v^2 kappa = v * yaw rate
        vehicle=scenario.ego.vehicle,
    )
    tracks = scenario.tracks
    meta = scenario.metadata
    return dataclasses.replace(
        scenario,
        metadata=dataclasses.replace(meta, token=visited_token(meta.token, row, tag), log_name=f"{meta.log_name}.{tag}"),
        timestamps_us=scenario.timestamps_us[window],
        start_index=HISTORY_STEPS,
        ego=ego,
        tracks=Tracks(list(tracks.track_ids), tracks.types, tracks.size, tracks.pose[:, window], tracks.velocity[:, window], tracks.valid[:, window]),
        traffic_lights=TrafficLights(list(scenario.traffic_lights.lane_ids), scenario.traffic_lights.status[window]),
        mission_goal=scenario.mission_goal,
    )
