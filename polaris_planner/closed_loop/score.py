"""A closed-loop score of one rollout with the structure of nuPlan's non-reactive CLS, devkit-free.

`polaris_planner.scoring.score_modes` scores the driven rollout beside the log's own ego over the same
rows (the expert nuPlan compares progress with): at-fault collision x drivable area x driving
direction x making progress x (5 progress + 5 TTC + 4 speed limit + 2 comfort) / 16. Progress is
the rollout's metres along the route lanes relative to the log's (when the log passes the
multipliers). A rollout that ended early (collision, off road) is scored over the rows it drove.
Lanes, agents and the drivable area come from the scenario file, in global coordinates.
"""

from __future__ import annotations

from typing import Dict

import numpy as np

from polaris_planner.closed_loop.rollout import Rollout
from polaris_planner.scene.schema import Scenario, TrackType
from polaris_planner.time_sampling import DT
from polaris_planner.scoring.scene import AgentBoxes, DrivableArea, EgoRollouts, EgoShape, LanePoints
from polaris_planner.scoring.score import ScoringConfig, score_modes
from polaris_planner.worlds.checks import drivable_union

ABSENT = 1e7  # m: where an agent stands at the rows it is not observed (out of every reach)
SCORE_TERMS = ("score", "collision", "drivable", "direction", "making_progress", "progress", "ttc", "speed_limit", "comfort")


def map_lane_points(scenario: Scenario) -> LanePoints:
    """Every centerline point of the map's lanes and connectors with its travel direction, speed limit
    and whether the lane lies on the route."""
    route = set(scenario.route_roadblock_ids)
    xy, direction, limit, on_route = [], [], [], []
    for lane in scenario.map.lanes:
        points = np.asarray(lane.centerline, dtype=np.float64)
        if len(points) < 2:
            continue
        chord = np.gradient(points, axis=0)
        norm = np.linalg.norm(chord, axis=1)
        keep = norm > 1e-9
        xy.append(points[keep])
        direction.append(chord[keep] / norm[keep, None])
        limit.append(np.full(int(keep.sum()), np.inf if lane.speed_limit is None else float(lane.speed_limit)))
        on_route.append(np.full(int(keep.sum()), lane.roadblock_id in route))
    return LanePoints(xy=np.concatenate(xy), direction=np.concatenate(direction), speed_limit=np.concatenate(limit),
                      on_route=np.concatenate(on_route))


def logged_agents(scenario: Scenario, rows: slice) -> AgentBoxes:
    """Every track over `rows` as logged; unobserved rows far away."""
    tracks = scenario.tracks
    valid = tracks.valid[:, rows]
    xy = np.where(valid[..., None], tracks.pose[:, rows, :2], ABSENT)
    return AgentBoxes(xy=xy, heading=tracks.pose[:, rows, 2], length=tracks.size[:, 0].astype(np.float64),
                      width=tracks.size[:, 1].astype(np.float64),
                      static_object=np.asarray(tracks.types) == int(TrackType.STATIC_OBJECT))


def rollout_score(scenario: Scenario, rollout: Rollout, config: ScoringConfig = ScoringConfig()) -> Dict[str, float]:
    """The rollout's score and its terms (`SCORE_TERMS`)."""
    rows = slice(rollout.start_row, rollout.start_row + rollout.steps + 1)
    logged = scenario.ego
    yaw_rate = np.gradient(np.unwrap(rollout.pose[:, 2]), DT) if rollout.steps else np.zeros(1)
    log_yaw_rate = np.gradient(np.unwrap(logged.pose[:, 2]), DT)[rows]
    ego = EgoRollouts(
        x=np.stack([rollout.pose[:, 0], logged.pose[rows, 0]]), y=np.stack([rollout.pose[:, 1], logged.pose[rows, 1]]),
        heading=np.stack([rollout.pose[:, 2], logged.pose[rows, 2]]),
        speed=np.stack([rollout.speed, logged.velocity[rows, 0]]),
        acceleration=np.stack([rollout.accel, logged.acceleration[rows, 0]]),
        yaw_rate=np.stack([yaw_rate, log_yaw_rate]), dt=DT,
    )
    vehicle = logged.vehicle
    scores = score_modes(ego, EgoShape(vehicle.length, vehicle.width, vehicle.rear_axle_to_center),
                         logged_agents(scenario, rows), map_lane_points(scenario),
                         DrivableArea(drivable_union(scenario), np.zeros(3)), config)
    return {name: float(getattr(scores, name)[0]) for name in SCORE_TERMS}
