"""Planned ego-frame positions -> the `EgoState`s of an `InterpolatedTrajectory`, in global coordinates.

The network predicts positions only, each step's (r, theta) its own output, so consecutive points
jitter sideways (0.01 rad at 50 m is 0.5 m, half a step at 10 m/s) and chord headings with them. The
path is therefore first smoothed over time (a Savitzky-Golay filter, `smoothing_window` steps, anchored
at the current pose), which leaves positions where they were (ADE unchanged on held-out frames). The LQR tracker of every nuPlan experiment fits its reference
velocity by projecting pose displacements onto the pose headings and its curvature from heading
changes, so headings decide how the plan is driven. They come from the path itself
(`evaluation.paths.path_headings`: central chords, held where the ego barely moves). Two details keep
standstill and creeping stable: a point that would move the ego backwards is held in place (networks
jitter by centimetres around a stop, and a reversed chord would flip the heading by 180 degrees), and
a plan that travels less than `standstill_distance` in total is a stop at the current pose. The states
carry longitudinal speed and acceleration, yaw rate and a steering angle consistent with the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np
from nuplan.common.actor_state.ego_state import EgoState
from scipy.signal import savgol_filter
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint

from polaris_planner.evaluation.paths import PathHeadingConfig, path_headings
from polaris_planner.geometry.polar import pose_to_global

US_PER_S = 1_000_000


@dataclass(frozen=True)
class ConversionConfig:
    """Trajectory conversion settings; values are ours unless noted."""

    step_s: float = 0.1  # the network's step (nuPlan's planning rate)
    standstill_distance: float = 0.3  # m travelled over the whole plan below which it is a stop
    headings: PathHeadingConfig = field(default_factory=lambda: PathHeadingConfig(min_span_m=0.1))
    min_speed_for_curvature: float = 0.5  # m/s; slower than this the steering angle is held at 0
    max_steering_angle: float = 0.8  # rad, a little above the Pacifica's physical limit
    stop_deceleration: float = 3.0  # m/s^2 of the safe stopping trajectory (comfortable braking)
    # Savitzky-Golay smoothing of the planned path: odd window in steps (0 = off) and polynomial order.
    # Ours: on 128 held-out frames the top mode's heading error fell 0.46 -> 0.17 rad at 21 steps.
    smoothing_window: int = 21
    smoothing_order: int = 2

    def __post_init__(self) -> None:
        for name in ("step_s", "stop_deceleration", "max_steering_angle"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ConversionConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.standstill_distance < 0:
            raise ValueError(f"standstill_distance must be >= 0, got {self.standstill_distance}")
        if self.smoothing_window and (self.smoothing_window % 2 == 0 or self.smoothing_window <= self.smoothing_order):
            raise ValueError(f"smoothing_window must be 0 (off) or odd and above smoothing_order "
                             f"({self.smoothing_order}), got {self.smoothing_window}")


class NonFiniteTrajectoryError(ValueError):
    """The network produced NaN or infinite positions."""


def smooth_path(xy: np.ndarray, window: int, order: int) -> np.ndarray:
    """Savitzky-Golay smoothing over time of (..., F, 2) positions, with the current pose (the origin)
    as the first sample so the smoothed path still starts there; shorter paths use a shorter window."""
    steps = xy.shape[-2]
    window = min(window, steps + 1 - (steps % 2))  # odd and at most the F + 1 samples
    if window <= order:
        return xy
    padded = np.concatenate([np.zeros(xy.shape[:-2] + (1, 2)), xy], axis=-2)
    return savgol_filter(padded, window, order, axis=-2, mode="interp")[..., 1:, :]


def forward_only(xy: np.ndarray, min_span: float) -> np.ndarray:
    """Hold every point that would move backwards relative to the current direction of travel.

    The direction starts along the ego's heading (ego frame: +x) and follows chords of at least
    `min_span` metres, so a real turn (even a U-turn, in small steps) is kept.
    """
    out = np.empty_like(xy)
    previous = np.zeros(2)
    direction = np.array([1.0, 0.0])
    for index, point in enumerate(xy):
        chord = point - previous
        if chord @ direction > 0.0:
            length = math.hypot(chord[0], chord[1])
            if length >= min_span:
                direction = chord / length
            previous = point
        out[index] = previous
    return out


@dataclass(frozen=True)
class LocalPlan:
    """A converted plan before it becomes `EgoState`s: ego-frame poses (F, 3) `step_s` apart and the arc
    length travelled (F + 1,), starting at the current pose. `None` from `plan_to_local` is a stop."""

    poses: np.ndarray
    arc: np.ndarray


def plan_to_local(xy: np.ndarray, config: ConversionConfig = ConversionConfig()) -> Optional[LocalPlan]:
    """Smoothed, forward-only poses of planned positions (F, 2), ego frame; `None` for a standstill plan."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1:
        raise ValueError(f"planned positions must be (F, 2) with F >= 1, got shape {xy.shape}")
    return plans_to_local(xy[None], config)[0]


def plans_to_local(modes: np.ndarray, config: ConversionConfig = ConversionConfig()) -> List[Optional[LocalPlan]]:
    """`plan_to_local` of K plans (K, F, 2) at once (one smoothing call for all)."""
    modes = np.asarray(modes, dtype=np.float64)
    if modes.ndim != 3 or modes.shape[2] != 2 or modes.shape[1] < 1:
        raise ValueError(f"planned positions must be (K, F, 2) with F >= 1, got shape {modes.shape}")
    if not np.isfinite(modes).all():
        bad = int((~np.isfinite(modes)).any(axis=2).sum())
        raise NonFiniteTrajectoryError(f"{bad} of {modes.shape[0] * modes.shape[1]} planned positions are not finite")
    if config.smoothing_window:
        modes = smooth_path(modes, config.smoothing_window, config.smoothing_order)
    return [_local_plan(xy, config) for xy in modes]


def _local_plan(xy: np.ndarray, config: ConversionConfig) -> Optional[LocalPlan]:
    path = forward_only(xy, config.headings.min_span_m)
    steps = np.diff(np.vstack([np.zeros(2), path]), axis=0)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))])
    if arc[-1] < config.standstill_distance:
        return None
    poses = np.concatenate([path, path_headings(path, 0.0, config.headings)[:, None]], axis=1)
    return LocalPlan(poses, arc)


def local_poses(plan: Optional[LocalPlan], count: int) -> np.ndarray:
    """The (count, 3) ego-frame poses a converted plan drives (a stop: the current pose throughout)."""
    return np.zeros((count, 3)) if plan is None else plan.poses


def plan_to_states(xy: np.ndarray, current: EgoState, config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """`current` followed by one state per planned position (F, 2), ego frame, `step_s` apart."""
    return local_plan_states(plan_to_local(xy, config), len(xy), current, config)


def local_plan_states(plan: Optional[LocalPlan], count: int, current: EgoState,
                      config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """The `EgoState`s of a converted plan of `count` steps (`plan_to_local`'s result)."""
    if plan is None:
        return stopped_states(current, count, config)
    return _states(current, plan.poses, plan.arc, config)


def stopping_states(current: EgoState, count: int, config: ConversionConfig = ConversionConfig(),
                    along: Optional[LocalPlan] = None) -> List[EgoState]:
    """The safe fallback: brake at `stop_deceleration` until standing, along the current heading or,
    given `along`, along that converted plan's path (straight on past its end)."""
    speed = float(current.dynamic_car_state.rear_axle_velocity_2d.x)
    local, arc = braking_poses(speed, count, config, along)
    return _states(current, local, arc, config)


def braking_poses(speed: float, count: int, config: ConversionConfig = ConversionConfig(),
                  along: Optional[LocalPlan] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Ego-frame poses (count, 3) and arc lengths (count + 1,) of `stopping_states` from `speed`."""
    speed = max(speed, 0.0)
    times = np.arange(count + 1) * config.step_s
    moving = np.minimum(times, speed / config.stop_deceleration)
    arc = speed * moving - 0.5 * config.stop_deceleration * moving**2
    if along is not None:
        return _poses_at_arc(along, arc[1:]), arc
    local = np.zeros((count, 3))
    local[:, 0] = arc[1:]
    return local, arc


def _poses_at_arc(plan: LocalPlan, arc: np.ndarray) -> np.ndarray:
    """Ego-frame poses at arc lengths along a converted plan's path, extended straight past its end."""
    path_arc, keep = np.unique(plan.arc, return_index=True)  # held points repeat an arc length
    poses = np.vstack([np.zeros(3), plan.poses])[keep]
    poses[:, 2] = np.unwrap(poses[:, 2])
    out = np.stack([np.interp(arc, path_arc, poses[:, i]) for i in range(3)], axis=1)
    beyond = np.maximum(arc - path_arc[-1], 0.0)
    out[:, 0] += beyond * np.cos(poses[-1, 2])
    out[:, 1] += beyond * np.sin(poses[-1, 2])
    return out


def stopped_states(current: EgoState, count: int, config: ConversionConfig = ConversionConfig()) -> List[EgoState]:
    """Standing at the current pose for `count` steps."""
    local = np.zeros((count, 3))
    return _states(current, local, np.zeros(count + 1), config)


def _states(current: EgoState, local: np.ndarray, arc: np.ndarray, config: ConversionConfig) -> List[EgoState]:
    """EgoStates for ego-frame poses (F, 3) with arc lengths (F + 1,) that start at the current pose."""
    dt = config.step_s
    speed = np.gradient(arc, dt)
    speed[0] = max(float(current.dynamic_car_state.rear_axle_velocity_2d.x), 0.0)
    acceleration = np.gradient(speed, dt)
    heading = np.unwrap(np.concatenate([[0.0], local[:, 2]]))
    yaw_rate = np.gradient(heading, dt)
    yaw_acceleration = np.gradient(yaw_rate, dt)
    vehicle = current.car_footprint.vehicle_parameters
    curvature = np.where(speed > config.min_speed_for_curvature, yaw_rate / np.maximum(speed, 1e-6), 0.0)
    steering = np.clip(np.arctan(vehicle.wheel_base * curvature), -config.max_steering_angle, config.max_steering_angle)
    axle = current.rear_axle
    poses = pose_to_global(local, np.array([axle.x, axle.y, axle.heading]))
    start_us = current.time_point.time_us
    step_us = int(round(dt * US_PER_S))
    states = [current]
    for k, (x, y, h) in enumerate(poses, start=1):
        states.append(EgoState.build_from_rear_axle(
            rear_axle_pose=StateSE2(x, y, h),
            rear_axle_velocity_2d=StateVector2D(speed[k], 0.0),
            rear_axle_acceleration_2d=StateVector2D(acceleration[k], 0.0),
            tire_steering_angle=float(steering[k]),
            time_point=TimePoint(start_us + k * step_us),
            vehicle_parameters=vehicle,
            angular_vel=float(yaw_rate[k]),
            angular_accel=float(yaw_acceleration[k]),
        ))
    return states
