"""Recorded-log properties of the worlds (`RealismConfig`, worlds/observation.py): each one on its own,
deterministic, observation-side only, and off by default (default worlds are bit-identical to before)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Dict

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from polaris_planner.contract import TrafficLightState
from polaris_planner.features import build_sample, snapshot_from_scenario
from polaris_planner.features.config import FeatureConfig
from polaris_planner.scene import load_scenario, save_scenario
from polaris_planner.scene.polylines import arc_length
from polaris_planner.scene.schema import LightStatus, TrackType
from polaris_planner.worlds import WorldConfig, check_scenario, generate_scenario
from polaris_planner.worlds import generator as generator_module
from polaris_planner.worlds.cli import _config as generate_config
from polaris_planner.worlds.config import RealismConfig
from polaris_planner.worlds.observation import MIN_LANE_WIDTH, visible_light_steps
from polaris_planner.worlds.presets import PRESET_NAMES, world_preset

from tests.worlds.conftest import generated

SHARES = ("unknown_speed_limit_share", "hidden_light_share", "resample_share", "split_share", "width_variation_share",
          "clutter_share", "crowd_share", "short_track_share")


def _only(*names: str, **extra) -> WorldConfig:
    return WorldConfig(realism=RealismConfig(**{name: 1.0 for name in names}, **extra))


_OBSERVED: Dict[tuple, object] = {}


def observed(scenario_type: str, seed: int, *names: str):
    key = (scenario_type, seed, names)
    if key not in _OBSERVED:
        _OBSERVED[key] = generate_scenario(scenario_type, seed, _only(*names))
    return _OBSERVED[key]


def full_digest(scenario) -> str:
    """Every array, id and link of a scenario."""
    hasher = hashlib.sha256()

    def add(array):
        hasher.update(np.ascontiguousarray(array).tobytes())

    for array in (scenario.timestamps_us, scenario.ego.pose, scenario.ego.velocity, scenario.ego.acceleration,
                  scenario.tracks.pose, scenario.tracks.velocity, scenario.tracks.valid, scenario.tracks.size,
                  scenario.tracks.types, scenario.traffic_lights.status, scenario.mission_goal):
        add(array)
    for lane in scenario.map.lanes:
        add(lane.centerline), add(lane.left_boundary), add(lane.right_boundary)
        hasher.update(repr((lane.id, lane.speed_limit, lane.predecessors, lane.successors, lane.left_neighbor,
                            lane.right_neighbor, lane.roadblock_id)).encode())
    for layer in (scenario.map.roadblocks, scenario.map.drivable_areas, scenario.map.crosswalks, scenario.map.stop_lines):
        for item in layer:
            add(item.polygon)
    hasher.update(repr((scenario.route_roadblock_ids, scenario.tracks.track_ids, scenario.traffic_lights.lane_ids)).encode())
    return hasher.hexdigest()[:16]


def test_default_config_never_calls_the_observation_step(monkeypatch):
    assert not RealismConfig().enabled and not WorldConfig().realism.enabled

    def fail(*args, **kwargs):
        raise AssertionError("observe called with every realism share at 0")

    monkeypatch.setattr(generator_module, "observe", fail)
    generate_scenario("high_lateral_acceleration", 0)


@pytest.mark.parametrize("name", SHARES)
def test_each_property_is_deterministic_and_leaves_the_driving_alone(name):
    scenario_type = "starting_left_turn"
    first = observed(scenario_type, 0, name)
    assert full_digest(generate_scenario(scenario_type, 0, _only(name))) == full_digest(first)
    truth = generated(scenario_type, 0)
    assert full_digest(first) != full_digest(truth)
    assert np.array_equal(first.ego.pose, truth.ego.pose)  # the expert drove the same world
    count = truth.tracks.count
    assert np.array_equal(first.tracks.pose[:count], truth.tracks.pose[:count])  # so did the traffic
    assert check_scenario(first) == []


def test_properties_draw_from_their_own_streams():
    """Switching a property on does not change what another one produces."""
    alone = observed("following_lane_with_lead", 0, "clutter_share")
    together = observed("following_lane_with_lead", 0, "clutter_share", "unknown_speed_limit_share")
    clutter = [k for k, i in enumerate(alone.tracks.track_ids) if i.startswith("clutter-")]
    assert clutter and np.array_equal(alone.tracks.pose[clutter], together.tracks.pose[clutter])
    assert all(lane.speed_limit is None for lane in together.map.lanes)


def test_shares_pick_scenarios_per_seed():
    config = WorldConfig(realism=RealismConfig(unknown_speed_limit_share=0.5))
    unknown = [all(lane.speed_limit is None for lane in generate_scenario("high_lateral_acceleration", seed, config).map.lanes)
               for seed in range(8)]
    assert 0 < sum(unknown) < 8  # 0.5 of the scenarios, drawn per seed (4 of these 8)


def test_unknown_speed_limits():
    scenario = observed("following_lane_with_lead", 0, "unknown_speed_limit_share")
    assert all(lane.speed_limit is None for lane in scenario.map.lanes)
    sample = build_sample(snapshot_from_scenario(scenario, scenario.start_index), FeatureConfig())
    assert sample.map_valid.any() and not sample.map_has_speed_limit.any()


def test_hidden_lights_queued_ego_sees_no_state():
    """Queued behind stopped cars, the ego's stop is explained by the queue: every state is hidden,
    while the traffic (and the ego) still stop for the lights."""
    scenario = observed("stationary_in_traffic", 0, "hidden_light_share")
    truth = generated("stationary_in_traffic", 0)
    assert (truth.traffic_lights.status == int(LightStatus.RED)).any()
    assert (scenario.traffic_lights.status == int(LightStatus.UNKNOWN)).all()
    assert np.array_equal(scenario.tracks.pose, truth.tracks.pose)


def test_hidden_lights_stay_visible_before_a_stop_only_the_light_explains():
    """First at the stop line at red: the states stay visible for the 8 s before each step the ego
    stands there, and are hidden afterwards."""
    scenario = observed("starting_left_turn", 0, "hidden_light_share")
    truth = generated("starting_left_turn", 0)
    realism = RealismConfig()
    visible = visible_light_steps(truth, realism, WorldConfig().behaviour.stopped_speed)
    standing = np.nonzero(np.abs(truth.ego.velocity[:, 0]) < WorldConfig().behaviour.stopped_speed)[0]
    assert visible[scenario.start_index]  # standing first in line at red at the start
    last = int(np.nonzero(visible)[0].max())
    assert last in standing and not visible[last + 1:].any()
    assert np.array_equal(scenario.traffic_lights.status[visible], truth.traffic_lights.status[visible])
    assert (scenario.traffic_lights.status[~visible] == int(LightStatus.UNKNOWN)).all()
    sample = build_sample(snapshot_from_scenario(scenario, last + 10), FeatureConfig())
    assert (sample.map_traffic_light == int(TrafficLightState.UNKNOWN)).all()


def test_resampled_lanes_have_their_own_spacing():
    scenario = observed("following_lane_with_lead", 0, "resample_share")
    truth = generated("following_lane_with_lead", 0)
    low, high = RealismConfig().spacing_range
    spacings = []
    for lane, true_lane in zip(scenario.map.lanes, truth.map.lanes):
        steps = np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1)
        length = arc_length(true_lane.centerline)[-1]
        if length > 2 * high:
            assert low * 0.99 <= np.median(steps) <= high * 1.01
            spacings.append(np.median(steps))
        np.testing.assert_allclose(lane.centerline[[0, -1]], true_lane.centerline[[0, -1]])
    assert np.ptp(spacings) > 0.5  # lanes differ


def test_split_lanes_form_a_consistent_graph_of_short_lanes(tmp_path):
    scenario = observed("starting_left_turn", 0, "split_share")
    truth = generated("starting_left_turn", 0)
    low, high = RealismConfig().split_length_range
    lanes = [lane for lane in scenario.map.lanes if not lane.is_connector]
    lengths = np.array([arc_length(lane.centerline)[-1] for lane in lanes])
    assert len(scenario.map.lanes) > 2 * len(truth.map.lanes)
    assert lengths.max() <= high + low + 1.0 and np.median(lengths) < np.median(
        [arc_length(lane.centerline)[-1] for lane in truth.map.lanes if not lane.is_connector])
    by_id = scenario.map.lane_by_id()
    for lane in scenario.map.lanes:
        for successor in lane.successors:
            assert lane.id in by_id[successor].predecessors
            np.testing.assert_allclose(lane.centerline[-1], by_id[successor].centerline[0], atol=1e-6)
        for side in (lane.left_neighbor, lane.right_neighbor):
            assert side is None or by_id[side].roadblock_id == lane.roadblock_id
    assert len(scenario.route_roadblock_ids) > len(truth.route_roadblock_ids)
    assert check_scenario(scenario) == []  # among them: the route is connected and the ego stays on it
    path = save_scenario(scenario, tmp_path / "split.polaris.npz")  # the format validates links and ids
    assert load_scenario(path).route_roadblock_ids == scenario.route_roadblock_ids


def test_lane_widths_vary_along_the_lane():
    scenario = observed("following_lane_with_lead", 0, "width_variation_share")
    truth = generated("following_lane_with_lead", 0)
    spans = []
    for lane, true_lane in zip(scenario.map.lanes, truth.map.lanes):
        np.testing.assert_array_equal(lane.centerline, true_lane.centerline)
        if lane.is_connector:
            continue
        width = shapely.distance(shapely.points(lane.left_boundary), shapely.linestrings(lane.right_boundary))
        assert width.min() >= MIN_LANE_WIDTH - 0.05
        spans.append(np.ptp(width))
    assert max(spans) > 0.15 and min(spans) < 0.05 + max(spans)


def _drivable(scenario):
    area = shapely.union_all([Polygon(a.polygon) for a in scenario.map.drivable_areas])
    shapely.prepare(area)
    return area


def test_static_clutter_stands_off_the_kerb():
    scenario = observed("following_lane_with_lead", 0, "clutter_share")
    rows = [k for k, i in enumerate(scenario.tracks.track_ids) if i.startswith("clutter-")]
    assert len(rows) >= 3
    types = set(scenario.tracks.types[rows].tolist())
    assert types <= {int(TrackType.STATIC_OBJECT), int(TrackType.VEHICLE)}
    area = _drivable(scenario)
    for k in rows:
        pose = scenario.tracks.pose[k]
        assert np.ptp(pose[:, :2], axis=0).max() == 0.0 and not scenario.tracks.velocity[k].any()
        assert not shapely.contains_xy(area, *pose[0, :2]) and area.distance(shapely.points(pose[0, :2])) < 3.0
    assert check_scenario(scenario) == []  # no overlap at the start, no ego collision


def test_crowds_walk_and_stand_on_the_sidewalks():
    scenario = observed("following_lane_with_lead", 0, "crowd_share")
    rows = [k for k, i in enumerate(scenario.tracks.track_ids) if i.startswith("crowd-")]
    assert len(rows) >= 10
    assert (scenario.tracks.types[rows] == int(TrackType.PEDESTRIAN)).all()
    area = _drivable(scenario)
    xy = scenario.tracks.pose[rows, :, :2].reshape(-1, 2)
    assert not shapely.contains_xy(area, xy[:, 0], xy[:, 1]).any()
    speed = np.linalg.norm(scenario.tracks.velocity[rows, scenario.start_index], axis=-1)
    assert (speed < 0.05).any() and (speed > 0.9).any() and speed.max() < 1.6


def test_short_tracks_appear_and_vanish():
    scenario = observed("near_multiple_vehicles", 0, "short_track_share")
    truth = generated("near_multiple_vehicles", 0)
    assert np.array_equal(scenario.tracks.pose, truth.tracks.pose)
    shortened = (scenario.tracks.valid != truth.tracks.valid).any(axis=1)
    assert 0.15 < shortened.mean() < 0.45  # short_track_fraction 0.3
    assert not (scenario.tracks.valid & ~truth.tracks.valid).any()
    # every observed step of a shortened track lies in one stretch of at most 12 s
    valid = scenario.tracks.valid[shortened]
    valid = valid[valid.any(axis=1)]
    first = valid.argmax(axis=1)
    last = valid.shape[1] - 1 - valid[:, ::-1].argmax(axis=1)
    assert len(valid) and (last - first + 1 <= round(RealismConfig().short_track_duration[1] / 0.1)).all()


def test_preset_real_logs_and_the_cli():
    assert PRESET_NAMES == ("default", "real-logs")
    assert world_preset("default") == WorldConfig()
    mix = world_preset("real-logs")
    assert all(getattr(mix.realism, name) == 0.5 for name in SHARES)
    assert mix.perception.dropout_rate > 0 and mix.perception.position_noise > 0
    with pytest.raises(ValueError, match="known: default, real-logs"):
        world_preset("nuplan")

    class Args:
        preset, track_noise, track_dropout, perception_range = "real-logs", None, None, None

    assert generate_config(Args) == mix
    Args.track_noise = 0.2
    replaced = generate_config(Args)
    assert replaced.realism == mix.realism and replaced.perception.position_noise == 0.2
    assert replaced.perception.dropout_rate == 0.0 and math.isclose(replaced.perception.heading_noise, 0.04)


def test_realism_config_rejects_bad_values():
    with pytest.raises(ValueError, match="clutter_share"):
        RealismConfig(clutter_share=1.5)
    with pytest.raises(ValueError, match="spacing_range"):
        RealismConfig(spacing_range=(2.0, 1.0))
    assert dataclasses.replace(RealismConfig(), crowd_share=0.2).enabled
