"""The trajectory conversion's maths on plain arrays (no devkit needed): smoothing, forward-only paths,
standstill, braking and the speed / yaw-rate / steering profiles the states carry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from polaris_planner.nuplan.planning.simulation.planner.plan_kinematics import (
    ConversionConfig,
    NonFiniteTrajectoryError,
    braking_poses,
    forward_only,
    plan_to_local,
    plans_to_local,
    smooth_path,
    state_profile,
)

F = 80
T = np.arange(1, F + 1) * 0.1
WHEEL_BASE = 3.089  # the Pacifica's, as the planner passes it
RAW = ConversionConfig(smoothing_window=0)


def planned_poses(xy: np.ndarray, config: ConversionConfig):
    """(poses, arc) of a converted plan, None for a stop."""
    plan = plan_to_local(xy, config)
    return None if plan is None else (plan.poses, plan.arc)


def test_straight_plan_keeps_its_heading_speed_and_length():
    local, arc = planned_poses(np.stack([5.0 * T, np.zeros(F)], axis=1), ConversionConfig())
    np.testing.assert_allclose(local[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(arc[-1], 40.0, atol=1e-9)
    profile = state_profile(local, arc, 5.0, WHEEL_BASE, ConversionConfig())
    np.testing.assert_allclose(profile.speed, 5.0, atol=1e-6)
    np.testing.assert_allclose(profile.steering, 0.0, atol=1e-9)


def test_a_circle_gives_its_yaw_rate_and_steering_angle():
    radius, speed = 20.0, 6.0
    angle = speed * T / radius
    plan = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)  # left turn
    local, arc = planned_poses(plan, RAW)
    np.testing.assert_allclose(np.unwrap(local[:-1, 2]), angle[:-1], atol=0.02)
    profile = state_profile(local, arc, speed, WHEEL_BASE, RAW)
    np.testing.assert_allclose(profile.yaw_rate[2:-2], speed / radius, rtol=0.02)
    np.testing.assert_allclose(profile.steering[2:-2], math.atan(WHEEL_BASE / radius), rtol=0.02)
    np.testing.assert_allclose(profile.speed[1:-1], speed, rtol=0.01)
    smoothed, _ = planned_poses(plan, ConversionConfig())  # the default smooths first and keeps the path
    np.testing.assert_allclose(smoothed[:, :2], plan, atol=0.05)


def test_smoothing_removes_sideways_jitter_and_leaves_lines_and_parabolas():
    rng = np.random.default_rng(1)
    straight = np.stack([8.0 * T, np.zeros(F)], axis=1)
    jittered = straight + np.stack([np.zeros(F), rng.normal(scale=0.01 * straight[:, 0])], axis=1)  # 1 cm per m
    raw, _ = planned_poses(jittered, RAW)
    smooth, _ = planned_poses(jittered, ConversionConfig())
    assert np.abs(smooth[:, 2]).mean() < 0.3 * np.abs(raw[:, 2]).mean()
    assert np.abs(smooth[:, 1]).mean() < np.abs(jittered[:, 1]).mean()
    for count in (2, 3, 4, F):
        line = straight[:count] + [0.0, 0.5] * straight[:count, :1] ** 2 / 100.0
        np.testing.assert_allclose(smooth_path(line, 21, 2), line, atol=1e-9)
    np.testing.assert_allclose(smooth_path(straight[:1], 21, 2), straight[:1])
    with pytest.raises(ValueError, match="odd and above smoothing_order"):
        ConversionConfig(smoothing_window=20)


def test_jitter_at_standstill_is_a_stop_and_creeping_never_reverses():
    rng = np.random.default_rng(0)
    assert planned_poses(rng.normal(scale=0.02, size=(F, 2)), ConversionConfig()) is None
    creep = np.stack([0.1 * T, np.zeros(F)], axis=1)  # 0.1 m/s: 0.8 m in 8 s
    creep[::7] -= [0.03, 0.01]  # backwards jitter
    local, arc = planned_poses(creep, ConversionConfig())
    assert (np.diff(local[:, 0]) >= -1e-9).all() and np.abs(local[:, 2]).max() < 0.2
    assert arc[-1] == pytest.approx(0.8, abs=0.05)
    held = forward_only(np.array([[1.0, 0.0], [0.9, 0.0], [2.0, 0.0]]), 0.1)
    np.testing.assert_allclose(held, [[1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])


def test_bad_plans_are_refused_with_the_reason():
    plan = np.zeros((F, 2))
    plan[5, 1] = np.nan
    with pytest.raises(NonFiniteTrajectoryError, match="1 of 80"):
        planned_poses(plan, ConversionConfig())
    with pytest.raises(ValueError, match=r"\(F, 2\)"):
        planned_poses(np.zeros((F, 3)), ConversionConfig())


def test_braking_stops_after_v_squared_over_two_a():
    config = ConversionConfig(stop_deceleration=3.0)
    local, arc = braking_poses(9.0, F, config)
    assert local[-1, 0] == pytest.approx(13.5) and (np.diff(arc) >= 0).all()
    profile = state_profile(local, arc, 9.0, WHEEL_BASE, config)
    assert profile.speed[0] == 9.0 and profile.speed[-1] == 0.0
    np.testing.assert_allclose(profile.acceleration[2:25], -3.0, atol=1e-9)  # braking until 3 s, then standing
    reversing, _ = braking_poses(-2.0, F, config)  # a negative speed is treated as standing
    np.testing.assert_allclose(reversing, 0.0)


def test_plans_converted_together_equal_each_converted_alone():
    rng = np.random.default_rng(2)
    modes = np.cumsum(rng.normal([0.5, 0.0], 0.05, size=(6, F, 2)), axis=1)
    modes[3] = rng.normal(scale=0.02, size=(F, 2))  # a standstill among them
    together = plans_to_local(modes, ConversionConfig())
    for plan, xy in zip(together, modes):
        alone = plan_to_local(xy, ConversionConfig())
        assert (plan is None) == (alone is None)
        if plan is not None:
            np.testing.assert_allclose(plan.poses, alone.poses, atol=1e-9)  # one filter call for all: rounding apart
    assert together[3] is None


def test_braking_along_a_plan_follows_its_path_and_goes_straight_past_its_end():
    radius = 20.0
    angle = 6.0 * T / radius
    turn = plan_to_local(np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1), RAW)
    local, arc = braking_poses(9.0, F, RAW, along=turn)
    assert arc[-1] == pytest.approx(13.5)
    travelled = local[-1, 2]  # heading after 13.5 m on the circle
    assert travelled == pytest.approx(13.5 / radius, abs=0.01)
    np.testing.assert_allclose(np.hypot(local[:, 0], local[:, 1] - radius), radius, atol=0.01)  # on the circle
    short = plan_to_local(np.stack([0.05 * T, np.zeros(F)], axis=1), RAW)  # 4 m of path, 13.5 m of braking
    local, _ = braking_poses(9.0, F, RAW, along=short)
    assert local[-1, 0] == pytest.approx(13.5) and np.abs(local[:, 1]).max() < 1e-9


def test_forward_only_keeps_a_forward_path_as_it_is_and_holds_each_backward_point():
    """The vectorised shortcut (every step long enough and turning less than 90 degrees) returns the
    same points as the step-by-step rule; a path that breaks either condition takes the rule."""
    turn = np.stack([20.0 * np.sin(0.4 * T), 20.0 * (1 - np.cos(0.4 * T))], axis=1)  # 8 m/s on a 20 m radius
    np.testing.assert_array_equal(forward_only(turn, 0.1), turn)
    short = np.array([[0.05, 0.0], [-0.01, 0.0], [0.2, 0.0]])  # a step below the span, then one back
    np.testing.assert_array_equal(forward_only(short, 0.1), [[0.05, 0.0], [0.05, 0.0], [0.2, 0.0]])
    hook = np.array([[1.0, 0.0], [1.5, 1.0], [0.8, 1.1]])  # the last step turns back by more than 90 degrees
    np.testing.assert_array_equal(forward_only(hook, 0.1), [[1.0, 0.0], [1.5, 1.0], [1.5, 1.0]])
