"""Baselines on hand-made straight-lane maps."""

from __future__ import annotations

import numpy as np
import pytest

from polaris_planner.contract import MapElementType, empty_sample
from polaris_planner.evaluation.baselines import (
    LaneGraph,
    constant_velocity,
    lane_following,
    lane_following_from_snapshot,
)
from polaris_planner.features.map_element import MapElement
from polaris_planner.features.snapshot import AgentHistories, EgoHistory, SceneSnapshot, SnapshotMap
from polaris_planner.geometry.polar import pose_to_global


def _lane(lane_id: str, start, end, block: str) -> MapElement:
    return MapElement(lane_id, MapElementType.LANE, np.linspace(start, end, 11), roadblock_id=block)


def _graph() -> LaneGraph:
    return LaneGraph([
        _lane("a", [0.0, 0.0], [50.0, 0.0], "ra"),
        _lane("turn", [50.0, 0.0], [50.0, -100.0], "rt"),
        _lane("b", [50.0, 0.0], [200.0, 0.0], "rb"),
        _lane("back", [200.0, 3.5], [0.0, 3.5], "rback"),  # opposite direction, nearer to a left-drifted ego
        MapElement("cross", MapElementType.CROSSWALK, [[60.0, -5.0], [60.0, 5.0], [64.0, 5.0], [64.0, -5.0]]),
    ])


def test_constant_velocity_extrapolates_the_current_velocity():
    sample = empty_sample(num_agents=1, num_map=0, history=3, future=5, points=4)
    sample.agent_history_valid[0] = True
    sample.agent_history_velocity[0, -1] = [4.0, 1.0]
    xy, heading = constant_velocity(sample, dt=0.5)
    np.testing.assert_allclose(xy, [[2.0 * i, 0.5 * i] for i in range(1, 6)])
    np.testing.assert_allclose(heading, 0.0)


def test_constant_velocity_falls_back_to_position_difference():
    sample = empty_sample(num_agents=1, num_map=0, history=3, future=2, points=4)
    sample.agent_history_valid[0] = True
    sample.agent_history_velocity[0, -1] = np.nan
    sample.agent_history_xy[0, :, 0] = [-2.0, -1.0, 0.0]
    xy, _ = constant_velocity(sample, dt=0.1)
    np.testing.assert_allclose(xy, [[1.0, 0.0], [2.0, 0.0]], atol=1e-6)


def test_lane_graph_finds_successors_geometrically():
    graph = _graph()
    names = [lane.id for lane in graph.lanes]
    assert names == ["a", "turn", "b", "back"]  # the crosswalk is not drivable
    assert [names[j] for j in graph.lanes[0].successors] == ["b", "turn"]  # straighter first
    assert graph.lanes[2].successors == ()


def _global(xy: np.ndarray, heading: np.ndarray, ego: np.ndarray) -> np.ndarray:
    return pose_to_global(np.concatenate([xy, heading[:, None]], axis=1), ego)


def test_lane_following_snaps_to_the_route_lane_and_follows_route_successors():
    ego = np.array([40.0, 1.2, 0.05])  # drifted left towards the opposite lane, slightly rotated
    xy, heading = lane_following(_graph(), ["ra", "rt"], ego, speed=5.0, num_steps=80, dt=0.1)
    pose = _global(xy, heading, ego)
    t = np.arange(1, 81) * 0.1
    along = 5.0 * t  # 10 m to the junction after 2 s, then down the (on-route) right turn
    np.testing.assert_allclose(pose[:20, 0], 40.0 + along[:20], atol=1e-6)
    np.testing.assert_allclose(pose[:20, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(pose[20:, 0], 50.0, atol=1e-6)
    np.testing.assert_allclose(pose[20:, 1], -(along[20:] - 10.0), atol=1e-6)
    assert heading[0] == pytest.approx(-0.05)
    assert pose[-1, 2] == pytest.approx(-np.pi / 2)


def test_lane_following_from_a_snapshot_without_route_goes_straight_and_past_the_map():
    ego = np.array([40.0, 0.0, 0.0])
    snapshot = SceneSnapshot(
        ego=EgoHistory(pose=np.tile(ego, (3, 1)), velocity=np.tile([20.0, 0.0], (3, 1))),
        agents=AgentHistories.empty(3),
        map=SnapshotMap(_graph_elements()),
    )
    xy, heading = lane_following_from_snapshot(snapshot, num_steps=80, dt=0.1)
    pose = _global(xy, heading, ego)
    np.testing.assert_allclose(pose[:, 0], 40.0 + 20.0 * np.arange(1, 81) * 0.1, atol=1e-6)  # beyond x = 200
    np.testing.assert_allclose(pose[:, 1:], 0.0, atol=1e-6)


def _graph_elements():
    return [_lane("a", [0.0, 0.0], [50.0, 0.0], "ra"), _lane("b", [50.0, 0.0], [200.0, 0.0], "rb"),
            _lane("turn", [50.0, 0.0], [50.0, -100.0], "rt")]


def test_lane_following_without_lanes_drives_straight():
    xy, heading = lane_following(LaneGraph([]), ["x"], np.array([5.0, 5.0, 1.0]), speed=2.0, num_steps=3, dt=1.0)
    np.testing.assert_allclose(xy, [[2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    np.testing.assert_allclose(heading, 0.0)
