"""The sanity checks pass the builders' unfiltered output, agree with an independent measurement, catch
planted faults of every kind they cover, and are what the generator rejects attempts on."""

import copy

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import LightStatus
from polaris_planner.worlds import behaviour_problems, check_scenario, generate_scenario, supported_types
from polaris_planner.worlds.checks import ego_boxes, track_boxes

from tests.worlds.conftest import SEEDS, unfiltered


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("scenario_type", supported_types())
def test_the_builders_first_attempts_pass_every_check_unfiltered(scenario_type, seed):
    assert check_scenario(unfiltered(scenario_type, seed)) == []


def _overlaps_by_shapely(scenario):
    """(track index, step) pairs where the ego's and a track's boxes share area, by shapely polygons."""
    ego, tracks = ego_boxes(scenario), track_boxes(scenario)
    pairs = set()
    for k, t in zip(*np.nonzero(scenario.tracks.valid)):
        if Polygon(ego[t]).intersection(Polygon(tracks[k, t])).area > 1e-9:
            pairs.add((int(k), int(t)))
    return pairs


@pytest.mark.parametrize("scenario_type", ["following_lane_with_lead", "near_multiple_vehicles", "stationary_in_traffic"])
def test_collision_and_drivable_checks_agree_with_shapely_on_unfiltered_scenarios(scenario_type):
    scenario = unfiltered(scenario_type, SEEDS[0])
    assert _overlaps_by_shapely(scenario) == set()
    area = shapely.union_all([Polygon(a.polygon) for a in scenario.map.drivable_areas]).buffer(0.05)
    corners = ego_boxes(scenario).reshape(-1, 2)
    assert shapely.contains_xy(area, corners[:, 0], corners[:, 1]).all()
    # and the same measurement sees the collision the check reports once one is planted
    planted = copy.deepcopy(scenario)
    k, t = 0, planted.start_index + 20
    planted.tracks.pose[k, t, :2] = ego_boxes(planted)[t].mean(axis=0)
    planted.tracks.valid[k, t] = True
    assert (k, t) in _overlaps_by_shapely(planted)
    assert f"ego collides with {planted.tracks.track_ids[k]} at step {t}" in " ".join(check_scenario(planted))


def test_the_generator_rejects_an_attempt_without_the_types_behaviour_and_returns_the_next():
    # changing_lane seed 2: the first attempt is sound but the ego never changes lane; the generator
    # discards it and returns the second attempt, bit for bit.
    first, second = unfiltered("changing_lane", 2, 0), unfiltered("changing_lane", 2, 1)
    assert check_scenario(first) == []
    assert behaviour_problems(first) == ["changing_lane: the ego never moves into a neighbouring lane"]
    assert behaviour_problems(second) == [] and check_scenario(second) == []
    returned = generate_scenario("changing_lane", 2)
    assert np.array_equal(returned.ego.pose, second.ego.pose)
    assert not np.array_equal(returned.ego.pose, first.ego.pose)


@pytest.fixture
def clean():
    scenario = copy.deepcopy(unfiltered("following_lane_with_lead", SEEDS[0]))
    assert check_scenario(scenario) == []  # every fault below is the planted one
    return scenario


def _has(problems, words):
    return any(words in p for p in problems)


def test_planted_collision_is_found(clean):
    t = clean.start_index + 40
    center = ego_boxes(clean)[t].mean(axis=0)
    clean.tracks.pose[0, t, :2] = center
    clean.tracks.valid[0, t] = True
    assert _has(check_scenario(clean), f"ego collides with {clean.tracks.track_ids[0]} at step {t}")


def test_planted_overlap_at_start_is_found(clean):
    t = clean.start_index
    clean.tracks.pose[0, t, :2] = ego_boxes(clean)[t].mean(axis=0) + np.array([1.0, 0.5])
    clean.tracks.valid[0, t] = True
    assert _has(check_scenario(clean), "overlap at the start")


def test_planted_overspeed_is_found(clean):
    t = clean.start_index + 10
    clean.ego.velocity[t, 0] = 40.0
    assert _has(check_scenario(clean), "exceeds the limit") and _has(check_scenario(clean), f"at step {t}")


def test_planted_excursion_off_the_road_is_found(clean):
    t = clean.start_index + 60
    heading = clean.ego.pose[t, 2]
    clean.ego.pose[t, :2] += 30.0 * np.array([-np.sin(heading), np.cos(heading)])
    assert _has(check_scenario(clean), f"leaves the drivable area at step {t}")


def test_planted_harsh_braking_is_found(clean):
    clean.ego.acceleration[clean.start_index + 5, 0] = -6.0
    problems = check_scenario(clean)
    assert _has(problems, "longitudinal acceleration") and _has(problems, "jerk")


def test_planted_reversing_and_slip_are_found(clean):
    t = clean.start_index + 30
    clean.ego.velocity[t, 0] = -1.0
    clean.ego.pose[t + 50, :2] += 0.4 * np.array([-np.sin(clean.ego.pose[t + 50, 2]), np.cos(clean.ego.pose[t + 50, 2])])
    problems = check_scenario(clean)
    assert _has(problems, "drives backwards") and _has(problems, "slides sideways")


def test_broken_route_is_found(clean):
    clean.route_roadblock_ids = clean.route_roadblock_ids[::-1]
    assert _has(check_scenario(clean), "are not connected")


def test_running_a_red_light_is_found():
    scenario = copy.deepcopy(unfiltered("starting_straight_traffic_light_intersection_traversal", SEEDS[0]))
    assert check_scenario(scenario) == []
    scenario.traffic_lights.status[:] = int(LightStatus.RED)
    assert _has(check_scenario(scenario), "on red")


def test_truncated_log_is_reported(clean):
    clean.timestamps_us = clean.timestamps_us[:100]
    assert _has(check_scenario(clean), "fewer than")


def test_an_ego_that_never_moves_is_reported(clean):
    clean.ego.pose[:] = clean.ego.pose[clean.start_index]
    clean.ego.velocity[:] = 0.0
    clean.ego.acceleration[:] = 0.0
    assert _has(check_scenario(clean), "ego travels only 0.0 m")
