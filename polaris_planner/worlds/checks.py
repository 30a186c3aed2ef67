"""Sanity checks that every generated scenario must pass (and that any scenario can be put through).

`check_scenario` returns human-readable problems, empty when the scenario is sound: no overlapping
boxes at the start; the ego's four corners inside the drivable area, its speed within the limit of
the lane under it and no reversing at every step; no contact between the ego and any track; nuPlan's
comfort bounds; a pose log consistent with the logged speed and trackable by a kinematic bicycle
(bounded curvature and curvature rate); no red light run; a connected route that the ego stays on;
some progress.
"""

from __future__ import annotations

from typing import List, Optional

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import LightStatus, Scenario
from polaris_planner.time_sampling import DT, FUTURE_STEPS, HISTORY_STEPS, SIMULATION_STEPS
from polaris_planner.worlds.config import ComfortBounds, WorldConfig
from polaris_planner.worlds.geometry import box_corners, boxes_overlap

TOLERANCE = 0.05  # m outside an area still counted as inside (polygon resampling)
SPEED_TOLERANCE = 1e-6  # m/s
CONSISTENCY_TOLERANCE = 0.03  # m per step between pose differences and the logged speeds
MAX_REPORTS = 3  # problems listed per kind
RED_LIGHT_SUBSTEPS = 5  # samples of the front bumper's path per step when looking for line crossings


def ego_boxes(scenario: Scenario) -> np.ndarray:
    """(T, 4, 2) ego corners; the box centre lies `rear_axle_to_center` ahead of the rear axle."""
    vehicle = scenario.ego.vehicle
    pose = scenario.ego.pose
    center = pose[:, :2] + vehicle.rear_axle_to_center * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    return box_corners(center, pose[:, 2], np.full(len(pose), vehicle.length), np.full(len(pose), vehicle.width))


def track_boxes(scenario: Scenario) -> np.ndarray:
    """(N, T, 4, 2) track corners."""
    tracks = scenario.tracks
    size = tracks.size
    steps = scenario.num_steps
    return box_corners(
        tracks.pose[..., :2],
        tracks.pose[..., 2],
        np.broadcast_to(size[:, None, 0], (tracks.count, steps)),
        np.broadcast_to(size[:, None, 1], (tracks.count, steps)),
    )


def check_scenario(scenario: Scenario, config: Optional[WorldConfig] = None) -> List[str]:
    """All problems found; an empty list means the scenario passed every check."""
    config = config or WorldConfig()
    problems: List[str] = []
    problems += _check_lengths(scenario)
    if problems:
        return problems
    ego = ego_boxes(scenario)
    tracks = track_boxes(scenario)
    problems += _check_start_overlaps(scenario, ego, tracks)
    problems += _check_collisions(scenario, ego, tracks)
    problems += _check_drivable(scenario, ego)
    problems += _check_speed_limit(scenario)
    problems += _check_comfort(scenario, config.comfort)
    problems += _check_kinematics(scenario, config)
    problems += _check_red_lights(scenario)
    problems += _check_route(scenario)
    problems += _check_progress(scenario, config.min_progress)
    return problems


def _check_lengths(scenario: Scenario) -> List[str]:
    needed = HISTORY_STEPS + SIMULATION_STEPS + FUTURE_STEPS + 1
    problems = []
    if scenario.num_steps < needed:
        problems.append(f"log has {scenario.num_steps} steps, fewer than the {needed} needed")
    if scenario.start_index < HISTORY_STEPS:
        problems.append(f"start_index {scenario.start_index} leaves less than {HISTORY_STEPS} history steps")
    if scenario.num_steps - 1 - FUTURE_STEPS - scenario.start_index < SIMULATION_STEPS:
        problems.append("the log does not cover 15 s of simulation plus 8 s of future after start_index")
    return problems


def _check_start_overlaps(scenario: Scenario, ego: np.ndarray, tracks: np.ndarray) -> List[str]:
    t = scenario.start_index
    valid = scenario.tracks.valid[:, t]
    boxes = np.concatenate([ego[t][None], tracks[valid, t]])
    names = ["ego"] + [scenario.tracks.track_ids[k] for k in np.nonzero(valid)[0]]
    overlap = boxes_overlap(boxes[:, None], boxes[None, :])
    np.fill_diagonal(overlap, False)
    pairs = [(names[a], names[b]) for a, b in zip(*np.nonzero(np.triu(overlap)))]
    return [f"boxes of {a} and {b} overlap at the start" for a, b in pairs[:MAX_REPORTS]]


def _check_collisions(scenario: Scenario, ego: np.ndarray, tracks: np.ndarray) -> List[str]:
    if scenario.tracks.count == 0:
        return []
    ego_center = ego.mean(axis=1)
    distance = np.linalg.norm(scenario.tracks.pose[..., :2] - ego_center[None], axis=-1)
    reach = 0.5 * (np.hypot(scenario.ego.vehicle.length, scenario.ego.vehicle.width) + np.hypot(*scenario.tracks.size[:, :2].T))
    close = scenario.tracks.valid & (distance < reach[:, None] + 0.1)
    k, t = np.nonzero(close)
    hits = boxes_overlap(ego[t], tracks[k, t]) if len(k) else np.zeros(0, dtype=bool)
    order = np.argsort(t[hits], kind="stable")
    return [f"ego collides with {scenario.tracks.track_ids[a]} at step {b}" for a, b in zip(k[hits][order], t[hits][order])][:MAX_REPORTS]


def drivable_union(scenario: Scenario):
    """The union of the map's drivable areas, grown by TOLERANCE (polygon resampling)."""
    return shapely.union_all([Polygon(a.polygon) for a in scenario.map.drivable_areas]).buffer(TOLERANCE)


def _check_drivable(scenario: Scenario, ego: np.ndarray) -> List[str]:
    if not scenario.map.drivable_areas:
        return ["map has no drivable area"]
    area = drivable_union(scenario)
    shapely.prepare(area)
    corners = ego.reshape(-1, 2)
    inside = shapely.contains_xy(area, corners[:, 0], corners[:, 1]).reshape(-1, 4).all(axis=1)
    bad = np.nonzero(~inside)[0]
    return [f"ego leaves the drivable area at step {t}" for t in bad[:MAX_REPORTS]]


def lane_limits_at(scenario: Scenario, xy: np.ndarray) -> np.ndarray:
    """Lowest speed limit among the lanes / connectors containing each point (NaN where none does)."""
    lanes = [lane for lane in scenario.map.lanes if lane.speed_limit is not None]
    polygons = [Polygon(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]])) for lane in lanes]
    tree = shapely.STRtree(polygons)
    point_idx, lane_idx = tree.query(shapely.points(xy), predicate="dwithin", distance=TOLERANCE)
    limits = np.full(len(xy), np.nan)
    values = np.array([lane.speed_limit for lane in lanes])
    for p, q in zip(point_idx, lane_idx):
        limits[p] = values[q] if np.isnan(limits[p]) else min(limits[p], values[q])
    return limits


def _check_speed_limit(scenario: Scenario) -> List[str]:
    speed = np.hypot(scenario.ego.velocity[:, 0], scenario.ego.velocity[:, 1])
    problems = []
    if (scenario.ego.velocity[:, 0] < -SPEED_TOLERANCE).any():
        problems.append("ego drives backwards")
    limits = lane_limits_at(scenario, scenario.ego.pose[:, :2])
    over = np.nonzero(np.nan_to_num(speed - limits, nan=-1.0) > SPEED_TOLERANCE)[0]
    problems += [f"ego speed {speed[t]:.2f} m/s exceeds the limit {limits[t]:.2f} m/s at step {t}" for t in over[:MAX_REPORTS]]
    return problems


def comfort_signals(scenario: Scenario) -> dict:
    """Raw (unsmoothed, hence stricter than nuPlan's filtered) comfort quantities of the ego log."""
    acc = scenario.ego.acceleration
    yaw = np.unwrap(scenario.ego.pose[:, 2])
    yaw_rate = np.diff(yaw) / DT
    return {
        "lon_accel": acc[:, 0],
        "lat_accel": acc[:, 1],
        "jerk": np.linalg.norm(np.diff(acc, axis=0), axis=1) / DT,
        "lon_jerk": np.diff(acc[:, 0]) / DT,
        "yaw_rate": yaw_rate,
        "yaw_accel": np.diff(yaw_rate) / DT,
    }


def _check_comfort(scenario: Scenario, bounds: ComfortBounds) -> List[str]:
    signals = comfort_signals(scenario)
    tests = [
        ("longitudinal acceleration", signals["lon_accel"], bounds.min_lon_accel, bounds.max_lon_accel),
        ("lateral acceleration", signals["lat_accel"], -bounds.max_abs_lat_accel, bounds.max_abs_lat_accel),
        ("jerk", signals["jerk"], -bounds.max_abs_jerk, bounds.max_abs_jerk),
        ("longitudinal jerk", signals["lon_jerk"], -bounds.max_abs_lon_jerk, bounds.max_abs_lon_jerk),
        ("yaw rate", signals["yaw_rate"], -bounds.max_abs_yaw_rate, bounds.max_abs_yaw_rate),
        ("yaw acceleration", signals["yaw_accel"], -bounds.max_abs_yaw_accel, bounds.max_abs_yaw_accel),
    ]
    problems = []
    for name, values, low, high in tests:
        bad = np.nonzero((values < low) | (values > high))[0]
        if len(bad):
            t = bad[0]
            problems.append(f"ego {name} {values[t]:.2f} outside [{low}, {high}] at step {t}")
    return problems


def _check_kinematics(scenario: Scenario, config: WorldConfig) -> List[str]:
    pose = scenario.ego.pose
    speed = scenario.ego.velocity[:, 0]
    step = np.diff(pose[:, :2], axis=0)
    distance = np.linalg.norm(step, axis=1)
    mid_heading = pose[:-1, 2] + 0.5 * np.diff(np.unwrap(pose[:, 2]))
    along = step[:, 0] * np.cos(mid_heading) + step[:, 1] * np.sin(mid_heading)
    lateral = -step[:, 0] * np.sin(mid_heading) + step[:, 1] * np.cos(mid_heading)
    expected = 0.5 * (speed[1:] + speed[:-1]) * DT
    problems = []
    bad = np.nonzero(np.abs(along - expected) > CONSISTENCY_TOLERANCE)[0]
    if len(bad):
        problems.append(f"ego pose moves {along[bad[0]]:.2f} m but its speed says {expected[bad[0]]:.2f} m at step {bad[0]}")
    slip = np.nonzero(np.abs(lateral) > 0.02 + 0.05 * distance)[0]
    if len(slip):
        problems.append(f"ego rear axle slides sideways at step {slip[0]} (not a kinematic bicycle)")
    moving = distance > 0.05
    kappa = np.where(moving, np.diff(np.unwrap(pose[:, 2])) / np.maximum(distance, 1e-9), 0.0)
    sharp = np.nonzero(np.abs(kappa) > config.max_curvature)[0]
    if len(sharp):
        problems.append(f"ego path curvature {kappa[sharp[0]]:.3f} 1/m exceeds {config.max_curvature} at step {sharp[0]}")
    both = moving[1:] & moving[:-1]
    rate = np.where(both, np.diff(kappa) / DT, 0.0)
    fast = np.nonzero(np.abs(rate) > config.max_curvature_rate)[0]
    if len(fast):
        problems.append(f"ego curvature rate {rate[fast[0]]:.3f} 1/(m s) exceeds {config.max_curvature_rate} at step {fast[0]}")
    return problems


def _check_red_lights(scenario: Scenario) -> List[str]:
    lights = scenario.traffic_lights
    if not lights.lane_ids or not scenario.map.stop_lines:
        return []
    column = {lane_id: k for k, lane_id in enumerate(lights.lane_ids)}
    vehicle = scenario.ego.vehicle
    pose = scenario.ego.pose
    front = pose[:, :2] + vehicle.front_length * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    fraction = np.arange(RED_LIGHT_SUBSTEPS) / RED_LIGHT_SUBSTEPS
    dense = (front[:-1, None] + fraction[None, :, None] * np.diff(front, axis=0)[:, None]).reshape(-1, 2)
    dense = np.concatenate([dense, front[-1:]])
    problems = []
    for line in scenario.map.stop_lines:
        governed = [column[i] for i in line.lane_ids if i in column]
        if not governed:
            continue
        # Crossing the line means the front bumper leaves the stop-line strip on its far side; the path
        # is sampled between steps so that a fast ego cannot jump over a thin strip.
        inside = shapely.contains_xy(Polygon(line.polygon), dense[:, 0], dense[:, 1])
        leaving = np.unique((np.nonzero(inside[:-1] & ~inside[1:])[0] + 1 + RED_LIGHT_SUBSTEPS - 1) // RED_LIGHT_SUBSTEPS)
        for t in leaving:
            if (lights.status[t, governed] == int(LightStatus.RED)).all():
                problems.append(f"ego crosses stop line {line.id} on red at step {t}")
    return problems[:MAX_REPORTS]


def _check_progress(scenario: Scenario, minimum: float) -> List[str]:
    travelled = float(np.hypot(*np.diff(scenario.ego.pose[:, :2], axis=0).T).sum())
    return [] if travelled >= minimum else [f"ego travels only {travelled:.1f} m (at least {minimum} m expected)"]


def _check_route(scenario: Scenario) -> List[str]:
    blocks = scenario.map.roadblock_by_id()
    route = scenario.route_roadblock_ids
    missing = [b for b in route if b not in blocks]
    if not route or missing:
        return [f"route is empty or names unknown roadblocks {missing[:MAX_REPORTS]}"]
    problems = []
    for a, b in zip(route[:-1], route[1:]):
        if b not in blocks[a].successors:
            problems.append(f"route roadblocks {a} -> {b} are not connected")
    union = shapely.union_all([Polygon(blocks[b].polygon) for b in route]).buffer(0.5)
    shapely.prepare(union)
    xy = scenario.ego.pose[:, :2]
    off = np.nonzero(~shapely.contains_xy(union, xy[:, 0], xy[:, 1]))[0]
    if len(off):
        problems.append(f"ego leaves its route's roadblocks at step {off[0]}")
    return problems[:MAX_REPORTS]
