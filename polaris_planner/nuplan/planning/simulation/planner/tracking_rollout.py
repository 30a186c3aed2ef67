"""What the experiment's controller will do with each candidate plan: the devkit's two-stage controller
(`LQRTracker` of `ego_controller/tracker/lqr_tracker.yaml` feeding a `KinematicBicycleModel`), replayed
in numpy for all modes at once.

The devkit's classes take ~7 ms per tracked step (they build `EgoState`s and interpolate a trajectory
object), 1.7 s for six modes over 4 s; this does the same arithmetic on arrays, all modes at once.
Its parameters are read from the devkit's own tracker config and bicycle model, so they cannot drift
apart, and `tests/nuplan/planning/test_tracking_rollout.py` checks the result against
`TwoStageController`. Every reference's velocity and curvature profiles are fitted once: the tracker
fits the whole trajectory at every step, so the fit does not change as time runs.

The module imports the devkit only inside `TrackerModel.from_devkit`: `TrackerModel.nuplan_default`
carries the same constants without it (the test compares the two), so devkit-free closed-loop
rollouts (`polaris_planner.closed_loop`) track plans with the same controller.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Tuple

import numpy as np
import torch

from polaris_planner.scoring.scene import EgoRollouts
from polaris_planner.time_sampling import DT

if TYPE_CHECKING:
    from nuplan.common.actor_state.vehicle_parameters import VehicleParameters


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
    initial_curvature_penalty: float

    @classmethod
    def nuplan_default(cls, wheel_base: float) -> "TrackerModel":
        """The devkit 1.2's `lqr_tracker.yaml` and `KinematicBicycleModel` defaults, without the devkit
        (tests/nuplan/planning/test_tracking_rollout.py checks them against `from_devkit`)."""
        return cls(
            q_longitudinal=10.0, r_longitudinal=1.0, q_lateral=np.array([1.0, 10.0, 0.0]), r_lateral=1.0,
            dt=DT, horizon=10, jerk_penalty=1e-4, curvature_rate_penalty=1e-2,
            stopping_gain=0.5, stopping_velocity=0.2, wheel_base=float(wheel_base),
            max_steering_angle=math.pi / 3, accel_time_constant=0.2, steering_time_constant=0.05,
            initial_curvature_penalty=1e-10,
        )

    @classmethod
    def from_devkit(cls, vehicle: "VehicleParameters") -> "TrackerModel":
        """The values of the devkit's `lqr_tracker.yaml` and `KinematicBicycleModel` for `vehicle`."""
        import nuplan.planning.script as devkit_script
        from hydra.utils import instantiate
        from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel
        from nuplan.planning.simulation.controller.tracker.lqr import LQRTracker
        from nuplan.planning.simulation.controller.tracker.tracker_utils import INITIAL_CURVATURE_PENALTY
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
            initial_curvature_penalty=INITIAL_CURVATURE_PENALTY,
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
    return _simulate(references, initial, steps, model)[0]


def tracked_step(reference: np.ndarray, initial: InitialMotion, model: TrackerModel) -> Tuple[np.ndarray, InitialMotion]:
    """One controller step along one reference (N, 3), as the simulation takes it every 0.1 s: the next
    rear-axle pose in the current ego frame (3,) and the motion the next step starts from."""
    rollout, steering = _simulate(np.asarray(reference)[None], initial, 1, model)
    pose = np.array([rollout.x[0, 1], rollout.y[0, 1], rollout.heading[0, 1]])
    return pose, InitialMotion(speed=float(rollout.speed[0, 1]), acceleration=float(rollout.acceleration[0, 1]),
                               steering_angle=float(steering[0, 1]), yaw_rate=float(rollout.yaw_rate[0, 1]))


def _simulate(references: np.ndarray, initial: InitialMotion, steps: int, model: TrackerModel) -> Tuple[EgoRollouts, np.ndarray]:
    """`simulate_tracking` and the steering angles (K, steps + 1) of its states."""
    references = np.asarray(references, dtype=np.float64)
    count, length = references.shape[:2]
    if steps >= length:
        raise ValueError(f"the references have {length} poses, {steps} tracked steps need at least {steps + 1}")
    velocity, curvature = _reference_profiles(references, model)
    dt, horizon, wheel_base = model.dt, model.horizon, model.wheel_base
    last = velocity.shape[1] - 1
    lateral_sums = _LateralSums(curvature, steps, model)
    reference_speed = velocity[:, np.minimum(np.arange(steps) + horizon, last)]  # (K, steps)
    reference_sin, reference_cos = np.sin(references[:, :steps, 2]), np.cos(references[:, :steps, 2])
    x, y, heading = np.zeros((3, count, steps + 1))
    speed, acceleration, steering, yaw_rate = (np.zeros((count, steps + 1)) for _ in range(4))
    speed[:, 0], acceleration[:, 0] = initial.speed, initial.acceleration
    steering[:, 0], yaw_rate[:, 0] = initial.steering_angle, initial.yaw_rate
    lever = horizon * dt
    gain_longitudinal = lever * model.q_longitudinal / (lever**2 * model.q_longitudinal + model.r_longitudinal)
    accel_lag = dt / (dt + model.accel_time_constant)
    steering_lag = dt / (dt + model.steering_time_constant)
    for k in range(steps):
        v, a, delta = speed[:, k], acceleration[:, k], steering[:, k]
        dx, dy = x[:, k] - references[:, k, 0], y[:, k] - references[:, k, 1]
        lateral_error = -dx * reference_sin[:, k] + dy * reference_cos[:, k]
        heading_error = _angle_diff(heading[:, k] - references[:, k, 2])
        speed_error = v - reference_speed[:, k]
        stop = (reference_speed[:, k] <= model.stopping_velocity) & (v <= model.stopping_velocity)
        command_accel = np.where(stop, -model.stopping_gain * speed_error, -gain_longitudinal * speed_error)
        rate = np.where(stop, 0.0, lateral_sums.command(k, lateral_error, heading_error, delta, v, command_accel))
        # kinematic bicycle: first-order lags on acceleration and steering, Euler step on the old state
        new_accel = accel_lag * (command_accel - a) + a
        new_steering = steering_lag * dt * rate + delta
        x[:, k + 1] = x[:, k] + v * np.cos(heading[:, k]) * dt
        y[:, k + 1] = y[:, k] + v * np.sin(heading[:, k]) * dt
        heading[:, k + 1] = _angle_diff(heading[:, k] + v * np.tan(delta) / wheel_base * dt)
        speed[:, k + 1] = v + new_accel * dt
        steering[:, k + 1] = np.clip(new_steering, -model.max_steering_angle, model.max_steering_angle)
        acceleration[:, k + 1] = new_accel
    yaw_rate[:, 1:] = speed[:, 1:] * np.tan(steering[:, 1:]) / wheel_base
    return EgoRollouts(x=x, y=y, heading=heading, speed=speed, acceleration=acceleration, yaw_rate=yaw_rate, dt=dt), steering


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
    solution = _regularised_least_squares(design, step[..., :2].reshape(count, 2 * m),
                                          model.jerk_penalty * _jerk_gram(m))
    velocity = solution[:, :1] + np.concatenate([np.zeros((count, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)], axis=1)
    # curvature: heading displacement_t = kappa0 v_t dt + sum_{j<t} kappa_rate_j v_t dt^2 (for t >= 1)
    heading_step = _angle_diff(step[..., 2])
    design = np.broadcast_to(np.tri(m, m), (count, m, m)) * (velocity[..., None] * dt**2)
    design[:, :, 0] = velocity * dt
    penalty = model.curvature_rate_penalty * np.eye(m)
    penalty[0, 0] = model.initial_curvature_penalty
    solution = _regularised_least_squares(design, heading_step, penalty)
    curvature = solution[:, :1] + np.concatenate([np.zeros((count, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


@functools.lru_cache(maxsize=4)
def _jerk_gram(m: int) -> np.ndarray:
    """D'D for D the differences of consecutive accelerations (solution entries 1..m-1), built without
    a BLAS product (see `_regularised_least_squares`)."""
    jerk = np.diff(np.eye(m)[1:], axis=0)
    return np.einsum("ij,ik->jk", jerk, jerk)


def _regularised_least_squares(design: np.ndarray, target: np.ndarray, penalty: np.ndarray) -> np.ndarray:
    """argmin |A x - y|^2 + x' P x for each of K designs (K, R, M) and targets (K, R), P (M, M).

    Solved in torch (float64), so that the planner's thread setting applies: numpy's BLAS would start
    threads of its own for these products and, contending with the network's, take ~10x as long."""
    a = torch.from_numpy(np.ascontiguousarray(design))
    transposed = a.transpose(1, 2)
    y = torch.from_numpy(np.ascontiguousarray(target))[..., None]
    return torch.linalg.solve(transposed @ a + torch.from_numpy(penalty), transposed @ y)[..., 0].numpy()


class _LateralSums:
    """The tracker's lateral LQR in closed form. Over its horizon the tracker linearises along the
    speeds v_i = v + c dt i (c: the acceleration command) and the reference curvatures kappa_i; each
    step's transition is I + a_i E01 + b_i E12 (a_i = v_i dt into the lateral error, b_i = a_i / wheel
    base into the heading error) plus -v_i kappa_i dt on the heading error. Products of such matrices
    are I + (sum a) E01 + (sum b) E12 + (sum over later l, earlier m of a_l b_m) E02, so the one-step
    LQR's error and input gain are quadratics in (v, c) whose coefficients are sums over the horizon,
    computed here once (the devkit multiplies the matrices out at every step)."""

    def __init__(self, curvature: np.ndarray, steps: int, model: TrackerModel) -> None:
        self.model = model
        h, dt, length = model.horizon, model.dt, model.wheel_base
        i = np.arange(h, dtype=np.float64)
        later = h - 1 - i  # steps after step i
        later_sum = (h - 1) * h / 2 - i * (i + 1) / 2  # sum of the step indices after i
        earlier_sum = i * (i - 1) / 2  # sum of the step indices before i
        windows = curvature[:, np.minimum(np.arange(steps)[:, None] + np.arange(h), curvature.shape[1] - 1)]  # (K, steps, H)
        self.kappa = [(windows * w).sum(axis=-1) for w in (np.ones(h), i)]  # drift: v K0 + c dt K1
        self.kappa_after = [(windows * w).sum(axis=-1) for w in (later, later_sum + i * later, i * later_sum)]
        self.sum_i, self.sum_ii = i.sum(), (i * i).sum()
        self.before = ((i).sum(), (earlier_sum + i * i).sum(), (i * earlier_sum).sum())  # a_l b_m, l later
        self.gain0 = ((i * later).sum(), (i * (later_sum + i * later)).sum(), (i * i * later_sum).sum())
        self.dt, self.length, self.h = dt, length, h

    def command(self, k: int, lateral: np.ndarray, heading: np.ndarray, steering: np.ndarray, v: np.ndarray,
                c: np.ndarray) -> np.ndarray:
        """The steering rate (K,) at controller step k for the lateral state, speed and acceleration command."""
        dt, length, model = self.dt, self.length, self.model
        cd = c * dt
        sum_a = dt * (self.h * v + cd * self.sum_i)
        drift = dt * (v * self.kappa[0][:, k] + cd * self.kappa[1][:, k])
        drift_after = dt**2 * (v * v * self.kappa_after[0][:, k] + v * cd * self.kappa_after[1][:, k]
                               + cd * cd * self.kappa_after[2][:, k])
        a_before_b = dt**2 / length * (v * v * self.before[0] + v * cd * self.before[1] + cd * cd * self.before[2])
        error_lateral = lateral + sum_a * heading + a_before_b * steering - drift_after
        error_heading = _angle_diff(heading + sum_a / length * steering - drift)
        error_steering = _angle_diff(steering)
        gain_lateral = dt**3 / length * (v * v * self.gain0[0] + v * cd * self.gain0[1] + cd * cd * self.gain0[2])
        gain_heading = dt**2 / length * (v * self.sum_i + cd * self.sum_ii)
        gain_steering = dt * self.h
        q = model.q_lateral
        numerator = q[0] * gain_lateral * error_lateral + q[1] * gain_heading * error_heading \
            + q[2] * gain_steering * error_steering
        denominator = q[0] * gain_lateral**2 + q[1] * gain_heading**2 + q[2] * gain_steering**2 + model.r_lateral
        return -numerator / denominator


def _angle_diff(angle: np.ndarray) -> np.ndarray:
    """Into [-pi, pi), as the devkit's `angle_diff(angle, 0, 2 pi)` and `principal_value`."""
    return (angle + math.pi) % (2 * math.pi) - math.pi
