"""`snapshot_from_scenario`: the devkit-free front door (procedural worlds, converted logs, the demo).

A `Scenario` is already global and 10 Hz, so a snapshot is a window of its arrays. The map part is
converted once per `MapData` object and shared by every snapshot of it (so its index is built once).
"""

from __future__ import annotations

import weakref
from typing import Dict

import numpy as np

from polaris_planner.contract import AgentType, MapElementType, TrafficLightState
from polaris_planner.features.agents import left_window, right_window
from polaris_planner.features.map_element import MapElement, SnapshotError
from polaris_planner.features.snapshot import AgentHistories, EgoHistory, Futures, SceneSnapshot, SnapshotMap
from polaris_planner.scene.schema import LightStatus, MapData, Scenario, TrackType
from polaris_planner.time_sampling import FUTURE_STEPS, HISTORY_STEPS

TRACK_TO_AGENT_TYPE = {
    TrackType.VEHICLE: AgentType.VEHICLE,
    TrackType.PEDESTRIAN: AgentType.PEDESTRIAN,
    TrackType.BICYCLE: AgentType.CYCLIST,
    TrackType.STATIC_OBJECT: AgentType.OTHER,
}
LIGHT_TO_STATE = {
    LightStatus.GREEN: TrafficLightState.GREEN,
    LightStatus.YELLOW: TrafficLightState.YELLOW,
    LightStatus.RED: TrafficLightState.RED,
    LightStatus.UNKNOWN: TrafficLightState.UNKNOWN,
}
_TRACK_TYPE_TABLE = np.array([int(TRACK_TO_AGENT_TYPE[t]) for t in sorted(TrackType)], dtype=np.int64)
_LIGHT_TABLE = np.array([int(LIGHT_TO_STATE[s]) for s in sorted(LightStatus)], dtype=np.int64)

# One SnapshotMap per live MapData object; entries leave with the MapData they describe.
_MAP_CACHE: Dict[int, SnapshotMap] = {}


def snapshot_map(map_data: MapData) -> SnapshotMap:
    """The `SnapshotMap` of a scenario map (lanes, lane connectors, crosswalks), converted once.

    The cache assumes a map is not edited after its first snapshot; build a new `MapData` instead.
    """
    key = id(map_data)
    cached = _MAP_CACHE.get(key)
    if cached is None:
        elements = [
            MapElement(
                id=lane.id,
                element_type=MapElementType.LANE_CONNECTOR if lane.is_connector else MapElementType.LANE,
                points=lane.centerline,
                roadblock_id=lane.roadblock_id,
                speed_limit=lane.speed_limit,
                traffic_light_controlled=lane.traffic_light_controlled,
            )
            for lane in map_data.lanes
        ]
        elements += [MapElement(id=area.id, element_type=MapElementType.CROSSWALK, points=area.polygon)
                     for area in map_data.crosswalks]
        cached = SnapshotMap(elements)
        _MAP_CACHE[key] = cached
        weakref.finalize(map_data, _MAP_CACHE.pop, key, None)
    return cached


def snapshot_from_scenario(scenario: Scenario, index: int, history_steps: int = HISTORY_STEPS,
                           future_steps: int = FUTURE_STEPS) -> SceneSnapshot:
    """The scene at step `index`: `history_steps` before it, and up to `future_steps` after it.

    Steps outside the log are padding (unobserved), so any index of the log is allowed.
    """
    if not 0 <= index < scenario.num_steps:
        raise SnapshotError(f"step index {index} outside the scenario's {scenario.num_steps} steps")
    if history_steps < 0 or future_steps < 0:
        raise SnapshotError(f"history_steps and future_steps must be >= 0, got {history_steps}, {future_steps}")
    past = slice(max(0, index - history_steps), index + 1)
    window = history_steps + 1
    ego, tracks = scenario.ego, scenario.tracks

    ego_velocity = _body_to_global(ego.velocity[past], ego.pose[past, 2])
    ego_valid = left_window(np.ones(past.stop - past.start, dtype=bool), window, 0, False)
    ego_history = EgoHistory(
        pose=left_window(ego.pose[past], window, 0, 0.0),
        velocity=left_window(ego_velocity, window, 0, 0.0),
        valid=ego_valid,
        length=ego.vehicle.length,
        width=ego.vehicle.width,
    )
    agents = AgentHistories(
        ids=tracks.track_ids,
        types=_TRACK_TYPE_TABLE[np.asarray(tracks.types, dtype=np.int64)],
        size=np.asarray(tracks.size)[:, :2],
        pose=left_window(tracks.pose[:, past], window, 1, 0.0),
        velocity=left_window(tracks.velocity[:, past], window, 1, 0.0),
        valid=left_window(tracks.valid[:, past], window, 1, False),
    )
    ahead = slice(index + 1, min(scenario.num_steps, index + 1 + future_steps))
    future = Futures(
        ego_pose=right_window(ego.pose[ahead], future_steps, 0, 0.0),
        ego_valid=right_window(np.ones(ahead.stop - ahead.start, dtype=bool), future_steps, 0, False),
        agent_pose=right_window(tracks.pose[:, ahead], future_steps, 1, 0.0),
        agent_valid=right_window(tracks.valid[:, ahead], future_steps, 1, False),
    )
    lights = scenario.traffic_lights
    states = _LIGHT_TABLE[np.asarray(lights.status[index], dtype=np.int64)] if lights.lane_ids else ()
    return SceneSnapshot(
        ego=ego_history,
        agents=agents,
        map=snapshot_map(scenario.map),
        route_roadblock_ids=scenario.route_roadblock_ids,
        traffic_lights={lane: TrafficLightState(int(s)) for lane, s in zip(lights.lane_ids, states)},
        future=future,
    )


def _body_to_global(velocity: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Rear-axle velocities in the body frame (as nuPlan stores them) -> the global frame."""
    cos, sin = np.cos(heading), np.sin(heading)
    return np.stack([cos * velocity[:, 0] - sin * velocity[:, 1], sin * velocity[:, 0] + cos * velocity[:, 1]], axis=-1)
