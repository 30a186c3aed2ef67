"""What the experiment's controller will do with each candidate plan: the devkit's two-stage controller
(`LQRTracker` of `ego_controller/tracker/lqr_tracker.yaml` feeding a `KinematicBicycleModel`), replayed
in numpy for all modes at once.

The devkit's classes take ~7 ms per tracked step (they build `EgoState`s and interpolate a trajectory
object), 1.7 s for six modes over 4 s; this does the same arithmetic on arrays, all modes at once.
Its parameters are read from the devkit's own tracker config and bicycle model, so they cannot drift
apart, and `tests/nuplan/planning/test_tracking_rollout.py` checks the result against
`TwoStageController`. Every reference's velocity and curvature profiles are fitted once: the tracker
fits the whole trajectory at every step, so the fit does not change as time runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from nuplan.common.actor_state.vehicle_parameters import VehicleParameters
from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel
from nuplan.planning.simulation.controller.tracker.lqr import LQRTracker
from nuplan.planning.simulation.controller.tracker.tracker_utils import INITIAL_CURVATURE_PENALTY

from polaris_planner.scoring.scene import EgoRollouts


@dataclass(frozen=True)
class TrackerModel:
    """The two-stage controller's constants (LQR gains, fit penalties, stopping logic, bicycle filters)."""

    q_longitudinal: float
    r_longitudinal: float
    q_lateral: np.ndarray  # (3,) lateral error, heading error, steering angle
    r_lateral: float
    dt: float
    horizon: int
    jerk_penalty: float
    curvature_rate_penalty: float
    stopping_gain: float
    stopping_velocity: float
    wheel_base: float
    max_steering_angle: float
    accel_time_constant: float
    steering_time_constant: float

    @classmethod
    def from_devkit(cls, vehicle: VehicleParameters) -> "TrackerModel":
        """The values of the devkit's `lqr_tracker.yaml` and `KinematicBicycleModel` for `vehicle`."""
        import nuplan.planning.script as devkit_script
        from hydra.utils import instantiate
        from omegaconf import OmegaConf

        folder = Path(devkit_script.__file__).parent / "config" / "simulation" / "ego_controller" / "tracker"
        tracker: LQRTracker = instantiate(OmegaConf.load(folder / "lqr_tracker.yaml"))  # the wheel base: `vehicle`
        bicycle = KinematicBicycleModel(vehicle)
        return cls(
            q_longitudinal=float(tracker._q_longitudinal[0, 0]), r_longitudinal=float(tracker._r_longitudinal[0, 0]),
            q_lateral=np.diag(tracker._q_lateral).copy(), r_lateral=float(tracker._r_lateral[0, 0]),
            dt=tracker._discretization_time, horizon=tracker._tracking_horizon,
            jerk_penalty=tracker._jerk_penalty, curvature_rate_penalty=tracker._curvature_rate_penalty,
            stopping_gain=tracker._stopping_proportional_gain, stopping_velocity=tracker._stopping_velocity,
            wheel_base=vehicle.wheel_base, max_steering_angle=bicycle._max_steering_angle,
            accel_time_constant=bicycle._accel_time_constant, steering_time_constant=bicycle._steering_angle_time_constant,
        )


@dataclass(frozen=True)
class InitialMotion:
    """The ego's current dynamic state (the pose is the ego frame's origin)."""

    speed: float
    acceleration: float
    steering_angle: float
    yaw_rate: float


def simulate_tracking(references: np.ndarray, initial: InitialMotion, steps: int, model: TrackerModel) -> EgoRollouts:
    """Track K reference trajectories (K, N, 3) (ego-frame rear-axle poses `model.dt` apart, pose 0 the
    current one) for `steps` controller steps from `initial`; returns the K simulated rear-axle states."""
    references = np.asarray(references, dtype=np.float64)
    count, length = references.shape[:2]
    if steps >= length:
        raise ValueError(f"the references have {length} poses, {steps} tracked steps need at least {steps + 1}")
    velocity, curvature = _reference_profiles(references, model)
    dt, horizon = model.dt, model.horizon
    x, y, heading = np.zeros((3, count, steps + 1))
    speed, acceleration, steering, yaw_rate = (np.zeros((count, steps + 1)) for _ in range(4))
    speed[:, 0], acceleration[:, 0] = initial.speed, initial.acceleration
    steering[:, 0], yaw_rate[:, 0] = initial.steering_angle, initial.yaw_rate
    last = velocity.shape[1] - 1
    gain_longitudinal = horizon * dt * model.q_longitudinal / ((horizon * dt) ** 2 * model.q_longitudinal + model.r_longitudinal)
    for k in range(steps):
        v, a, delta = speed[:, k], acceleration[:, k], steering[:, k]
        reference_speed = velocity[:, min(k + horizon, last)]
        window = np.minimum(np.arange(k, k + horizon), last)
        reference = references[:, k]
        dx, dy = x[:, k] - reference[:, 0], y[:, k] - reference[:, 1]
        lateral = np.stack([
            -dx * np.sin(reference[:, 2]) + dy * np.cos(reference[:, 2]),
            _angle_diff(heading[:, k] - reference[:, 2]),
            delta,
        ], axis=1)
        stop = (reference_speed <= model.stopping_velocity) & (v <= model.stopping_velocity)
        command_accel = np.where(stop, -model.stopping_gain * (v - reference_speed),
                                 -gain_longitudinal * (v - reference_speed))
        profile = v[:, None] + command_accel[:, None] * dt * np.arange(horizon)
        rate = np.where(stop, 0.0, _lateral_command(lateral, profile, curvature[:, window], model))
        # kinematic bicycle: first-order lags on acceleration and steering, Euler step on the old state
        new_accel = dt / (dt + model.accel_time_constant) * (command_accel - a) + a
        ideal_steering = dt * rate + delta
        new_steering = dt / (dt + model.steering_time_constant) * (ideal_steering - delta) + delta
        x[:, k + 1] = x[:, k] + v * np.cos(heading[:, k]) * dt
        y[:, k + 1] = y[:, k] + v * np.sin(heading[:, k]) * dt
        heading[:, k + 1] = _angle_diff(heading[:, k] + v * np.tan(delta) / model.wheel_base * dt)
        speed[:, k + 1] = v + new_accel * dt
        steering[:, k + 1] = np.clip(new_steering, -model.max_steering_angle, model.max_steering_angle)
        acceleration[:, k + 1] = new_accel
        yaw_rate[:, k + 1] = speed[:, k + 1] * np.tan(steering[:, k + 1]) / model.wheel_base
    return EgoRollouts(x=x, y=y, heading=heading, speed=speed, acceleration=acceleration, yaw_rate=yaw_rate, dt=dt)


def _reference_profiles(references: np.ndarray, model: TrackerModel) -> tuple[np.ndarray, np.ndarray]:
    """Per mode, the velocity and curvature profiles (K, N - 1) the tracker fits to its poses: the
    devkit's two regularised least-squares problems (`tracker_utils`, velocity with a jerk penalty, then
    curvature with a curvature-rate penalty), solved for all modes at once."""
    dt = model.dt
    step = np.diff(references, axis=1)  # (K, M, 3)
    count, m = step.shape[:2]
    # velocity: displacement_t = (v0 dt + sum_{j<t} a_j dt^2) * (cos, sin)(heading_t)
    base = np.tri(m, m) * dt**2  # column j >= 1 is acceleration j - 1, which acts from step j on
    base[:, 0] = dt
    direction = np.stack([np.cos(references[:, :-1, 2]), np.sin(references[:, :-1, 2])], axis=-1)  # (K, M, 2)
    design = (direction[..., None] * base[None, :, None, :]).reshape(count, 2 * m, m)
    jerk = np.diff(np.eye(m)[1:], axis=0)  # differences of consecutive accelerations (columns 1..)
    normal = design.transpose(0, 2, 1) @ design + model.jerk_penalty * (jerk.T @ jerk)
    solution = np.linalg.solve(normal, (design.transpose(0, 2, 1) @ step[..., :2].reshape(count, 2 * m, 1)))[..., 0]
    velocity = solution[:, :1] + np.concatenate([np.zeros((count, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)], axis=1)
    # curvature: heading displacement_t = kappa0 v_t dt + sum_{j<t} kappa_rate_j v_t dt^2 (for t >= 1)
    heading_step = _angle_diff(step[..., 2])
    design = np.broadcast_to(np.tri(m, m), (count, m, m)) * (velocity[..., None] * dt**2)
    design[:, :, 0] = velocity * dt
    penalty = model.curvature_rate_penalty * np.eye(m)
    penalty[0, 0] = INITIAL_CURVATURE_PENALTY
    normal = design.transpose(0, 2, 1) @ design + penalty
    solution = np.linalg.solve(normal, design.transpose(0, 2, 1) @ heading_step[..., None])[..., 0]
    curvature = solution[:, :1] + np.concatenate([np.zeros((count, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


def _lateral_command(state: np.ndarray, velocity: np.ndarray, curvature: np.ndarray, model: TrackerModel) -> np.ndarray:
    """The LQR steering rate (K,) that best zeroes the lateral state (K, 3) after `horizon` steps of the
    linearised dynamics along the velocity and curvature profiles (K, horizon), one input held throughout.

    Each step's transition is I + a E01 + b E12 (a = v dt into the lateral error, b = v dt / wheel base
    into the heading error), so products of them have the closed form I + (sum a) E01 + (sum b) E12 +
    (sum over later l, earlier m of a_l b_m) E02; the devkit multiplies the matrices out step by step."""
    dt = model.dt
    a, b = velocity * dt, velocity * dt / model.wheel_base  # (K, H)
    drift = velocity * curvature * dt  # heading error lost to the path's curvature per step
    a_after = a.sum(axis=1, keepdims=True) - np.cumsum(a, axis=1)  # sum of a over the later steps
    b_before = np.cumsum(b, axis=1) - b
    b_after = b.sum(axis=1, keepdims=True) - np.cumsum(b, axis=1)
    ab_after = np.flip(np.cumsum(np.flip(b * a_after, axis=1), axis=1), axis=1) - b * a_after  # sum_{m > i} b_m a_after_m
    lateral, heading, steering = state[:, 0], state[:, 1], state[:, 2]
    error = np.stack([
        lateral + a.sum(axis=1) * heading + (a * b_before).sum(axis=1) * steering - (drift * a_after).sum(axis=1),
        heading + b.sum(axis=1) * steering - drift.sum(axis=1),
        steering,
    ], axis=1)
    error[:, 1:] = _angle_diff(error[:, 1:])
    gain = dt * np.stack([ab_after.sum(axis=1), b_after.sum(axis=1), np.full(len(state), velocity.shape[1])], axis=1)
    weighted = gain * model.q_lateral
    return -(weighted * error).sum(axis=1) / ((weighted * gain).sum(axis=1) + model.r_lateral)


def _angle_diff(angle: np.ndarray) -> np.ndarray:
    """Into [-pi, pi), as the devkit's `angle_diff(angle, 0, 2 pi)` and `principal_value`."""
    return (angle + math.pi) % (2 * math.pi) - math.pi
