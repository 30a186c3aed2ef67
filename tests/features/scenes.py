"""Hand-built scenarios for the feature tests and the feature benchmark (schema dataclasses only).

`intersection_scenario` is a signalised 4-way intersection with multi-lane arms, turning connectors,
crosswalks, vehicles driving along lanes and pedestrians on the crosswalks; `transform_scenario`
moves a whole scenario rigidly (the frame-invariance tests offset it by ~1e5 m).
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from typing import List, Tuple

import numpy as np

from polaris_planner.scene.schema import (
    EgoTrack,
    Lane,
    LightStatus,
    MapData,
    PolygonArea,
    RoadBlock,
    Scenario,
    ScenarioMetadata,
    TrackType,
    Tracks,
    TrafficLights,
)
from polaris_planner.time_sampling import DT, STEP_US

LANE_WIDTH = 3.5
CENTRE_HALF_SIZE = 15.0  # m from the intersection centre to where the arms' lanes end


def _left(direction: np.ndarray) -> np.ndarray:
    return np.array([-direction[1], direction[0]])


def _straight(start: np.ndarray, end: np.ndarray, points: int) -> np.ndarray:
    return start + np.linspace(0.0, 1.0, points)[:, None] * (end - start)


def _bezier(p0: np.ndarray, d0: np.ndarray, p3: np.ndarray, d3: np.ndarray, points: int) -> np.ndarray:
    """Cubic Bezier leaving p0 along d0 and arriving at p3 along d3."""
    reach = 0.45 * np.linalg.norm(p3 - p0)
    p1, p2 = p0 + reach * d0, p3 - reach * d3
    t = np.linspace(0.0, 1.0, points)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3


def _boundaries(centerline: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    tangent = np.gradient(centerline, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return centerline + 0.5 * LANE_WIDTH * normal, centerline - 0.5 * LANE_WIDTH * normal


def _lane(lane_id: str, centerline: np.ndarray, roadblock: str, speed_limit, connector: bool = False,
          lights: bool = False) -> Lane:
    left, right = _boundaries(centerline)
    return Lane(lane_id, centerline, left, right, roadblock, speed_limit, is_connector=connector,
                traffic_light_controlled=lights)


def _box(points: np.ndarray) -> np.ndarray:
    low, high = points.min(axis=0), points.max(axis=0)
    return np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]], [low[0], high[1]]])


def intersection_map(lanes_per_direction: int = 3, arm_length: float = 150.0) -> MapData:
    """Four arms with `lanes_per_direction` lanes each way; every incoming lane connects to the
    same-index outgoing lane of each other arm (left, straight, right). Speed limits: arms 15 m/s,
    connectors unknown (None). Connectors from arm k to arm m form roadblock connector `c{k}{m}`."""
    lanes: List[Lane] = []
    blocks: List[RoadBlock] = []
    crosswalks: List[PolygonArea] = []
    arm_direction = [np.array([math.cos(k * math.pi / 2), math.sin(k * math.pi / 2)]) for k in range(4)]
    lane_points = max(3, int(arm_length / 5))
    for k, out in enumerate(arm_direction):
        normal = _left(out)
        near, far = CENTRE_HALF_SIZE * out, (CENTRE_HALF_SIZE + arm_length) * out
        incoming, outgoing = [], []
        for i in range(lanes_per_direction):
            offset = (i + 0.5) * LANE_WIDTH
            incoming.append(_lane(f"in{k}_{i}", _straight(far + offset * normal, near + offset * normal, lane_points),
                                  f"in{k}", 15.0))
            outgoing.append(_lane(f"out{k}_{i}", _straight(near - offset * normal, far - offset * normal, lane_points),
                                  f"out{k}", 15.0))
        lanes += incoming + outgoing
        for block_id, group in ((f"in{k}", incoming), (f"out{k}", outgoing)):
            blocks.append(RoadBlock(block_id, _box(np.concatenate([g.centerline for g in group])),
                                    [g.id for g in group]))
        width = lanes_per_direction * LANE_WIDTH
        a, b = near + 2.0 * out, near + 6.0 * out
        crosswalks.append(PolygonArea(f"cw{k}", np.array([a - width * normal, b - width * normal,
                                                           b + width * normal, a + width * normal])))
    for k, into in enumerate(arm_direction):
        for m, out in enumerate(arm_direction):
            if m == k:
                continue
            group = []
            for i in range(lanes_per_direction):
                offset = (i + 0.5) * LANE_WIDTH
                start = CENTRE_HALF_SIZE * into + offset * _left(into)
                end = CENTRE_HALF_SIZE * out - offset * _left(out)
                group.append(_lane(f"c{k}{m}_{i}", _bezier(start, -into, end, out, 12), f"c{k}{m}", None,
                                   connector=True, lights=True))
            lanes += group
            blocks.append(RoadBlock(f"c{k}{m}", _box(np.concatenate([g.centerline for g in group])),
                                    [g.id for g in group], is_connector=True))
    return MapData("hand_intersection", lanes, blocks, crosswalks=crosswalks)


def _along(centerline: np.ndarray, arc: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Positions and headings at arc lengths along a polyline (clamped to its ends)."""
    distance = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centerline, axis=0), axis=1))])
    arc = np.clip(arc, 0.0, distance[-1])
    xy = np.stack([np.interp(arc, distance, centerline[:, i]) for i in range(2)], axis=-1)
    piece = np.clip(np.searchsorted(distance, arc, side="right") - 1, 0, len(centerline) - 2)
    delta = centerline[piece + 1] - centerline[piece]
    return xy, np.arctan2(delta[:, 1], delta[:, 0])


def _drive(centerline: np.ndarray, start_arc: float, speed: float, steps: int):
    """Constant-speed motion along a polyline: poses (steps, 3), global velocities (steps, 2), and
    whether it is still on the polyline (steps,) (a track leaves the scene at the polyline's end)."""
    arc = start_arc + speed * DT * np.arange(steps)
    xy, heading = _along(centerline, arc)
    length = np.sum(np.linalg.norm(np.diff(centerline, axis=0), axis=1))
    velocity = np.stack([np.cos(heading), np.sin(heading)], axis=-1) * speed
    return np.concatenate([xy, heading[:, None]], axis=1), velocity, arc <= length


def intersection_scenario(num_vehicles: int = 60, num_pedestrians: int = 12, num_steps: int = 121,
                          lanes_per_direction: int = 3, seed: int = 0, dropout: float = 0.05) -> Scenario:
    """A busy intersection: the ego goes straight from arm 0 to arm 2 through connector block c02."""
    rng = np.random.default_rng(seed)
    map_data = intersection_map(lanes_per_direction)
    lanes = map_data.lane_by_id()
    ego_path = np.concatenate([lanes["in0_1"].centerline, lanes["c02_1"].centerline[1:],
                               lanes["out2_1"].centerline[1:]])
    ego_pose, ego_velocity_global, _ = _drive(ego_path, start_arc=100.0, speed=8.0, steps=num_steps)
    body_velocity = np.stack([np.linalg.norm(ego_velocity_global, axis=1), np.zeros(num_steps)], axis=1)
    ego = EgoTrack(ego_pose, body_velocity, np.zeros((num_steps, 2)))

    lane_list = [lane for lane in map_data.lanes if lane.id not in ("in0_1", "c02_1", "out2_1")]
    poses, velocities, present, types, sizes = [], [], [], [], []
    for _ in range(num_vehicles):
        lane = lane_list[rng.integers(len(lane_list))]
        length = np.sum(np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1))
        pose, velocity, inside = _drive(lane.centerline, rng.uniform(0, length), rng.uniform(0.0, 12.0), num_steps)
        poses.append(pose), velocities.append(velocity), present.append(inside)
        types.append(TrackType.VEHICLE), sizes.append((4.8, 2.0, 1.6))
    for _ in range(num_pedestrians):
        ring = map_data.crosswalks[rng.integers(len(map_data.crosswalks))].polygon
        path = np.stack([0.5 * (ring[0] + ring[1]), 0.5 * (ring[2] + ring[3])])
        pose, velocity, inside = _drive(path, rng.uniform(0, 5), rng.uniform(0.5, 1.5), num_steps)
        poses.append(pose), velocities.append(velocity), present.append(inside)
        types.append(TrackType.PEDESTRIAN), sizes.append((0.6, 0.6, 1.8))
    count = len(poses)
    valid = np.array(present).reshape(count, num_steps) & (rng.random((count, num_steps)) >= dropout)
    tracks = Tracks(
        track_ids=[f"agent{i:03d}" for i in range(count)],
        types=np.array(types, dtype=np.int64),
        size=np.array(sizes, dtype=np.float64).reshape(count, 3),
        pose=np.array(poses).reshape(count, num_steps, 3),
        velocity=np.array(velocities).reshape(count, num_steps, 2),
        valid=valid,
    )
    connector_ids = [lane.id for lane in map_data.lanes if lane.is_connector]
    status = np.array([LightStatus.GREEN if c[1] in "02" else LightStatus.RED for c in connector_ids], dtype=np.int64)
    lights = TrafficLights(connector_ids, np.tile(status, (num_steps, 1)))
    return Scenario(
        metadata=ScenarioMetadata(f"{seed:016x}", "near_multiple_vehicles", "hand_log", map_data.name, seed),
        timestamps_us=np.arange(num_steps, dtype=np.int64) * STEP_US,
        start_index=20,
        ego=ego,
        tracks=tracks,
        map=map_data,
        traffic_lights=lights,
        route_roadblock_ids=["in0", "c02", "out2"],
        mission_goal=ego_pose[-1].copy(),
    )


def transform_scenario(scenario: Scenario, dx: float, dy: float, angle: float) -> Scenario:
    """The same scenario rotated by `angle` about the origin and then shifted by (dx, dy)."""
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    shift = np.array([dx, dy])

    def points(xy: np.ndarray) -> np.ndarray:
        return xy @ rotation.T + shift

    def poses(pose: np.ndarray) -> np.ndarray:
        heading = np.remainder(pose[..., 2] + angle + math.pi, 2 * math.pi) - math.pi
        return np.concatenate([points(pose[..., :2]), heading[..., None]], axis=-1)

    map_data = scenario.map
    moved_map = dataclasses.replace(
        map_data,
        lanes=[dataclasses.replace(lane, centerline=points(lane.centerline), left_boundary=points(lane.left_boundary),
                                   right_boundary=points(lane.right_boundary)) for lane in map_data.lanes],
        roadblocks=[dataclasses.replace(b, polygon=points(b.polygon)) for b in map_data.roadblocks],
        **{layer: [dataclasses.replace(a, polygon=points(a.polygon)) for a in getattr(map_data, layer)]
           for layer in ("drivable_areas", "crosswalks", "stop_lines", "carparks", "pickup_dropoffs", "intersections")},
    )
    tracks = scenario.tracks
    return dataclasses.replace(
        scenario,
        ego=dataclasses.replace(scenario.ego, pose=poses(scenario.ego.pose)),  # body-frame velocities stay
        tracks=dataclasses.replace(tracks, pose=poses(tracks.pose), velocity=tracks.velocity @ rotation.T),
        map=moved_map,
        mission_goal=poses(scenario.mission_goal),
    )


def load_pickled_scenario(path) -> Scenario:
    """Scenario loader for cache tests (module level, so worker processes can import it)."""
    with open(path, "rb") as handle:
        return pickle.load(handle)
