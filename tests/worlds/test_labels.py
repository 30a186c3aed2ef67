"""Visited states labelled by the expert become short training scenarios the pipeline reads as is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from polaris_planner.features.cache import SamplingConfig
from polaris_planner.features.config import FeatureConfig
from polaris_planner.scene import load_scenario, save_scenario
from polaris_planner.time_sampling import HISTORY_STEPS
from polaris_planner.worlds.expert import WorldExpert
from polaris_planner.worlds.labels import labelled_scenario

from tests.worlds.conftest import generated


def _shifted_past(scenario, row: int, lateral: float):
    rows = slice(row - HISTORY_STEPS, row + 1)
    pose = scenario.ego.pose[rows].copy()
    pose[:, 0] -= lateral * np.sin(pose[:, 2])
    pose[:, 1] += lateral * np.cos(pose[:, 2])
    return pose, scenario.ego.velocity[rows, 0], scenario.ego.acceleration[rows, 0]


def test_a_visited_state_becomes_one_training_step_labelled_by_the_expert(tmp_path):
    scenario = generated("following_lane_with_lead", 0)
    expert = WorldExpert(scenario)
    row = scenario.start_index + 40
    pose, speed, accel = _shifted_past(scenario, row, 1.0)
    labelled = labelled_scenario(scenario, expert, row, pose, speed, accel)
    path = save_scenario(labelled, tmp_path / f"{labelled.metadata.token}.polaris.npz", require_simulation_length=False)
    loaded = load_scenario(path, require_simulation_length=False)
    assert loaded.num_steps == HISTORY_STEPS + 1 + expert.horizon_steps
    assert SamplingConfig().steps(loaded.num_steps, FeatureConfig()) == [HISTORY_STEPS]  # only the visited step
    assert np.array_equal(loaded.ego.pose[: HISTORY_STEPS + 1], pose)  # its own past, as visited
    plan = expert.plan(row, pose[-1], speed[-1], accel[-1])
    assert np.array_equal(loaded.ego.pose[HISTORY_STEPS + 1 :], plan.pose[1:])  # the expert's answer as the future
    assert np.array_equal(loaded.tracks.pose, scenario.tracks.pose[:, row - HISTORY_STEPS : row + expert.horizon_steps + 1])
    assert loaded.metadata.token != scenario.metadata.token and loaded.metadata.map_name == scenario.metadata.map_name
    # the label leads back onto the lane the log drove: 1 m off now, on it at the end of the plan
    end = loaded.ego.pose[-1, :2]
    assert np.linalg.norm(scenario.ego.pose[:, :2] - end, axis=1).min() < 0.6
    assert math.hypot(*(loaded.ego.pose[HISTORY_STEPS, :2] - scenario.ego.pose[row, :2])) == pytest.approx(1.0)


def test_states_without_room_for_history_or_future_are_refused():
    scenario = generated("following_lane_with_lead", 0)
    expert = WorldExpert(scenario)
    pose, speed, accel = _shifted_past(scenario, scenario.start_index, 0.0)
    with pytest.raises(ValueError, match="rows"):
        labelled_scenario(scenario, expert, scenario.start_index, pose[1:], speed[1:], accel[1:])
    with pytest.raises(ValueError, match="no full history"):
        labelled_scenario(scenario, expert, scenario.num_steps - 10, pose, speed, accel)
