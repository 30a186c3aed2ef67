"""ScenarioBuilder: the defaults it derives for recorded logs, and the errors it names."""

from __future__ import annotations

import numpy as np
import pytest

from polaris_planner.scene import ScenarioBuilder, ScenarioFormatError
from polaris_planner.scene.schema import LightStatus, TrackType
from tests.synthetic import ORIGIN, STEPS, synthetic_builder, synthetic_scenario

T0_US = 1_000_000


def _short_builder(steps: int = 30) -> ScenarioBuilder:
    builder = ScenarioBuilder("tok", "unknown", "log", "map")
    builder.set_timestamps(T0_US + 100_000 * np.arange(steps), 10)
    xs = ORIGIN[0] + 5.0 * 0.1 * np.arange(steps)
    builder.set_ego(np.stack([xs, np.full(steps, ORIGIN[1]), np.zeros(steps)], axis=1))
    return builder


def _straight(y: float, x0: float = 0.0, x1: float = 50.0, points: int = 6) -> np.ndarray:
    return ORIGIN + np.stack([np.linspace(x0, x1, points), np.full(points, y)], axis=1)


def test_centerline_is_the_mean_of_boundaries_resampled_by_arc_length():
    left = _straight(2.0, points=3)
    right = _straight(-1.0, points=7)
    scenario = _short_builder().add_lane("l", left_boundary=left, right_boundary=right).build(require_simulation_length=False)
    center = scenario.map.lanes[0].centerline
    assert center.shape == (7, 2)
    np.testing.assert_allclose(center[:, 1] - ORIGIN[1], 0.5, atol=1e-9)
    np.testing.assert_allclose(center[:, 0] - ORIGIN[0], np.linspace(0.0, 50.0, 7), atol=1e-9)


def test_boundaries_are_offset_by_half_the_width_to_the_left_and_right():
    angle = np.linspace(0.0, np.pi / 2, 20)
    arc = ORIGIN + 30.0 * np.stack([np.sin(angle), 1.0 - np.cos(angle)], axis=1)  # left-turning quarter circle
    scenario = _short_builder().add_lane("l", centerline=arc, width=3.0).build(require_simulation_length=False)
    lane = scenario.map.lanes[0]
    centre = ORIGIN + np.array([0.0, 30.0])
    np.testing.assert_allclose(np.linalg.norm(lane.left_boundary - centre, axis=1), 28.5, atol=0.05)
    np.testing.assert_allclose(np.linalg.norm(lane.right_boundary - centre, axis=1), 31.5, atol=0.05)


def test_lane_without_geometry_is_named():
    with pytest.raises(ScenarioFormatError, match="lane 'l': give left_boundary and right_boundary, or centerline and width"):
        _short_builder().add_lane("l", centerline=_straight(0.0))


def test_neighbours_become_one_roadblock_ordered_left_to_right():
    builder = _short_builder()
    # Each link is recorded on one side only, as in many real maps; "mid" records none itself.
    builder.add_lane("mid", centerline=_straight(0.0), width=3.0, successors=["next"])
    builder.add_lane("left", centerline=_straight(3.0), width=3.0, right_neighbor="mid")
    builder.add_lane("right", centerline=_straight(-3.0), width=3.0, left_neighbor="mid")
    builder.add_lane("next", centerline=_straight(0.0, 50.0, 80.0), width=3.0, predecessors=["mid"])
    builder.add_lane("oncoming", centerline=_straight(6.0)[::-1], width=3.0, left_neighbor="left")
    scenario = builder.build(require_simulation_length=False)
    blocks = {block.id: block for block in scenario.map.roadblocks}
    lanes = scenario.map.lane_by_id()
    assert lanes["left"].roadblock_id == lanes["mid"].roadblock_id == lanes["right"].roadblock_id
    road = blocks[lanes["mid"].roadblock_id]
    assert sorted(road.lane_ids) == ["left", "mid", "right"]
    assert lanes["oncoming"].roadblock_id != road.id
    np.testing.assert_allclose(road.polygon[0] - ORIGIN, [0.0, 4.5], atol=1e-9)
    np.testing.assert_allclose(road.polygon[-1] - ORIGIN, [0.0, -4.5], atol=1e-9)
    assert road.successors == [lanes["next"].roadblock_id]
    assert blocks[lanes["next"].roadblock_id].predecessors == [road.id]


def test_roadblock_named_by_lanes_is_created_from_them():
    builder = _short_builder()
    builder.add_lane("a", centerline=_straight(0.0), width=3.0, roadblock_id="rb", is_connector=True)
    scenario = builder.build(require_simulation_length=False)
    (block,) = scenario.map.roadblocks
    assert block.id == "rb" and block.lane_ids == ["a"] and block.is_connector


def test_roadblock_whose_lanes_cannot_be_ordered_is_named():
    builder = _short_builder()
    builder.add_lane("a", centerline=_straight(0.0), width=3.0)
    builder.add_lane("b", centerline=_straight(3.0), width=3.0)
    builder.add_roadblock("rb", ["a", "b"])
    with pytest.raises(ScenarioFormatError, match=r"roadblock 'rb': cannot order its lanes \['a', 'b'\] left to right.*pass polygon="):
        builder.build(require_simulation_length=False)


def test_ego_velocity_and_acceleration_are_derived_in_the_body_frame():
    steps, speed, radius = 60, 8.0, 40.0
    rate = speed / radius
    times = 0.1 * np.arange(steps)
    heading = rate * times  # counter-clockwise circle, heading along the tangent
    pose = np.stack([ORIGIN[0] + radius * np.sin(heading), ORIGIN[1] + radius * (1 - np.cos(heading)), heading], axis=1)
    builder = ScenarioBuilder("tok", "unknown", "log", "map")
    builder.set_timestamps(T0_US + 100_000 * np.arange(steps), 10).set_ego(pose)
    ego = builder.build(require_simulation_length=False).ego
    inner = slice(2, -2)  # end points use one-sided differences
    np.testing.assert_allclose(ego.velocity[inner], np.tile([speed, 0.0], (steps - 4, 1)), atol=0.01)
    np.testing.assert_allclose(ego.acceleration[inner], np.tile([0.0, speed**2 / radius], (steps - 4, 1)), atol=0.02)


def test_track_velocity_is_derived_per_observed_run_and_unobserved_steps_are_zeroed():
    steps = 30
    pose = np.stack([ORIGIN[0] + 2.0 * 0.1 * np.arange(steps), np.full(steps, ORIGIN[1]), np.zeros(steps)], axis=1)
    pose[10:15] = np.nan
    scenario = _short_builder(steps).add_track(7, "vehicle", None, pose).build(require_simulation_length=False)
    tracks = scenario.tracks
    assert tracks.track_ids == ["7"]
    np.testing.assert_array_equal(tracks.valid[0], np.isfinite(pose[:, 0]))
    np.testing.assert_allclose(tracks.velocity[0, tracks.valid[0]], np.tile([2.0, 0.0], (25, 1)), atol=1e-6)
    assert np.all(tracks.pose[0, 10:15] == 0.0) and np.all(tracks.velocity[0, 10:15] == 0.0)


def test_track_sizes_default_by_type_and_two_values_get_the_types_height():
    steps = 30
    pose = np.tile([ORIGIN[0], ORIGIN[1], 0.0], (steps, 1))
    builder = _short_builder(steps)
    builder.add_track("p", TrackType.PEDESTRIAN, None, pose)
    builder.add_track("v", "VEHICLE", (5.0, 2.1), pose)
    tracks = builder.build(require_simulation_length=False).tracks
    np.testing.assert_array_equal(tracks.size, [[0.6, 0.6, 1.7], [5.0, 2.1, 1.6]])
    np.testing.assert_array_equal(tracks.types, [TrackType.PEDESTRIAN, TrackType.VEHICLE])


def test_unknown_track_type_is_named():
    with pytest.raises(ScenarioFormatError, match="unknown track type 'truck' .known: vehicle, pedestrian, bicycle, static_object"):
        _short_builder().add_track("t", "truck", None, np.zeros((30, 3)))


def test_track_of_wrong_length_is_named():
    builder = _short_builder().add_track("t", "vehicle", None, np.zeros((29, 3)))
    with pytest.raises(ScenarioFormatError, match=r"track 't': pose shape \(29, 3\), expected \(30, 3\) matching the timestamps"):
        builder.build(require_simulation_length=False)


def test_route_is_derived_from_the_ego_path_and_goal_from_its_last_pose():
    builder = synthetic_builder()
    builder.set_route(None)
    scenario = builder.build()
    assert scenario.route_roadblock_ids == ["rb_a", "rb_c", "rb_b"]
    np.testing.assert_array_equal(scenario.mission_goal, scenario.ego.pose[-1])


def test_lights_mark_their_lanes_controlled_and_broadcast_a_single_status():
    scenario = synthetic_scenario()
    lanes = scenario.map.lane_by_id()
    assert lanes["c1"].traffic_light_controlled and lanes["c2"].traffic_light_controlled
    assert not lanes["a1"].traffic_light_controlled
    column = scenario.traffic_lights.lane_ids.index("c1")
    assert np.all(scenario.traffic_lights.status[:, column] == LightStatus.UNKNOWN)
    assert scenario.traffic_lights.status.shape == (STEPS, 2)


def test_light_status_of_wrong_length_is_named():
    builder = synthetic_builder()
    builder.set_traffic_light("c1", np.zeros(5, dtype=int))
    with pytest.raises(ScenarioFormatError, match=r"traffic light of lane 'c1': status shape \(5,\), expected \(\) or \(251,\)"):
        builder.build()


def test_unknown_light_status_is_named():
    with pytest.raises(ScenarioFormatError, match=r"traffic light of lane 'c1': status must hold LightStatus values \[0, 1, 2, 3\]"):
        synthetic_builder().set_traffic_light("c1", 9)


def test_build_needs_timestamps_and_ego():
    with pytest.raises(ScenarioFormatError, match="call set_timestamps and set_ego before build"):
        ScenarioBuilder("tok", "unknown", "log", "map").build()


def test_build_validates_length_unless_relaxed():
    with pytest.raises(ScenarioFormatError, match="log too short"):
        _short_builder().build()
    assert _short_builder().build(require_simulation_length=False).num_steps == 30


def test_duplicate_elements_are_named():
    builder = _short_builder().add_lane("a", centerline=_straight(0.0), width=3.0).add_track(7, "vehicle", None, np.zeros((30, 3)))
    with pytest.raises(ScenarioFormatError, match="lane 'a' was added twice"):
        builder.add_lane("a", centerline=_straight(0.0), width=3.0)
    with pytest.raises(ScenarioFormatError, match="track '7' was added twice"):
        builder.add_track("7", "vehicle", None, np.zeros((30, 3)))


def test_closed_rings_are_opened():
    ring = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]) + ORIGIN
    scenario = _short_builder().add_crosswalk("cw", ring).build(require_simulation_length=False)
    assert scenario.map.crosswalks[0].polygon.shape == (3, 2)
