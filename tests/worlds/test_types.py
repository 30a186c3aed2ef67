"""Each scenario type shows its defining behaviour in its builder's first attempt, unfiltered (the
generator would discard an attempt that failed `behaviours.py`). The measurements here are written
independently of `behaviours.py`, from the logged arrays and the map (rear-axle frame instead of the
box centre, yaw rates from poses instead of logged accelerations, lanes from polygons), at the
thresholds docs/worlds.md states, never looser than the generator's."""

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import TrackType
from polaris_planner.time_sampling import FUTURE_STEPS, HISTORY_STEPS, SIMULATION_STEPS
from polaris_planner.worlds import SCENARIO_TYPES, behaviour_problems, supported_types

from tests.worlds.conftest import SEEDS, unfiltered

SEED = SEEDS[0]


def _window(scenario):
    first, last = scenario.simulation_range
    return slice(first, last + 1)


def _speed(scenario):
    return scenario.ego.velocity[:, 0]


def _relative(scenario):
    """(N, T, 2) track centres in the frame of the ego's rear axle."""
    pose = scenario.ego.pose
    delta = scenario.tracks.pose[..., :2] - pose[None, :, :2]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    return np.stack([c * delta[..., 0] + s * delta[..., 1], -s * delta[..., 0] + c * delta[..., 1]], axis=-1)


def _ahead_in_lane(scenario, max_distance):
    rel = _relative(scenario)
    vehicles = (scenario.tracks.types == int(TrackType.VEHICLE))[:, None]
    return vehicles & scenario.tracks.valid & (rel[..., 0] > 3.0) & (rel[..., 0] < max_distance) & (np.abs(rel[..., 1]) < 1.8)


def _yaw_change(scenario):
    yaw = np.unwrap(scenario.ego.pose[_window(scenario), 2])
    return yaw - yaw[0]


def test_all_fourteen_types_are_supported():
    assert len(SCENARIO_TYPES) == 14 and supported_types() == list(SCENARIO_TYPES)


@pytest.mark.parametrize("scenario_type", SCENARIO_TYPES)
def test_type_is_tagged_long_enough_and_passes_its_behaviour_test(scenario_type):
    scenario = unfiltered(scenario_type, SEED)
    assert scenario.metadata.scenario_type == scenario_type
    assert scenario.metadata.seed == SEED and len(scenario.metadata.token) == 16
    assert scenario.num_steps >= HISTORY_STEPS + SIMULATION_STEPS + FUTURE_STEPS + 1
    assert scenario.start_index >= HISTORY_STEPS
    assert behaviour_problems(scenario) == []


def test_following_lane_with_lead():
    s = unfiltered("following_lane_with_lead", SEED)
    led = _ahead_in_lane(s, 40.0)[:, _window(s)].any(axis=0)
    assert led.mean() > 0.6 and _speed(s)[_window(s)].min() > 1.0


def test_stopping_with_lead():
    s = unfiltered("stopping_with_lead", SEED)
    v = _speed(s)
    first, last = s.simulation_range
    assert v[first] > 2.0
    stop = first + int(np.argmax(v[first : last + 1] < 0.3))
    assert v[stop] < 0.3
    lead = _ahead_in_lane(s, 20.0)[:, stop]
    assert lead.any() and (np.linalg.norm(s.tracks.velocity[lead, stop], axis=-1) < 0.5).all()


@pytest.mark.parametrize("scenario_type, sign", [("starting_left_turn", 1.0), ("starting_right_turn", -1.0)])
def test_starting_turns_begin_at_standstill(scenario_type, sign):
    s = unfiltered(scenario_type, SEED)
    assert _speed(s)[s.start_index] < 0.3
    assert (sign * _yaw_change(s)).max() > np.radians(60)


def test_starting_straight_through_a_signalised_intersection():
    s = unfiltered("starting_straight_traffic_light_intersection_traversal", SEED)
    assert _speed(s)[s.start_index] < 0.3
    assert np.abs(_yaw_change(s)).max() < np.radians(30)
    box = shapely.union_all([Polygon(a.polygon) for a in s.map.intersections])
    xy = s.ego.pose[_window(s), :2]
    assert shapely.contains_xy(box, xy[:, 0], xy[:, 1]).any()
    assert s.traffic_lights.lane_ids and (s.traffic_lights.status[s.start_index] == 2).any()


def _enters_a_neighbouring_lane(s):
    """Whether the ego's rear axle moves from a lane into one beside a lane it drove in (lane polygons)."""
    lanes = s.map.lane_by_id()
    polygons = {i: Polygon(np.concatenate([l.left_boundary, l.right_boundary[::-1]])) for i, l in lanes.items() if not l.is_connector}
    xy = s.ego.pose[_window(s), :2]
    under = []
    for point in xy:
        inside = [i for i, poly in polygons.items() if poly.contains(shapely.Point(point))]
        under.append(inside[0] if inside else None)
    sides = {lanes[i].left_neighbor for i in under if i} | {lanes[i].right_neighbor for i in under if i}
    return any(i in sides for i in under if i)


def test_changing_lane():
    assert _enters_a_neighbouring_lane(unfiltered("changing_lane", SEED)), "the ego never enters a lane beside one it drove in"


def test_what_the_generator_rejected_for_changing_lane_really_keeps_its_lane():
    # seed 2's first attempt is the one the generator discards (tests/worlds/test_checks.py); measured
    # here independently, it has no lane change and the attempt the generator returns has one.
    assert not _enters_a_neighbouring_lane(unfiltered("changing_lane", 2, 0))
    assert _enters_a_neighbouring_lane(unfiltered("changing_lane", 2, 1))


def test_high_lateral_acceleration():
    s = unfiltered("high_lateral_acceleration", SEED)
    v = _speed(s)[_window(s)]
    yaw_rate = np.gradient(np.unwrap(s.ego.pose[_window(s), 2])) / 0.1
    assert np.abs(v * yaw_rate).max() > 1.5


def test_high_magnitude_speed():
    assert _speed(unfiltered("high_magnitude_speed", SEED))[_window(unfiltered("high_magnitude_speed", SEED))].max() > 15.0


def test_low_magnitude_speed():
    v = _speed(unfiltered("low_magnitude_speed", SEED))[_window(unfiltered("low_magnitude_speed", SEED))]
    assert np.mean((v > 0.3) & (v < 4.0)) > 0.5


def test_near_multiple_vehicles():
    s = unfiltered("near_multiple_vehicles", SEED)
    w = _window(s)
    distance = np.linalg.norm(_relative(s)[:, w], axis=-1)
    vehicles = (s.tracks.types == int(TrackType.VEHICLE))[:, None] & s.tracks.valid[:, w]
    assert (vehicles & (distance < 20.0)).sum(axis=0).max() >= 6


def test_stationary_in_traffic():
    s = unfiltered("stationary_in_traffic", SEED)
    w = _window(s)
    stopped = _speed(s)[w] < 0.3
    assert stopped.sum() * 0.1 >= 5.0
    distance = np.linalg.norm(_relative(s)[:, w], axis=-1)
    vehicles = (s.tracks.types == int(TrackType.VEHICLE))[:, None] & s.tracks.valid[:, w]
    around = (vehicles & (distance < 20.0)).sum(axis=0)
    assert np.median(around[stopped]) >= 3


def test_behind_long_vehicle():
    s = unfiltered("behind_long_vehicle", SEED)
    long = (s.tracks.size[:, 0] >= 10.0)[:, None]
    behind = (_ahead_in_lane(s, 40.0) & long)[:, _window(s)].any(axis=0)
    assert behind.sum() * 0.1 >= 3.0


def test_waiting_for_pedestrian_to_cross():
    s = unfiltered("waiting_for_pedestrian_to_cross", SEED)
    w = _window(s)
    walks = shapely.union_all([Polygon(a.polygon) for a in s.map.crosswalks])
    peds = s.tracks.types == int(TrackType.PEDESTRIAN)
    waiting = []
    for t in range(w.start, w.stop):
        xy = s.tracks.pose[peds, t, :2]
        on = shapely.contains_xy(walks, xy[:, 0], xy[:, 1]) & (np.linalg.norm(xy - s.ego.pose[t, :2], axis=1) < 20.0)
        waiting.append(_speed(s)[t] < 0.3 and on.any())
    assert any(waiting)
    assert _speed(s)[w.start + int(np.argmax(waiting)) :].max() > 2.0  # and drives on afterwards


def test_traversing_pickup_dropoff():
    s = unfiltered("traversing_pickup_dropoff", SEED)
    zone = shapely.union_all([Polygon(a.polygon) for a in s.map.pickup_dropoffs])
    xy = s.ego.pose[_window(s), :2]
    inside = shapely.contains_xy(zone, xy[:, 0], xy[:, 1]) & (_speed(s)[_window(s)] > 0.3)
    assert inside.any()


def test_behaviour_test_rejects_a_scenario_of_another_type():
    s = unfiltered("high_magnitude_speed", SEED)
    s.metadata.scenario_type = "stationary_in_traffic"
    try:
        assert behaviour_problems(s) != []
    finally:
        s.metadata.scenario_type = "high_magnitude_speed"
