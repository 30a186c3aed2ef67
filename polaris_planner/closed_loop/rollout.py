"""The network driving a procedural scenario in closed loop, without the devkit.

Each 0.1 s step does what `PolarisPlanner` does inside nuPlan's simulation: the scene from the
scenario file with the ego's past replaced by the states it drove (`snapshot_from_scenario` and
`build_sample`, the one feature extraction), one forward pass, the top mode converted to a smoothed,
forward-only plan (`network_step`, `plan_kinematics`) and tracked for one step by the experiment's
two-stage LQR + kinematic bicycle (`tracking_rollout.tracked_step`). Other road users move as logged
(non-reactive). With probability `expert_probability` a step is driven by the any-state expert's plan
instead (tracked the same way), so that early rollouts of a weak network stay in the world long enough
to visit states worth labelling (DAgger's beta). A rollout ends at a collision, when the ego leaves
the drivable area, or at the end of the simulated window.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch

from polaris_planner.features.builder import build_sample
from polaris_planner.features.config import FeatureConfig
from polaris_planner.features.from_scenario import snapshot_from_scenario
from polaris_planner.geometry.polar import pose_to_global, pose_to_local
from polaris_planner.nuplan.planning.simulation.planner.network_step import network_batch, top_mode_positions
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import (
    ConversionConfig,
    braking_poses,
    local_poses,
    plan_to_local,
)
from polaris_planner.nuplan.planning.simulation.planner.tracking_rollout import InitialMotion, TrackerModel, tracked_step
from polaris_planner.scene.schema import EgoTrack, Scenario
from polaris_planner.scoring.scene import DrivableArea
from polaris_planner.scoring.score import ScoringConfig
from polaris_planner.time_sampling import DT, SIMULATION_STEPS
from polaris_planner.worlds.checks import drivable_union
from polaris_planner.worlds.expert import WorldExpert
from polaris_planner.worlds.geometry import box_corners, boxes_overlap

logger = logging.getLogger(__name__)

END_OF_WINDOW, COLLISION, OFF_ROAD = "end", "collision", "off_road"
MAX_STEERING_ANGLE = math.pi / 3  # rad, the devkit's kinematic bicycle limit (initial steering from the log)
MIN_SPEED_FOR_STEERING = 0.5  # m/s: slower, the log's initial steering angle is taken as 0


@dataclass(frozen=True)
class RolloutConfig:
    """How a rollout drives and when it stops."""

    max_steps: int = SIMULATION_STEPS  # nuPlan's 15 s window
    expert_probability: float = 0.0  # chance that the expert's plan drives a step (DAgger's beta)
    ego_history_steps: Optional[int] = None  # as PolarisPlanner's setting (None: the whole past)
    conversion: ConversionConfig = field(default_factory=ConversionConfig)
    drivable_tolerance: float = ScoringConfig.drivable_tolerance  # m a corner may stand outside

    def __post_init__(self) -> None:
        if not 0.0 <= self.expert_probability <= 1.0:
            raise ValueError(f"expert_probability must lie in [0, 1], got {self.expert_probability}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")


@dataclass
class Rollout:
    """The states a rollout visited: rows `start_row` .. `start_row + steps` of the scenario's log
    (row 0 of the arrays is the logged start), rear-axle poses (global), speeds, accelerations."""

    token: str
    start_row: int
    pose: np.ndarray  # (steps + 1, 3)
    speed: np.ndarray  # (steps + 1,)
    accel: np.ndarray  # (steps + 1,)
    expert_driven: np.ndarray  # (steps,) bool: the expert's plan drove this step
    fallback_steps: int  # steps whose network plan failed and braked instead
    end: str  # END_OF_WINDOW, COLLISION or OFF_ROAD

    @property
    def steps(self) -> int:
        return len(self.expert_driven)


class _Stops:
    """Collision and drivable-area checks of an ego pose at a log row."""

    def __init__(self, scenario: Scenario, tolerance: float) -> None:
        self.scenario, self.tolerance = scenario, tolerance
        self.drivable = DrivableArea(drivable_union(scenario), np.zeros(3))
        self.tracks = scenario.tracks

    def __call__(self, pose: np.ndarray, row: int) -> Optional[str]:
        vehicle = self.scenario.ego.vehicle
        centre = pose[:2] + vehicle.rear_axle_to_center * np.array([math.cos(pose[2]), math.sin(pose[2])])
        ego = box_corners(centre, pose[2], vehicle.length, vehicle.width)
        if self.drivable.outside_distance(ego).max() > self.tolerance:
            return OFF_ROAD
        valid = np.flatnonzero(self.tracks.valid[:, row])
        if len(valid):
            poses, size = self.tracks.pose[valid, row], self.tracks.size[valid]
            others = box_corners(poses[:, :2], poses[:, 2], size[:, 0], size[:, 1])
            if boxes_overlap(ego[None], others).any():
                return COLLISION
        return None


def initial_motion(scenario: Scenario) -> InitialMotion:
    """The logged ego's motion at the start: speed, acceleration, and a steering angle and yaw rate from
    the heading's rate of change (the kinematic bicycle relation, as the scenario builder derives it)."""
    ego, row = scenario.ego, scenario.start_index
    yaw_rate = float(np.gradient(np.unwrap(ego.pose[:, 2]), DT)[row])
    speed = float(ego.velocity[row, 0])
    steering = math.atan(ego.vehicle.wheelbase * yaw_rate / speed) if speed >= MIN_SPEED_FOR_STEERING else 0.0
    return InitialMotion(speed=speed, acceleration=float(ego.acceleration[row, 0]),
                         steering_angle=float(np.clip(steering, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)), yaw_rate=yaw_rate)


def _network_reference(model: torch.nn.Module, driven: Scenario, row: int, features: FeatureConfig,
                       config: RolloutConfig, speed: float) -> tuple[np.ndarray, bool]:
    """The ego-frame reference (F + 1, 3) of the network's top mode at `row`, and whether it failed
    (then: braking along the current heading, as PolarisPlanner's fallback)."""
    steps = features.future_steps
    try:
        sample = build_sample(snapshot_from_scenario(driven, row, features.history_steps, features.future_steps), features)
        with torch.inference_mode():
            positions = top_mode_positions(model(network_batch(sample, config.ego_history_steps)))
        poses = local_poses(plan_to_local(positions, config.conversion), steps)
        failed = False
    except Exception as error:  # a planner step must not end the rollout: brake, as PolarisPlanner does
        logger.warning("closed-loop rollout of %s: the network step failed at row %d (%s: %s); braking",
                       driven.metadata.token, row, type(error).__name__, error)
        poses, failed = braking_poses(speed, steps, config.conversion)[0], True
    return np.vstack([np.zeros(3), poses]), failed


def _expert_reference(expert: WorldExpert, row: int, pose: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """The expert's plan from the current state, as an ego-frame reference (current pose first)."""
    plan = expert.plan(row, pose, speed, accel)
    return np.vstack([np.zeros(3), pose_to_local(plan.pose[1:], pose)])


def drive(scenario: Scenario, model: torch.nn.Module, features: FeatureConfig, config: RolloutConfig,
          rng: np.random.Generator, expert: Optional[WorldExpert] = None) -> Rollout:
    """Roll the network (and, with `config.expert_probability`, the expert) out from the scenario's start."""
    if config.expert_probability > 0 and expert is None:
        raise ValueError("expert_probability > 0 needs the scenario's WorldExpert")
    start = scenario.start_index
    last = min(start + config.max_steps, scenario.num_steps - 1)
    ego = scenario.ego
    driven = dataclasses.replace(scenario, ego=EgoTrack(ego.pose.copy(), ego.velocity.copy(), ego.acceleration.copy(), ego.vehicle))
    tracker = TrackerModel.nuplan_default(ego.vehicle.wheelbase)
    stops = _Stops(scenario, config.drivable_tolerance)
    motion = initial_motion(scenario)
    pose = ego.pose[start].astype(np.float64).copy()
    poses, speeds, accels, by_expert = [pose], [motion.speed], [motion.acceleration], []
    fallbacks, end = 0, END_OF_WINDOW
    for row in range(start, last):
        use_expert = bool(rng.random() < config.expert_probability)
        if use_expert:
            reference = _expert_reference(expert, row, pose, motion.speed, motion.acceleration)
        else:
            reference, failed = _network_reference(model, driven, row, features, config, motion.speed)
            fallbacks += int(failed)
        local, motion = tracked_step(reference, motion, tracker)
        pose = pose_to_global(local, pose)
        driven.ego.pose[row + 1] = pose
        driven.ego.velocity[row + 1] = (motion.speed, 0.0)
        driven.ego.acceleration[row + 1] = (motion.acceleration, motion.speed * motion.yaw_rate)
        poses.append(pose)
        speeds.append(motion.speed)
        accels.append(motion.acceleration)
        by_expert.append(use_expert)
        stop = stops(pose, row + 1)
        if stop is not None:
            end = stop
            break
    return Rollout(token=scenario.metadata.token, start_row=start, pose=np.array(poses), speed=np.array(speeds),
                   accel=np.array(accels), expert_driven=np.array(by_expert, dtype=bool), fallback_steps=fallbacks, end=end)
