"""The numpy replay of the two-stage controller against the devkit's own `TwoStageController` pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.common.actor_state.state_representation import TimePoint  # noqa: E402
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters  # noqa: E402
from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel  # noqa: E402
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import (  # noqa: E402
    SimulationIteration,
)
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402

from polaris_planner.nuplan.planning.simulation.planner.tracking_rollout import (  # noqa: E402
    InitialMotion,
    TrackerModel,
    simulate_tracking,
    tracked_step,
)
from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import local_poses, plans_to_local  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import local_plan_states  # noqa: E402
from tests.nuplan.planning.handmade import STEP_US, ego_state  # noqa: E402
from tests.nuplan.planning.test_trajectory_conversion import F, T, _lqr  # noqa: E402

STEPS = 40
PLANS = {  # (current speed, planned ego-frame positions)
    "straight": (8.0, np.stack([8 * T, 0 * T], axis=1)),
    "circle r=30": (6.0, np.stack([30 * np.sin(6 * T / 30), 30 * (1 - np.cos(6 * T / 30))], axis=1)),
    "accelerating s-bend": (5.0, np.stack([5 * T + 0.5 * T**2, 0.02 * T**3 - 0.2 * T**2], axis=1)),
    "start from rest": (0.0, np.stack([0.5 * T**2, 0 * T], axis=1)),
    "standing": (0.1, np.zeros((F, 2))),
}


def _devkit_rollout(state, trajectory):
    """The simulation's own loop: track, then propagate the kinematic bicycle, every 0.1 s."""
    tracker, model = _lqr(), KinematicBicycleModel(get_pacifica_parameters())
    poses = []
    for step in range(STEPS):
        now = SimulationIteration(TimePoint(state.time_us), step)
        after = SimulationIteration(TimePoint(state.time_us + STEP_US), step + 1)
        state = model.propagate_state(state, tracker.track_trajectory(now, after, state, trajectory), TimePoint(STEP_US))
        poses.append([state.rear_axle.x, state.rear_axle.y, state.rear_axle.heading,
                      state.dynamic_car_state.rear_axle_velocity_2d.x])
    return np.array(poses)


def test_all_modes_at_once_match_the_devkit_controller_step_by_step():
    origin = np.array([3.0, 1.0, 0.3])
    plans = plans_to_local(np.stack([xy for _, xy in PLANS.values()]))
    references = np.stack([np.vstack([np.zeros(3), local_poses(plan, F)]) for plan in plans])
    for (name, (speed, _)), plan, k in zip(PLANS.items(), plans, range(len(PLANS))):
        state = ego_state(*origin, speed=speed)
        expected = _devkit_rollout(state, InterpolatedTrajectory(local_plan_states(plan, F, state)))
        rollout = simulate_tracking(references[k:k + 1], InitialMotion(speed, 0.0, 0.0, 0.0), STEPS,
                                    TrackerModel.from_devkit(get_pacifica_parameters()))
        c, s = math.cos(origin[2]), math.sin(origin[2])
        x, y = rollout.x[0, 1:], rollout.y[0, 1:]
        global_xy = np.stack([origin[0] + c * x - s * y, origin[1] + s * x + c * y], axis=1)
        np.testing.assert_allclose(global_xy, expected[:, :2], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(rollout.heading[0, 1:] + origin[2], expected[:, 2], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(rollout.speed[0, 1:], expected[:, 3], atol=1e-9, err_msg=name)
    together = simulate_tracking(references, InitialMotion(5.0, 0.0, 0.0, 0.0), STEPS,
                                 TrackerModel.from_devkit(get_pacifica_parameters()))
    alone = simulate_tracking(references[2:3], InitialMotion(5.0, 0.0, 0.0, 0.0), STEPS,
                              TrackerModel.from_devkit(get_pacifica_parameters()))
    np.testing.assert_allclose(together.x[2], alone.x[0], atol=1e-12)


def test_parameters_come_from_the_devkit_config():
    model = TrackerModel.from_devkit(get_pacifica_parameters())
    assert (model.q_longitudinal, model.r_longitudinal, model.r_lateral, model.horizon) == (10.0, 1.0, 1.0, 10)
    assert model.q_lateral.tolist() == [1.0, 10.0, 0.0] and model.wheel_base == pytest.approx(3.089)


def test_the_devkit_free_constants_are_the_devkit_config():
    vehicle = get_pacifica_parameters()
    devkit, default = TrackerModel.from_devkit(vehicle), TrackerModel.nuplan_default(vehicle.wheel_base)
    for name in TrackerModel.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(default, name), getattr(devkit, name), err_msg=name)


def test_replanning_every_step_matches_the_devkit_simulation_loop():
    """Closed loop: every 0.1 s a new plan from the current state, tracked for one step (the steering
    angle and acceleration carried over), as `polaris_planner.closed_loop` drives."""
    speed, xy = PLANS["accelerating s-bend"]
    plan = plans_to_local(xy[None])[0]
    reference = np.vstack([np.zeros(3), local_poses(plan, F)])
    tracker, bicycle = _lqr(), KinematicBicycleModel(get_pacifica_parameters())
    model = TrackerModel.nuplan_default(get_pacifica_parameters().wheel_base)
    state = ego_state(3.0, 1.0, 0.3, speed=speed)
    pose, motion = np.array([3.0, 1.0, 0.3]), InitialMotion(speed, 0.0, 0.0, 0.0)
    for step in range(20):
        now = SimulationIteration(TimePoint(state.time_us), step)
        after = SimulationIteration(TimePoint(state.time_us + STEP_US), step + 1)
        trajectory = InterpolatedTrajectory(local_plan_states(plan, F, state))
        state = bicycle.propagate_state(state, tracker.track_trajectory(now, after, state, trajectory), TimePoint(STEP_US))
        local, motion = tracked_step(reference, motion, model)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = np.array([pose[0] + c * local[0] - s * local[1], pose[1] + s * local[0] + c * local[1], pose[2] + local[2]])
        np.testing.assert_allclose(pose[:2], [state.rear_axle.x, state.rear_axle.y], atol=1e-8, err_msg=f"step {step}")
        assert motion.steering_angle == pytest.approx(state.tire_steering_angle, abs=1e-9)
        assert motion.speed == pytest.approx(state.dynamic_car_state.rear_axle_velocity_2d.x, abs=1e-9)


def test_too_short_references_are_refused():
    with pytest.raises(ValueError, match="at least 41"):
        simulate_tracking(np.zeros((1, 30, 3)), InitialMotion(0.0, 0.0, 0.0, 0.0), STEPS,
                          TrackerModel.from_devkit(get_pacifica_parameters()))
