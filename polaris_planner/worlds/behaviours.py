"""Each scenario type's defining behaviour, measured on the finished `Scenario` (global frame, map and
logs only: nothing from the generator's internals), over the simulated window.

`behaviour_problems(scenario)` is empty when the type's behaviour occurs; the generator rejects
attempts where it does not, and the tests run it on samples of every type.
"""

from __future__ import annotations

from typing import Callable, Dict, List, Optional

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import Scenario, TrackType
from polaris_planner.time_sampling import DT
from polaris_planner.worlds.config import BehaviourThresholds, WorldConfig
from polaris_planner.worlds.geometry import to_frame

Predicate = Callable[[Scenario, BehaviourThresholds], Optional[str]]
PREDICATES: Dict[str, Predicate] = {}


def predicate(name: str) -> Callable[[Predicate], Predicate]:
    def decorate(fn: Predicate) -> Predicate:
        PREDICATES[name] = fn
        return fn

    return decorate


def behaviour_problems(scenario: Scenario, config: Optional[WorldConfig] = None) -> List[str]:
    """Why the scenario does not show its type's defining behaviour (empty: it does)."""
    thresholds = (config or WorldConfig()).behaviour
    kind = scenario.metadata.scenario_type
    if kind not in PREDICATES:
        return [f"no behaviour test for scenario type {kind!r}"]
    problem = PREDICATES[kind](scenario, thresholds)
    return [] if problem is None else [f"{kind}: {problem}"]


# ---------------------------------------------------------------------------------- measurements


def window(scenario: Scenario) -> slice:
    first, last = scenario.simulation_range
    return slice(first, last + 1)


def ego_speed(scenario: Scenario) -> np.ndarray:
    return scenario.ego.velocity[:, 0]


def ego_center(scenario: Scenario) -> np.ndarray:
    pose = scenario.ego.pose
    offset = scenario.ego.vehicle.rear_axle_to_center
    return pose[:, :2] + offset * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)


def tracks_in_ego_frame(scenario: Scenario) -> np.ndarray:
    """(N, T, 2) track centres relative to the ego's box centre, x along the ego's heading."""
    center = ego_center(scenario)
    return to_frame(scenario.tracks.pose[..., :2], center[None], scenario.ego.pose[None, :, 2])


def lead_mask(scenario: Scenario, thresholds: BehaviourThresholds) -> np.ndarray:
    """(N, T) vehicles ahead of the ego within its lane corridor and the lead distance."""
    rel = tracks_in_ego_frame(scenario)
    vehicles = scenario.tracks.types == int(TrackType.VEHICLE)
    half = 0.5 * scenario.ego.vehicle.length
    return (
        scenario.tracks.valid
        & vehicles[:, None]
        & (rel[..., 0] > half)
        & (rel[..., 0] < thresholds.lead_distance)
        & (np.abs(rel[..., 1]) < thresholds.lane_corridor)
    )


def lane_under_ego(scenario: Scenario) -> List[Optional[str]]:
    """Id of the (non-connector) lane containing the ego's rear axle per step, None elsewhere."""
    lanes = [lane for lane in scenario.map.lanes if not lane.is_connector]
    polygons = [Polygon(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]])) for lane in lanes]
    tree = shapely.STRtree(polygons)
    points = shapely.points(scenario.ego.pose[:, :2])
    point_idx, lane_idx = tree.query(points, predicate="within")
    result: List[Optional[str]] = [None] * scenario.num_steps
    for p, q in zip(point_idx, lane_idx):
        result[p] = lanes[q].id
    return result


# ---------------------------------------------------------------------------------- predicates


@predicate("following_lane_with_lead")
def _following(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    w = window(scenario)
    led = lead_mask(scenario, th)[:, w].any(axis=0)
    if led.mean() < 0.6:
        return f"a lead is ahead in the lane only {100 * led.mean():.0f}% of the time"
    if ego_speed(scenario)[w].mean() < th.moving_speed:
        return "the ego hardly moves"
    return None


def _started_from_standstill(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    speed = ego_speed(scenario)
    first, last = scenario.simulation_range
    if speed[first] > th.stopped_speed:
        return f"the ego is not at a standstill when the scenario starts ({speed[first]:.1f} m/s)"
    if speed[first : last + 1].max() < th.moving_speed:
        return "the ego never gets going"
    return None


def heading_change(scenario: Scenario) -> np.ndarray:
    """Heading relative to the heading at the first simulated step, unwrapped, over the window."""
    yaw = np.unwrap(scenario.ego.pose[window(scenario), 2])
    return yaw - yaw[0]


@predicate("starting_left_turn")
def _starting_left(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    problem = _started_from_standstill(scenario, th)
    if problem:
        return problem
    turned = heading_change(scenario).max()
    return None if turned >= th.turn_angle else f"the ego turns left by only {np.degrees(turned):.0f} deg"


@predicate("starting_right_turn")
def _starting_right(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    problem = _started_from_standstill(scenario, th)
    if problem:
        return problem
    turned = -heading_change(scenario).min()
    return None if turned >= th.turn_angle else f"the ego turns right by only {np.degrees(turned):.0f} deg"


def _inside_any(areas, xy: np.ndarray) -> np.ndarray:
    if not areas:
        return np.zeros(len(xy), dtype=bool)
    union = shapely.union_all([Polygon(a.polygon) for a in areas])
    return shapely.contains_xy(union, xy[:, 0], xy[:, 1])


@predicate("starting_straight_traffic_light_intersection_traversal")
def _starting_straight(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    problem = _started_from_standstill(scenario, th)
    if problem:
        return problem
    w = window(scenario)
    if np.abs(heading_change(scenario)).max() > th.straight_angle:
        return "the ego turns instead of going straight"
    crossed = _inside_any(scenario.map.intersections, scenario.ego.pose[w, :2]).any()
    if not crossed:
        return "the ego never enters the intersection"
    first = scenario.start_index
    lights = scenario.traffic_lights
    if not lights.lane_ids or not (lights.status[first] == 2).any():
        return "no red light when the ego waits"
    return None


@predicate("stopping_with_lead")
def _stopping_with_lead(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    speed = ego_speed(scenario)
    first, last = scenario.simulation_range
    if speed[first] < th.moving_speed:
        return "the ego is not moving when the scenario starts"
    stopped = np.nonzero(speed[first : last + 1] < th.stopped_speed)[0]
    if len(stopped) == 0:
        return "the ego never stops"
    t = first + stopped[0]
    leads = lead_mask(scenario, th)[:, t]
    rel = tracks_in_ego_frame(scenario)[:, t]
    track_speed = np.linalg.norm(scenario.tracks.velocity[:, t], axis=-1)
    close = leads & (rel[:, 0] < 0.5 * scenario.ego.vehicle.length + 15.0) & (track_speed < 0.5)
    return None if close.any() else "no stopped lead close ahead when the ego stops"


@predicate("stationary_in_traffic")
def _stationary_in_traffic(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    w = window(scenario)
    stopped = ego_speed(scenario)[w] < th.stopped_speed
    if stopped.sum() * DT < th.stationary_duration:
        return f"the ego stands still for only {stopped.sum() * DT:.1f} s"
    distance = np.linalg.norm(scenario.tracks.pose[:, w, :2] - ego_center(scenario)[None, w], axis=-1)
    vehicles = (scenario.tracks.types == int(TrackType.VEHICLE))[:, None] & scenario.tracks.valid[:, w]
    around = (vehicles & (distance < th.near_radius)).sum(axis=0)
    if np.median(around[stopped]) < 3:
        return "too few vehicles around the waiting ego"
    return None


def _lane_neighbors(scenario: Scenario) -> Dict[str, set]:
    """Lanes one lane change away from each lane (neighbours, also across a roadblock boundary)."""
    lanes = scenario.map.lane_by_id()
    beside = {i: {n for n in (lane.left_neighbor, lane.right_neighbor) if n} for i, lane in lanes.items()}
    result = {}
    for i, lane in lanes.items():
        near = set(beside[i])
        for succ in lane.successors:
            near |= beside.get(succ, set())
        for n in list(beside[i]):
            near |= set(lanes[n].successors)
        result[i] = near
    return result


@predicate("changing_lane")
def _changing_lane(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    lanes = lane_under_ego(scenario)
    first, last = scenario.simulation_range
    near = _lane_neighbors(scenario)
    previous = None
    for t in range(first, last + 1):
        if lanes[t] is None:
            continue
        if previous is not None and lanes[t] != previous and lanes[t] in near.get(previous, set()):
            return None
        previous = lanes[t]
    return "the ego never moves into a neighbouring lane"


@predicate("behind_long_vehicle")
def _behind_long_vehicle(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    w = window(scenario)
    long = scenario.tracks.size[:, 0] >= th.long_vehicle_length
    behind = (lead_mask(scenario, th)[:, w] & long[:, None]).any(axis=0)
    if behind.sum() * DT < th.long_vehicle_duration:
        return f"a long vehicle leads the ego for only {behind.sum() * DT:.1f} s"
    return None


@predicate("near_multiple_vehicles")
def _near_multiple(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    w = window(scenario)
    distance = np.linalg.norm(scenario.tracks.pose[:, w, :2] - ego_center(scenario)[None, w], axis=-1)
    vehicles = (scenario.tracks.types == int(TrackType.VEHICLE))[:, None] & scenario.tracks.valid[:, w]
    most = int((vehicles & (distance < th.near_radius)).sum(axis=0).max())
    return None if most >= th.near_vehicles else f"at most {most} vehicles near the ego"


@predicate("high_magnitude_speed")
def _high_speed(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    top = ego_speed(scenario)[window(scenario)].max()
    return None if top >= th.high_speed else f"top speed only {top:.1f} m/s"


@predicate("high_lateral_acceleration")
def _high_lateral(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    top = np.abs(scenario.ego.acceleration[window(scenario), 1]).max()
    return None if top >= th.high_lateral_accel else f"peak lateral acceleration only {top:.2f} m/s^2"


@predicate("low_magnitude_speed")
def _low_speed(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    speed = ego_speed(scenario)[window(scenario)]
    slow = (speed > th.stopped_speed) & (speed < th.low_speed)
    if slow.mean() < 0.5:
        return f"the ego moves slowly only {100 * slow.mean():.0f}% of the time"
    return None


@predicate("waiting_for_pedestrian_to_cross")
def _waiting_for_pedestrian(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    first, last = scenario.simulation_range
    speed = ego_speed(scenario)
    peds = np.nonzero(scenario.tracks.types == int(TrackType.PEDESTRIAN))[0]
    if len(peds) == 0 or not scenario.map.crosswalks:
        return "no pedestrian or crosswalk"
    crosswalks = shapely.union_all([Polygon(a.polygon) for a in scenario.map.crosswalks])
    center = ego_center(scenario)
    waited = False
    for t in range(first, last + 1):
        if speed[t] >= th.stopped_speed:
            continue
        xy = scenario.tracks.pose[peds, t, :2]
        on = shapely.contains_xy(crosswalks, xy[:, 0], xy[:, 1]) & scenario.tracks.valid[peds, t]
        close = np.linalg.norm(xy - center[t], axis=1) < th.pedestrian_distance
        if (on & close).any():
            waited = True
            break
    if not waited:
        return "the ego never waits while a pedestrian is on a crosswalk close by"
    if speed[t:].max() < th.moving_speed:
        return "the ego does not drive on after the pedestrian"
    return None


@predicate("traversing_pickup_dropoff")
def _traversing_pickup_dropoff(scenario: Scenario, th: BehaviourThresholds) -> Optional[str]:
    w = window(scenario)
    inside = _inside_any(scenario.map.pickup_dropoffs, scenario.ego.pose[w, :2])
    moving = ego_speed(scenario)[w] > th.stopped_speed
    return None if (inside & moving).any() else "the ego never drives through a pick-up/drop-off area"
