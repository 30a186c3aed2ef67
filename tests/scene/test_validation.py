"""validate_scenario on in-memory scenarios: each kind of problem is reported by name."""

from __future__ import annotations

import copy
import logging
import pickle

import numpy as np
import pytest

from polaris_planner.scene import ScenarioFormatError, validate_scenario
from polaris_planner.scene.overlaps import overlapping_lanes
from polaris_planner.scene.schema import PolygonArea, Scenario, VehicleParameters
from tests.synthetic import synthetic_builder, synthetic_scenario


@pytest.fixture(scope="module")
def base() -> Scenario:
    return synthetic_scenario()


def _lane(scenario: Scenario, lane_id: str):
    return scenario.map.lane_by_id()[lane_id]


def _block(scenario: Scenario, block_id: str):
    return scenario.map.roadblock_by_id()[block_id]


def _set(obj, **values) -> None:
    for key, value in values.items():
        setattr(obj, key, value)


def _retime(scenario: Scenario, step_us: int) -> None:
    scenario.timestamps_us = scenario.timestamps_us[0] + step_us * np.arange(scenario.num_steps, dtype=np.int64)


def _nan_at(array: np.ndarray, index) -> None:
    array[index] = np.nan


CASES = {
    "dangling successor": (lambda s: _lane(s, "a1").successors.append("x9"), "lane 'a1': successor 'x9' is not a lane"),
    "dangling predecessor": (lambda s: _lane(s, "b2").predecessors.append("x9"), "lane 'b2': predecessor 'x9' is not a lane"),
    "dangling neighbour": (lambda s: _set(_lane(s, "a2"), right_neighbor="x9"), "lane 'a2': right_neighbor 'x9' is not a lane"),
    "unknown roadblock of lane": (lambda s: _set(_lane(s, "a2"), roadblock_id="rb_x"), "lane 'a2': roadblock_id 'rb_x' is not a roadblock"),
    "roadblock lists unknown lane": (lambda s: _block(s, "rb_a").lane_ids.append("x9"), "roadblock 'rb_a': lane 'x9' is not a lane"),
    "roadblock lists foreign lane": (lambda s: _block(s, "rb_a").lane_ids.append("b1"), "roadblock 'rb_a': lists lane 'b1' whose roadblock_id is 'rb_b'"),
    "lane missing from its roadblock": (lambda s: _block(s, "rb_a").lane_ids.remove("a2"), "lane 'a2': has roadblock_id 'rb_a' but is not in that roadblock's lane_ids"),
    "dangling roadblock successor": (lambda s: _block(s, "rb_a").successors.append("rb_x"), "roadblock 'rb_a': successor 'rb_x' is not a roadblock"),
    "connector flag mismatch": (lambda s: _set(_lane(s, "a1"), is_connector=True), "lane 'a1': is_connector=True but its roadblock 'rb_a' has is_connector=False"),
    "crosswalk names unknown lane": (lambda s: s.map.crosswalks[0].lane_ids.append("x9"), "crosswalks 'cw': lane 'x9' is not a lane"),
    "light on unknown lane": (lambda s: s.traffic_lights.lane_ids.__setitem__(0, "x9"), "traffic_lights.lane_ids: 'x9' is not a lane"),
    "light on uncontrolled lane": (lambda s: _set(_lane(s, "c2"), traffic_light_controlled=False), "lane 'c2' has a light but traffic_light_controlled=False"),
    "unknown route roadblock": (lambda s: s.route_roadblock_ids.append("rb_x"), "route_roadblock_ids: roadblock 'rb_x' is unknown"),
    "empty route": (lambda s: s.route_roadblock_ids.clear(), "route_roadblock_ids: empty"),
    "id used in two layers": (lambda s: s.map.crosswalks.append(PolygonArea("a1", s.map.crosswalks[0].polygon.copy())), "map id 'a1' is used twice (lane and crosswalks)"),
    "duplicate track id": (lambda s: s.tracks.track_ids.__setitem__(1, "lead"), "track id 'lead' is used twice"),
    "non-monotonic timestamps": (lambda s: s.timestamps_us.__setitem__(5, s.timestamps_us[3]), "timestamps_us: not increasing: step 4 -> 5"),
    "20 Hz timestamps": (lambda s: _retime(s, 50_000), "timestamps_us: not 10 Hz: step 0 -> 1 is 50000 us, expected 100000 +- 20000 us"),
    "too little history": (lambda s: _set(s, start_index=10), "log too short: start_index 10 leaves 10 history steps, need >= 20"),
    "no step to simulate": (lambda s: _set(s, start_index=250), "log too short: 1 steps from start_index 250 on, need >= 2"),
    "start outside log": (lambda s: _set(s, start_index=400), "start_index 400 is outside the log's 251 steps"),
    "non-finite ego pose": (lambda s: _nan_at(s.ego.pose, (7, 1)), "ego.pose: 1 non-finite values (first at index (7, 1))"),
    "non-finite track velocity": (lambda s: _nan_at(s.tracks.velocity, (2, 3, 0)), "tracks.velocity: 1 non-finite values (first at index (2, 3, 0))"),
    "non-finite centerline": (lambda s: _nan_at(_lane(s, "b1").centerline, (2, 0)), "lane 'b1'.centerline: 1 non-finite values"),
    "non-finite mission goal": (lambda s: _nan_at(s.mission_goal, 2), "mission_goal: 1 non-finite values"),
    "float32 ego pose": (lambda s: _set(s.ego, pose=s.ego.pose.astype(np.float32)), "ego.pose: dtype float32, expected float64"),
    "wrong track pose shape": (lambda s: _set(s.tracks, pose=s.tracks.pose[:, :-1]), "tracks.pose: shape (3, 250, 3), expected (3, 251, 3)"),
    "list instead of array": (lambda s: _set(s, mission_goal=[0.0, 0.0, 0.0]), "mission_goal: expected a numpy array, got list"),
    "float timestamps": (lambda s: _set(s, timestamps_us=s.timestamps_us.astype(np.float64)), "timestamps_us: dtype float64, expected int64"),
    "too few centerline points": (lambda s: _set(_lane(s, "a1"), centerline=_lane(s, "a1").centerline[:1]), "lane 'a1'.centerline: 1 points, need >= 2"),
    "closed ring": (lambda s: _set(s.map.drivable_areas[0], polygon=np.vstack([s.map.drivable_areas[0].polygon, s.map.drivable_areas[0].polygon[:1]])), "drivable_areas 'da'.polygon: ring is closed"),
    "unknown track type": (lambda s: s.tracks.types.__setitem__(1, 9), "tracks.types: track 'walker' has unknown type 9"),
    "unknown light status": (lambda s: s.traffic_lights.status.__setitem__((3, 0), 7), "traffic_lights.status: lane 'c2' at step 3 has unknown status 7"),
    "non-positive box": (lambda s: s.tracks.size.__setitem__((2, 1), 0.0), "tracks.size: track 'cone' has a non-positive box size"),
    "bad speed limit": (lambda s: _set(_lane(s, "a1"), speed_limit=-3.0), "lane 'a1'.speed_limit: -3.0, expected a positive finite m/s value or None"),
    "string flag": (lambda s: _set(_lane(s, "a1"), is_connector="no"), "lane 'a1'.is_connector: expected a bool, got str"),
    "integer track id": (lambda s: s.tracks.track_ids.__setitem__(0, 5), "tracks.track_ids: expected a list of strings"),
    "empty token": (lambda s: _set(s.metadata, token=""), "metadata.token: must not be empty"),
    "map name mismatch": (lambda s: _set(s.map, name="elsewhere"), "map.name 'elsewhere' differs from metadata.map_name 'synthetic_map'"),
    "bad vehicle": (lambda s: _set(s.ego, vehicle=VehicleParameters(wheelbase=-1.0)), "ego.vehicle.wheelbase: -1.0, expected a positive finite number"),
    "unsupported version": (lambda s: _set(s, format_version=2), "format_version 2 is not supported"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_each_problem_is_named(base, name):
    mutate, expected = CASES[name]
    scenario = copy.deepcopy(base)
    mutate(scenario)
    with pytest.raises(ScenarioFormatError) as error:
        validate_scenario(scenario)
    assert expected in str(error.value), str(error.value)


def test_valid_scenario_passes(base):
    validate_scenario(base)


def test_relaxed_length_accepts_short_logs_and_empty_routes(base):
    scenario = copy.deepcopy(base)
    scenario.start_index = 5
    scenario.route_roadblock_ids = []
    validate_scenario(scenario, require_simulation_length=False)


def test_all_problems_of_a_stage_are_reported_together(base):
    scenario = copy.deepcopy(base)
    _lane(scenario, "a1").successors.append("x9")
    scenario.route_roadblock_ids.append("rb_x")
    with pytest.raises(ScenarioFormatError) as error:
        validate_scenario(scenario, source="some/file.polaris.npz")
    assert len(error.value.problems) == 2
    assert str(error.value).startswith("invalid scenario some/file.polaris.npz: lane 'a1'")


def test_not_a_scenario_is_named():
    with pytest.raises(ScenarioFormatError, match="expected a Scenario, got dict"):
        validate_scenario({})


def test_format_error_survives_pickling_with_its_problems():
    # Worker processes (generate, cache building) send errors back pickled.
    error = ScenarioFormatError(["lane '3'.centerline: NaN", "route: empty"], source="x.polaris.npz")
    copy = pickle.loads(pickle.dumps(error))
    assert copy.problems == error.problems and copy.source == error.source and str(copy) == str(error)


def test_a_light_on_an_ordinary_lane_is_refused_and_names_the_connectors_to_use(base):
    scenario = copy.deepcopy(base)
    scenario.traffic_lights.lane_ids[0] = "a2"  # the approach lane of connector c2
    _lane(scenario, "a2").traffic_light_controlled = True
    with pytest.raises(ScenarioFormatError) as caught:
        validate_scenario(scenario)
    assert caught.value.problems == [
        "lane 'a2': traffic_light_controlled (or given a light) but an ordinary lane; lights belong on the lane "
        "connectors they release, as in nuPlan, where the devkit's IDM and metrics look them up: set the light "
        "on its successor connectors ['c2'] instead"
    ]


def test_overlapping_ordinary_lanes_are_valid_and_the_writer_names_them_in_a_warning(caplog):
    from tests.synthetic import ORIGIN

    merging = np.array([[100.0, -8.0], [140.0, -2.0], [200.0, -2.0]]) + ORIGIN  # joins lane a2 from the right
    builder = synthetic_builder().add_lane("ramp", centerline=merging, width=3.5, successors=["c2"])
    with caplog.at_level(logging.WARNING, logger="polaris_planner.scene.overlaps"):
        scenario = builder.build()
    (record,) = caplog.records
    assert "1 pairs of ordinary lanes overlap: 'a2'/'ramp'" in record.getMessage()
    assert [(o.first, o.second) for o in overlapping_lanes(scenario.map)] == [("a2", "ramp")]
    assert 195.0 < overlapping_lanes(scenario.map)[0].area < 260.0  # 60 m x 3.25 m side by side, plus the taper
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="polaris_planner.scene.overlaps"):
        validate_scenario(scenario)  # loading does not pay for the check
    assert caplog.records == []
