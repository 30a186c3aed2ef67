"""Planned ego-frame positions -> the `EgoState`s of an `InterpolatedTrajectory`, in global coordinates.

The maths (smoothing, forward-only path, speed and steering profiles) is devkit-free, in
`plan_kinematics`; this module wraps its arrays in devkit states.

The network predicts positions only, each step's (r, theta) its own output, so consecutive points
jitter sideways (0.01 rad at 50 m is 0.5 m, half a step at 10 m/s) and chord headings with them. The
path is therefore first smoothed over time (a Savitzky-Golay filter, `smoothing_window` steps, anchored
at the current pose), which leaves positions where they were (ADE unchanged on held-out frames). The LQR tracker of every nuPlan experiment fits its reference
velocity by projecting pose displacements onto the pose headings and its curvature from heading
changes, so headings decide how the plan is driven. They come from the path itself
(`geometry.paths.path_headings`: central chords, held where the ego barely moves). Two details keep
standstill and creeping stable: a point that would move the ego backwards is held in place (networks
jitter by centimetres around a stop, and a reversed chord would flip the heading by 180 degrees), and
a plan that travels less than `standstill_distance` in total is a stop at the current pose. The states
carry longitudinal speed and acceleration, yaw rate and a steering angle consistent with the path.
"""

from __future__ import annotations

from typing import List, Optional

import numpy as np
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint

from polaris_planner.geometry.polar import pose_to_global
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import (
    ConversionConfig,
    LocalPlan,
    NonFiniteTrajectoryError,
    braking_poses,
    plan_to_local,
    state_profile,
)
from polaris_planner.time_sampling import US_PER_S

__all__ = ["ConversionConfig", "NonFiniteTrajectoryError", "local_plan_states", "plan_to_states", "stopped_states",
           "stopping_states"]


def plan_to_states(xy: np.ndarray, current: EgoState, config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """`current` followed by one state per planned position (F, 2), ego frame, `step_s` apart."""
    return local_plan_states(plan_to_local(xy, config), len(xy), current, config)


def local_plan_states(plan: Optional[LocalPlan], count: int, current: EgoState,
                      config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """The `EgoState`s of a converted plan of `count` steps (`plan_to_local`'s result; None: a stop)."""
    if plan is None:
        return stopped_states(current, count, config)
    return _states(current, plan.poses, plan.arc, config)


def stopping_states(current: EgoState, count: int, config: ConversionConfig = ConversionConfig(),
                    along: Optional[LocalPlan] = None) -> List[EgoState]:
    """The safe fallback: brake at `stop_deceleration` until standing, along the current heading or,
    given `along`, along that converted plan's path."""
    local, arc = braking_poses(float(current.dynamic_car_state.rear_axle_velocity_2d.x), count, config, along)
    return _states(current, local, arc, config)


def stopped_states(current: EgoState, count: int, config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """Standing at the current pose for `count` steps."""
    local = np.zeros((count, 3))
    return _states(current, local, np.zeros(count + 1), config)


def _states(current: EgoState, local: np.ndarray, arc: np.ndarray, config: ConversionConfig) -> List[EgoState]:
    """EgoStates for ego-frame poses (F, 3) with arc lengths (F + 1,) that start at the current pose."""
    vehicle = current.car_footprint.vehicle_parameters
    profile = state_profile(local, arc, float(current.dynamic_car_state.rear_axle_velocity_2d.x),
                            vehicle.wheel_base, config)
    axle = current.rear_axle
    poses = pose_to_global(local, np.array([axle.x, axle.y, axle.heading]))
    start_us = current.time_point.time_us
    step_us = int(round(config.step_s * US_PER_S))
    states = [current]
    for k, (x, y, h) in enumerate(poses, start=1):
        states.append(EgoState.build_from_rear_axle(
            rear_axle_pose=StateSE2(x, y, h),
            rear_axle_velocity_2d=StateVector2D(profile.speed[k], 0.0),
            rear_axle_acceleration_2d=StateVector2D(profile.acceleration[k], 0.0),
            tire_steering_angle=float(profile.steering[k]),
            time_point=TimePoint(start_us + k * step_us),
            vehicle_parameters=vehicle,
            angular_vel=float(profile.yaw_rate[k]),
            angular_accel=float(profile.yaw_acceleration[k]),
        ))
    return states
