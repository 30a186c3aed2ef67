"""Plan -> EgoStates: global frame, the profiles carried into the states, stable at standstill, tracked by the
LQR controller (the maths on plain arrays: test_plan_kinematics.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.common.actor_state.state_representation import TimePoint  # noqa: E402
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters  # noqa: E402
from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel  # noqa: E402
from nuplan.planning.simulation.controller.tracker.lqr import LQRTracker  # noqa: E402
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import (  # noqa: E402
    SimulationIteration,
)
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402

from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import (  # noqa: E402
    ConversionConfig,
    NonFiniteTrajectoryError,
    plan_to_states,
    stopping_states,
)
from tests.nuplan.planning.handmade import START_US, STEP_US, ego_state  # noqa: E402

F = 80
T = np.arange(1, F + 1) * 0.1


def _xy(states):
    return np.array([[s.rear_axle.x, s.rear_axle.y] for s in states])


def _heading(states):
    return np.array([s.rear_axle.heading for s in states])


def _speed(states):
    return np.array([s.dynamic_car_state.rear_axle_velocity_2d.x for s in states])


def test_straight_plan_goes_to_global_coordinates_with_its_speed():
    current = ego_state(100.0, 50.0, heading=np.pi / 2, speed=5.0)
    plan = np.stack([5.0 * T, np.zeros(F)], axis=1)  # straight ahead in the ego frame
    states = plan_to_states(plan, current)
    assert len(states) == F + 1 and states[0] is current
    np.testing.assert_allclose(_xy(states)[-1], [100.0, 90.0], atol=1e-9)
    np.testing.assert_allclose(_heading(states)[1:], np.pi / 2, atol=1e-9)
    np.testing.assert_allclose(_speed(states)[1:], 5.0, atol=1e-6)
    assert [s.time_us for s in states] == [START_US + k * STEP_US for k in range(F + 1)]


def test_curve_headings_follow_the_path_and_the_kinematics_agree():
    radius, speed = 20.0, 6.0
    angle = speed * T / radius
    plan = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)  # left turn
    smoothed = plan_to_states(plan, ego_state(0.0, speed=speed))  # the default: smoothed first
    np.testing.assert_allclose(_xy(smoothed)[1:], plan, atol=0.05)
    np.testing.assert_allclose(np.unwrap(_heading(smoothed)[1:-1]), angle[:-1], atol=0.02)
    # Unsmoothed, the kinematics follow the exact circle.
    states = plan_to_states(plan, ego_state(0.0, speed=speed), ConversionConfig(smoothing_window=0))
    heading = _heading(states)[1:-1]
    np.testing.assert_allclose(np.unwrap(heading), angle[:-1], atol=0.02)
    yaw_rate = np.array([s.dynamic_car_state.angular_velocity for s in states])[2:-2]
    np.testing.assert_allclose(yaw_rate, speed / radius, rtol=0.02)
    steering = np.array([s.tire_steering_angle for s in states])[2:-2]
    np.testing.assert_allclose(steering, math.atan(get_pacifica_parameters().wheel_base / radius), rtol=0.02)
    np.testing.assert_allclose(_speed(states)[1:-1], speed, rtol=0.01)


def test_smoothing_removes_sideways_jitter_and_keeps_the_path():
    rng = np.random.default_rng(1)
    straight = np.stack([8.0 * T, np.zeros(F)], axis=1)
    jittered = straight + np.stack([np.zeros(F), rng.normal(scale=0.01 * straight[:, 0])], axis=1)  # 1 cm per m
    raw = plan_to_states(jittered, ego_state(0.0, speed=8.0), ConversionConfig(smoothing_window=0))
    smooth = plan_to_states(jittered, ego_state(0.0, speed=8.0))
    assert np.abs(_heading(smooth)).mean() < 0.3 * np.abs(_heading(raw)).mean()
    assert np.abs(_xy(smooth)[1:, 1]).mean() < np.abs(jittered[:, 1]).mean()
    np.testing.assert_allclose(_xy(smooth)[-1, 0], 64.0, atol=0.5)


def test_jitter_at_standstill_becomes_a_stop_at_the_current_pose():
    rng = np.random.default_rng(0)
    plan = rng.normal(scale=0.02, size=(F, 2))
    current = ego_state(10.0, 5.0, heading=0.3, speed=0.0)
    states = plan_to_states(plan, current)
    np.testing.assert_allclose(_xy(states), [[10.0, 5.0]] * (F + 1), atol=1e-12)
    np.testing.assert_allclose(_heading(states), 0.3, atol=1e-12)
    np.testing.assert_allclose(_speed(states), 0.0, atol=1e-12)


def test_creeping_keeps_its_heading_and_never_reverses():
    creep = np.stack([0.1 * T, np.zeros(F)], axis=1)  # 0.1 m/s: 0.8 m in 8 s
    creep[::7] -= [0.03, 0.01]  # backwards jitter
    states = plan_to_states(creep, ego_state(0.0, heading=1.0, speed=0.1))
    assert np.abs(_heading(states) - 1.0).max() < 0.2
    progress = np.diff(_xy(states) @ np.array([math.cos(1.0), math.sin(1.0)]))
    assert (progress >= -1e-9).all()


def test_non_finite_plans_are_refused():
    plan = np.zeros((F, 2))
    plan[5, 1] = np.nan
    with pytest.raises(NonFiniteTrajectoryError, match="1 of 80"):
        plan_to_states(plan, ego_state(0.0))


def test_stopping_trajectory_brakes_to_a_standstill():
    config = ConversionConfig(stop_deceleration=3.0)
    states = stopping_states(ego_state(0.0, 0.0, heading=0.0, speed=9.0), F, config)
    speed = _speed(states)
    assert speed[0] == 9.0 and speed[-1] == 0.0
    np.testing.assert_allclose(_xy(states)[-1], [13.5, 0.0], atol=1e-9)  # v^2 / 2a
    assert (np.diff(_xy(states)[:, 0]) >= 0).all()


def _lqr() -> LQRTracker:
    """The tracker of every official nuPlan experiment, from the devkit's own config."""
    import nuplan.planning.script as devkit_script

    folder = Path(devkit_script.__file__).parent / "config" / "simulation" / "ego_controller" / "tracker"
    return instantiate(OmegaConf.load(folder / "lqr_tracker.yaml"))


@pytest.mark.parametrize("speed, radius", [(8.0, None), (6.0, 30.0)])
def test_two_stage_lqr_controller_tracks_the_plan(speed, radius):
    tracker, model = _lqr(), KinematicBicycleModel(get_pacifica_parameters())
    state = ego_state(0.0, speed=speed)
    travelled, headings = [], []
    for step in range(30):  # replan every 0.1 s as the simulation does
        axle = state.rear_axle
        if radius is None:
            local = np.stack([speed * T, np.zeros(F)], axis=1)
        else:  # a circle of `radius` through the ego's current pose, to the left
            angle = speed * T / radius
            local = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)
        trajectory = InterpolatedTrajectory(plan_to_states(local, state))
        now = SimulationIteration(TimePoint(state.time_us), step)
        after = SimulationIteration(TimePoint(state.time_us + STEP_US), step + 1)
        command = tracker.track_trajectory(now, after, state, trajectory)
        state = model.propagate_state(state, command, TimePoint(STEP_US))
        travelled.append(math.hypot(state.rear_axle.x - axle.x, state.rear_axle.y - axle.y))
        headings.append(state.rear_axle.heading)
    assert np.mean(travelled[10:]) == pytest.approx(speed * 0.1, rel=0.05)
    yaw_rate = (headings[-1] - headings[-11]) / 1.0  # once the steering has settled
    assert yaw_rate == pytest.approx(0.0 if radius is None else speed / radius, abs=0.02)
