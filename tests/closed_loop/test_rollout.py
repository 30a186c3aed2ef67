"""Closed-loop rollouts: deterministic, driven by the network or (beta = 1) the expert, stopped at a
collision or off the road, scored with the structure of nuPlan's NR-CLS."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from polaris_planner.closed_loop.rollout import COLLISION, END_OF_WINDOW, OFF_ROAD, Rollout, RolloutConfig, _Stops, drive
from polaris_planner.closed_loop.score import rollout_score
from polaris_planner.worlds.expert import WorldExpert
from tests.worlds.conftest import generated

STEPS = 40


def _drive(network, beta: float, seed: int = 0, steps: int = STEPS):
    scenario = generated("following_lane_with_lead", 0)
    model, checkpoint = network
    expert = WorldExpert(scenario) if beta > 0 else None
    return scenario, drive(scenario, model, checkpoint.feature_config, RolloutConfig(max_steps=steps, expert_probability=beta),
                           np.random.default_rng(seed), expert)


def test_the_network_drives_deterministically(tiny_network):
    _, first = _drive(tiny_network, 0.0)
    _, again = _drive(tiny_network, 0.0)
    assert not first.expert_driven.any() and first.steps >= 1
    assert np.array_equal(first.pose, again.pose) and np.array_equal(first.speed, again.speed)


def test_with_beta_one_the_expert_drives_and_the_ego_stays_on_its_path(tiny_network):
    scenario, rollout = _drive(tiny_network, 1.0)
    assert rollout.expert_driven.all() and rollout.steps == STEPS and rollout.end == END_OF_WINDOW
    logged = scenario.ego.pose[scenario.start_index: scenario.start_index + STEPS + 1]
    # the tracked expert plan from its own states stays within a few decimetres of the logged expert
    assert np.abs(rollout.pose[:, :2] - logged[:, :2]).max() < 0.5
    assert rollout.speed[-1] == pytest.approx(scenario.ego.velocity[scenario.start_index + STEPS, 0], abs=0.5)
    assert rollout_score(scenario, rollout)["score"] > 0.99  # progress within 1 % of the log's


def test_a_mixed_rollout_is_reproducible_from_its_seed(tiny_network):
    _, first = _drive(tiny_network, 0.5, seed=3, steps=20)
    _, again = _drive(tiny_network, 0.5, seed=3, steps=20)
    assert 0 < first.expert_driven.sum() < 20
    assert np.array_equal(first.expert_driven, again.expert_driven) and np.array_equal(first.pose, again.pose)


def test_collisions_and_leaving_the_road_end_a_rollout():
    scenario = generated("following_lane_with_lead", 0)
    stops = _Stops(scenario, 0.3)
    row = scenario.start_index
    assert stops(scenario.ego.pose[row], row) is None
    track = int(np.flatnonzero(scenario.tracks.valid[:, row])[0])
    on_track = scenario.tracks.pose[track, row].copy()
    on_track[:2] -= scenario.ego.vehicle.rear_axle_to_center * np.array([np.cos(on_track[2]), np.sin(on_track[2])])
    assert stops(on_track, row) == COLLISION
    far = scenario.ego.pose[row] + np.array([0.0, 0.0, 0.0])
    far[:2] += 200.0 * np.array([-np.sin(far[2]), np.cos(far[2])])
    assert stops(far, row) == OFF_ROAD


def test_standing_still_scores_zero_and_the_log_scores_one():
    scenario = generated("following_lane_with_lead", 0)
    start, steps = scenario.start_index, 60
    log = Rollout(scenario.metadata.token, start, scenario.ego.pose[start:start + steps + 1], scenario.ego.velocity[start:start + steps + 1, 0],
                  scenario.ego.acceleration[start:start + steps + 1, 0], np.zeros(steps, dtype=bool), 0, END_OF_WINDOW)
    assert rollout_score(scenario, log)["score"] == pytest.approx(1.0)
    standing = dataclasses.replace(log, pose=np.repeat(log.pose[:1], steps + 1, axis=0), speed=np.zeros(steps + 1),
                                   accel=np.zeros(steps + 1))
    assert scenario.ego.velocity[start, 0] > 1.0  # the log drives off
    result = rollout_score(scenario, standing)
    assert result["making_progress"] == 0.0 and result["score"] == 0.0
