"""The devkit-free maths of the trajectory conversion: planned ego-frame positions -> smoothed,
forward-only poses and the speed, acceleration, yaw-rate and steering profiles of the states.

`trajectory_conversion` wraps these arrays in devkit `EgoState`s; nothing here imports nuplan, so the
maths is tested where the devkit is not installed. Why each step exists is in that module's docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np
from scipy.signal import savgol_filter

from polaris_planner.geometry.paths import PathHeadingConfig, path_headings
from polaris_planner.time_sampling import DT


@dataclass(frozen=True)
class ConversionConfig:
    """Trajectory conversion settings; values are ours unless noted."""

    step_s: float = DT  # the network's step (nuPlan's planning rate)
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


@dataclass(frozen=True)
class StateProfile:
    """Per state, the current one first (F + 1 rows, except `local`: the F planned poses)."""

    local: np.ndarray  # (F, 3) ego-frame poses x, y, heading
    speed: np.ndarray  # m/s along the heading; the first is the current speed
    acceleration: np.ndarray
    yaw_rate: np.ndarray
    yaw_acceleration: np.ndarray
    steering: np.ndarray  # rad, consistent with the path's curvature and the wheel base


@dataclass(frozen=True)
class LocalPlan:
    """A converted plan before it becomes states: ego-frame poses (F, 3) `step_s` apart and the arc
    length travelled (F + 1,), starting at the current pose. `None` in its place is a stop."""

    poses: np.ndarray
    arc: np.ndarray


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
    if _moves_forward_throughout(xy, min_span):
        return xy.copy()  # what the loop below returns for such a path, without a Python step per point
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


def _moves_forward_throughout(xy: np.ndarray, min_span: float) -> bool:
    """Whether every step of the path is at least `min_span` long and turns less than 90 degrees from
    the one before (the first from +x): then `forward_only` keeps every point as it is."""
    steps = np.diff(np.vstack([np.zeros((1, 2)), xy]), axis=0)
    before = np.vstack([[1.0, 0.0], steps[:-1]])
    return bool(np.all(np.hypot(steps[:, 0], steps[:, 1]) >= min_span)
                and np.all(steps[:, 0] * before[:, 0] + steps[:, 1] * before[:, 1] > 0.0))


def plan_to_local(xy: np.ndarray, config: ConversionConfig = ConversionConfig()) -> Optional[LocalPlan]:
    """Smoothed, forward-only poses of planned positions (F, 2), ego frame; None when the plan travels
    less than `standstill_distance` (a stop at the current pose)."""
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
    return LocalPlan(np.concatenate([path, path_headings(path, 0.0, config.headings)[:, None]], axis=1), arc)


def local_poses(plan: Optional[LocalPlan], count: int) -> np.ndarray:
    """The (count, 3) ego-frame poses a converted plan drives (a stop: the current pose throughout)."""
    return np.zeros((count, 3)) if plan is None else plan.poses


def braking_poses(speed: float, count: int, config: ConversionConfig = ConversionConfig(),
                  along: Optional[LocalPlan] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Poses (count, 3) and arc lengths (count + 1,) of braking at `stop_deceleration` from `speed`
    until standing: along the current heading or, given `along`, along that converted plan's path
    (straight on past its end)."""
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


def state_profile(local: np.ndarray, arc: np.ndarray, current_speed: float, wheel_base: float,
                  config: ConversionConfig) -> StateProfile:
    """Speeds from the arc lengths (the first: the current speed, never negative), their derivatives,
    yaw rates from the headings and the steering angle of the resulting curvature."""
    dt = config.step_s
    speed = np.gradient(arc, dt)
    speed[0] = max(current_speed, 0.0)
    acceleration = np.gradient(speed, dt)
    heading = np.unwrap(np.concatenate([[0.0], local[:, 2]]))
    yaw_rate = np.gradient(heading, dt)
    yaw_acceleration = np.gradient(yaw_rate, dt)
    curvature = np.where(speed > config.min_speed_for_curvature, yaw_rate / np.maximum(speed, 1e-6), 0.0)
    steering = np.clip(np.arctan(wheel_base * curvature), -config.max_steering_angle, config.max_steering_angle)
    return StateProfile(local, speed, acceleration, yaw_rate, yaw_acceleration, steering)
