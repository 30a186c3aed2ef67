"""The any-state expert: the generator's driver asked from logged and from arbitrary ego states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from polaris_planner.time_sampling import DT, FUTURE_STEPS
from polaris_planner.worlds import WorldConfig
from polaris_planner.worlds.expert import WorldExpert

from tests.worlds.conftest import generated


def _lateral_offset(xy: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline `path` (the logged ego path: the lane's centre here)."""
    a, d = path[:-1], np.diff(path, axis=0)
    t = np.clip(((xy[:, None] - a[None]) * d[None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-12)[None], 0, 1)
    return np.linalg.norm(a[None] + t[..., None] * d[None] - xy[:, None], axis=-1).min(axis=1)


@pytest.mark.parametrize("scenario_type", ["following_lane_with_lead", "starting_left_turn", "stopping_with_lead"])
def test_from_logged_states_the_plan_is_the_log(scenario_type):
    scenario = generated(scenario_type, 0)
    expert = WorldExpert(scenario)
    for row in (scenario.start_index, scenario.start_index + 60, scenario.start_index + 120):
        ego = scenario.ego
        plan = expert.plan(row, ego.pose[row], ego.velocity[row, 0], ego.acceleration[row, 0])
        assert plan.pose.shape == (FUTURE_STEPS + 1, 3)
        logged = ego.pose[row : row + 31, :2]
        assert np.linalg.norm(plan.pose[:31, :2] - logged, axis=1).max() < 0.3, (scenario_type, row)
        assert np.abs(plan.speed[:31] - ego.velocity[row : row + 31, 0]).max() < 0.3


def _offset_start(scenario, row: int, lateral: float, turn: float):
    x, y, heading = scenario.ego.pose[row]
    return np.array([x - lateral * math.sin(heading), y + lateral * math.cos(heading), heading + turn])


def test_returns_smoothly_to_the_lane_over_a_distance_that_grows_with_speed():
    scenario = generated("following_lane_with_lead", 0)
    expert = WorldExpert(scenario)
    row = scenario.start_index
    path = scenario.ego.pose[row:, :2]
    start = _offset_start(scenario, row, 1.5, 0.1)
    rejoined = {}
    for speed in (4.0, 12.0):
        plan = expert.plan(row, start, speed, 0.0)
        assert np.allclose(plan.pose[0, :2], start[:2], atol=1e-6)  # it starts where the ego is,
        assert abs(plan.pose[0, 2] - start[2]) < 0.03  # heading where it heads (paths are sampled every 0.5 m)
        offset = _lateral_offset(plan.pose[:, :2], path)
        assert offset.max() < 1.5 + 0.1 * 3.0 * speed  # the heading error is turned out within the return
        assert offset[-1] < 0.05  # back on the lane's centre
        turns = np.abs(np.diff(np.unwrap(plan.pose[:, 2])))
        assert turns.max() < WorldConfig().expert.driver.yaw_rate * DT  # within the driver's yaw-rate bound
        travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan.pose[:, :2], axis=0), axis=1))])
        rejoined[speed] = travelled[np.argmax(offset < 0.2)]
    assert rejoined[12.0] > 1.8 * rejoined[4.0]


def test_sets_off_when_standing_after_the_light_turned_green():
    scenario = generated("starting_straight_traffic_light_intersection_traversal", 0)
    expert = WorldExpert(scenario)
    speed = scenario.ego.velocity[:, 0]
    first, _ = scenario.simulation_range
    moving = np.nonzero((np.arange(len(speed)) > first) & (speed > 3.0))[0][0]  # the log is under way again
    plan = expert.plan(int(moving), scenario.ego.pose[moving], 0.0, 0.0)
    assert plan.speed[0] == 0.0 and plan.speed[-1] > 3.0
    assert np.all(np.diff(plan.speed[:40]) > -1e-9)  # nothing ahead makes it wait


def test_a_state_off_the_route_still_gets_a_plan():
    scenario = generated("following_lane_with_lead", 0)
    expert = WorldExpert(scenario)
    start = _offset_start(scenario, scenario.start_index, 6.0, 0.0)  # beyond the lane, maybe on another
    plan = expert.plan(scenario.start_index, start, 8.0, 0.0)
    assert np.isfinite(plan.pose).all() and plan.pose.shape == (FUTURE_STEPS + 1, 3)


LANE_CHANGE = ("changing_lane", 3952885737)  # seed 0's second changing_lane (run_benchmark --per-type 2): a parked car


def test_asked_again_every_step_it_goes_through_with_a_lane_change():
    """Driving the expert's own next state, replanned every step, changes lanes as the log does (a lane
    change restarted at every step would never leave its lane and end behind the parked car)."""
    scenario = generated(*LANE_CHANGE)
    expert = WorldExpert(scenario)
    ego, row = scenario.ego, scenario.start_index
    pose, speed, accel = ego.pose[row], ego.velocity[row, 0], 0.0
    for k in range(45):
        plan = expert.plan(row + k, pose, speed, accel)
        pose, speed, accel = plan.pose[1], plan.speed[1], plan.accel[1]
    assert np.linalg.norm(ego.pose[row + 45, :2] - ego.pose[row, :2]) > 20.0  # the log's ego is well under way,
    apart = np.linalg.norm(pose[:2] - ego.pose[row + 45, :2])
    assert apart < 1.5 and speed > 0.8 * ego.velocity[row + 45, 0]  # beside it on the new lane, not braking behind
