"""The worlds' expert asked from any ego state: the plan the logs' driver would follow from there.

A scenario log only shows what the expert did from the states it visited. `WorldExpert` rebuilds the
scenario's world from the file (map, signal states, every logged road user) and runs the very
`Simulation` machinery that drove the ego when the log was generated, with vehicle 0 the only driven
vehicle and everybody else replayed as logged (the expert is privileged: it reads the log's future,
as its prediction of the other vehicles). From an arbitrary pose, speed and acceleration it first
joins the route's nearest lane with the lane-change blend (a quintic smoothstep whose length follows
the speed, as the expert's own lane changes), then takes its speed from the same IDM+ command, speed
profile, lights, crosswalks, leaders, yielding and lane changes as the generated logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import shapely

from polaris_planner.scene.schema import Scenario, TrackType
from polaris_planner.time_sampling import DT, FUTURE_STEPS
from polaris_planner.worlds.agents import Cast, VehicleAgent
from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.geometry import atan2, catmull_rom, wrap_angle
from polaris_planner.worlds.junctions import Crossing
from polaris_planner.worlds.mapbuild import WorldMap
from polaris_planner.worlds.paths import PATH_SPACING, Path, blend_paths, offset_path
from polaris_planner.worlds.simulation import Simulation, _Boxes

HEADING_WEIGHT = 4.0  # m per rad when choosing the lane to return to (a lane pointing elsewhere is not it)
OFF_ROUTE_PENALTY = 2.0  # m added to lanes that do not lead along the route
ROUTE_SEARCH = 10.0  # m: beyond this from every route lane, any lane of the map may be joined
RETURN_MARGIN = 20.0  # m of the offset path beyond the return blend (the blend samples it)
DENSIFY = 4  # stored centerline points (1 m apart) -> the generator's 0.25 m lane geometry


@dataclass
class ExpertPlan:
    """The expert's plan from a state: rear-axle poses (global), speeds and accelerations at 10 Hz,
    row 0 being the state it was asked from (on its path)."""

    pose: np.ndarray  # (K + 1, 3) x, y, heading
    speed: np.ndarray  # (K + 1,)
    accel: np.ndarray  # (K + 1,)
    lane_id: str  # the lane it returns to


class LoggedTraffic:
    """Every logged road user of a scenario, in the expert's local frame, at one log row at a time.

    Also the `crowd` the simulation asks for pedestrians: a pedestrian is on a crossing when it stands
    inside a crosswalk polygon."""

    def __init__(self, scenario: Scenario, origin: np.ndarray, crossing_polygons: Sequence) -> None:
        tracks = scenario.tracks
        static = np.array([t.startswith("static") for t in tracks.track_ids], dtype=bool)
        static |= tracks.types == int(TrackType.STATIC_OBJECT)
        pedestrian = (tracks.types == int(TrackType.PEDESTRIAN)) & ~static
        vehicle = ~static & ~pedestrian
        self.vehicles, self.statics, self.pedestrians = (np.nonzero(m)[0] for m in (vehicle, static, pedestrian))
        self.track_center = tracks.pose[..., :2] - origin
        heading = tracks.pose[..., 2]
        self.track_direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        self.track_velocity = tracks.velocity
        self.valid = tracks.valid
        self.track_half_length, self.track_half_width = tracks.size[:, 0] / 2, tracks.size[:, 1] / 2
        self.half_length = self.track_half_length[self.pedestrians]
        self.half_width = self.track_half_width[self.pedestrians]
        self.last_row = tracks.valid.shape[1] - 1
        self.inside_all = self._inside(tracks.pose[self.pedestrians, :, :2] - origin, crossing_polygons)
        self.inside_all &= self.valid[self.pedestrians][..., None]
        self.at(0)

    @staticmethod
    def _inside(xy: np.ndarray, polygons: Sequence) -> np.ndarray:
        """(P, T, C): pedestrian p stands inside crosswalk c at row t."""
        inside = np.zeros((*xy.shape[:2], len(polygons)), dtype=bool)
        for c, polygon in enumerate(polygons):
            inside[..., c] = shapely.contains_xy(polygon, xy[..., 0], xy[..., 1])
        return inside

    def row_of(self, row):
        return np.clip(row, 0, self.last_row)

    def at(self, row: int) -> None:
        """Move the replay to log row `row` (clamped to the log)."""
        self.row = int(self.row_of(row))
        peds = self.pedestrians
        self.xy = self.track_center[peds, self.row]
        self.velocity = self.track_velocity[peds, self.row]
        self.direction = self.track_direction[peds, self.row]
        self.inside = self.inside_all[:, self.row]

    # -- the crowd interface of `Simulation` --------------------------------------------------------
    def __len__(self) -> int:
        return len(self.pedestrians)

    def on_crossing(self) -> np.ndarray:
        return self.inside.any(axis=1)


class _ReplayedWorld(Simulation):
    """`Simulation` with one driven vehicle (the ego) among logged boxes: vehicles, then statics,
    then pedestrians, each active where the log has it."""

    def __init__(self, world: WorldMap, crossings: Sequence[Crossing], ego: VehicleAgent, scenario: Scenario, origin, config):
        super().__init__(world, Cast(vehicles=[ego]), crossings, None, config, steps=0)
        self.traffic = LoggedTraffic(scenario, origin, self.crossing_polygons)
        self.crowd = self.traffic
        statics = self.traffic.statics
        self.static_xy = self.traffic.track_center[statics, 0]
        self.static_direction = self.traffic.track_direction[statics, 0]
        self.static_hl, self.static_hw = self.traffic.track_half_length[statics], self.traffic.track_half_width[statics]
        self.ego_changes: List[Tuple[int, str, str]] = []

    def _others(self, center: np.ndarray, direction: np.ndarray) -> _Boxes:
        traffic, row = self.traffic, self.traffic.row
        cars, statics, peds = traffic.vehicles, traffic.statics, traffic.pedestrians
        order = np.concatenate([cars, statics, peds])
        return _Boxes(
            xy=np.concatenate([center, traffic.track_center[order, row]]),
            direction=np.concatenate([direction, traffic.track_direction[order, row]]),
            half_length=np.concatenate([self.length / 2, traffic.track_half_length[order]]),
            half_width=np.concatenate([self.width / 2, traffic.track_half_width[order]]),
            velocity=np.concatenate([self.v[:, None] * direction, traffic.track_velocity[order, row]]),
            active=np.concatenate([self.active, traffic.valid[order, row]]),
        )

    def _predict_others(self, who, tau, mask, first_ped, pts, vel, direction) -> None:
        """Logged vehicles are where the log has them `tau` seconds on (where it still has them);
        pedestrians walk on at constant velocity, as in the generator."""
        traffic = self.traffic
        logged = mask & (who < first_ped)
        track = traffic.vehicles[who[logged] - len(self.vehicles)]
        rows = traffic.row_of(traffic.row + np.rint(tau[logged] / DT).astype(np.int64))
        seen = traffic.valid[track, rows]
        now = traffic.row
        pts[logged] = np.where(seen[:, None], traffic.track_center[track, rows], traffic.track_center[track, now] + traffic.track_velocity[track, now] * tau[logged, None])
        vel[logged] = np.where(seen[:, None], traffic.track_velocity[track, rows], traffic.track_velocity[track, now])
        direction[logged] = np.where(seen[:, None], traffic.track_direction[track, rows], traffic.track_direction[track, now])
        super()._predict_others(who, tau, mask & (who >= first_ped), first_ped, pts, vel, direction)

    def _occupied_crossings(self, on_crossing: np.ndarray) -> np.ndarray:
        return self.traffic.inside.any(axis=0)

    def rollout(self, path: Path, s: float, speed: float, accel: float, row: int, lights: np.ndarray, steps: int):
        """Drive the ego from arc length `s` on `path` for `steps` steps from log row `row`."""
        self._install(0, path)
        self.s[:], self.v[:], self.a[:] = s, speed, accel
        self.change_end[:], self.merge_until[:], self.merge_speed[:] = -np.inf, 0, np.inf
        self._candidates, self._conflicts = None, None
        self.ego_changes = []
        ref_log, direction_log = np.zeros((steps + 1, 2)), np.zeros((steps + 1, 2))
        speed_log, accel_log = np.zeros(steps + 1), np.zeros(steps + 1)
        for k in range(steps + 1):
            self.step = k
            self.traffic.at(row + k)
            ref, direction, center = self._poses()
            ref_log[k], direction_log[k], speed_log[k] = ref[0], direction[0], self.v[0]
            if k == steps:
                accel_log[k] = accel_log[k - 1] if k else self.a[0]
                break
            status = lights[self.traffic.row] if lights.size else np.zeros(0, dtype=np.int64)
            accel_log[k] = self._drive(k, ref, direction, center, status, self.traffic.on_crossing())[0]
        return ref_log, direction_log, speed_log, accel_log


def world_from_scenario(scenario: Scenario, origin: np.ndarray) -> Tuple[WorldMap, List[Crossing]]:
    """The simulation's map of a scenario file, moved by `-origin` (local coordinates keep precision)."""
    data = scenario.map

    def moved(lane):
        return type(lane)(
            **{**lane.__dict__, "centerline": catmull_rom(lane.centerline - origin, DENSIFY), "left_boundary": lane.left_boundary - origin,
               "right_boundary": lane.right_boundary - origin}
        )

    def area(item):
        return type(item)(item.id, item.polygon - origin, list(item.lane_ids))

    lanes = {lane.id: moved(lane) for lane in data.lanes}
    blocks = {b.id: type(b)(b.id, b.polygon - origin, list(b.lane_ids), b.is_connector, list(b.predecessors), list(b.successors)) for b in data.roadblocks}
    world = WorldMap(
        lanes=lanes,
        roadblocks=blocks,
        drivable_areas=[area(a) for a in data.drivable_areas],
        crosswalks=[area(a) for a in data.crosswalks],
        stop_lines=[area(a) for a in data.stop_lines],
        carparks=[area(a) for a in data.carparks],
        pickup_dropoffs=[area(a) for a in data.pickup_dropoffs],
        intersections=[area(a) for a in data.intersections],
        signal_group={lane_id: k for k, lane_id in enumerate(scenario.traffic_lights.lane_ids)},
        lane_width={},
    )
    crossings = [Crossing(c.id, np.zeros(2), np.zeros(2), signalised=False) for c in world.crosswalks]
    return world, crossings


def return_profile(offset: float, drift: float, curve_ahead: float, length: float, margin: float) -> np.ndarray:
    """Lateral offsets (every PATH_SPACING m) from `offset` with slope `drift` down to 0 with zero slope
    and bend at `length`, then 0 for `margin` m: a quintic Hermite curve whose second derivative at
    the start is the cubic Hermite's (-6 offset / length^2 - 4 drift / length: replanned every step
    from wherever the vehicle is, it brings the vehicle back like a damped spring, damping ratio 0.82)
    plus `curve_ahead`, the path's curvature some way ahead less its curvature here: the plan then
    turns into and out of curves before the path does, by as much as a tracker lags behind. Unlike
    the cubic, it ends without a curvature step."""
    u = np.minimum(PATH_SPACING * np.arange(int(math.ceil((length + margin) / PATH_SPACING)) + 1) / length, 1.0)
    bend = -6.0 * offset / length**2 - 4.0 * drift / length + curve_ahead
    u2, u3 = u * u, u * u * u
    h0 = 1 - 10 * u3 + 15 * u2 * u2 - 6 * u3 * u2
    h1 = u - 6 * u3 + 8 * u2 * u2 - 3 * u3 * u2
    h2 = 0.5 * (u2 - 3 * u3 + 3 * u2 * u2 - u3 * u2)
    return offset * h0 + drift * length * h1 + bend * length**2 * h2


class WorldExpert:
    """The generator's expert ego, asked from any state of a scenario (privileged: reads the whole log).

    `plan(row, pose, speed, accel)` returns the 8 s plan (10 Hz) from log row `row` and the given
    rear-axle pose (global x, y, heading), speed and longitudinal acceleration."""

    def __init__(self, scenario: Scenario, config: Optional[WorldConfig] = None, horizon_steps: int = FUTURE_STEPS) -> None:
        self.config = config or WorldConfig()
        self.horizon_steps = horizon_steps
        self.origin = np.array(scenario.ego.pose[scenario.start_index, :2], dtype=np.float64)
        self.world, crossings = world_from_scenario(scenario, self.origin)
        self.route = [b for b in scenario.route_roadblock_ids if b in self.world.roadblocks]
        if not self.route:
            raise ValueError(f"scenario {scenario.metadata.token}: none of its route roadblocks is on its map")
        self.lights = scenario.traffic_lights.status
        self._segments = self._lane_segments()
        ego = self._ego_agent(scenario)
        self.sim = _ReplayedWorld(self.world, crossings, ego, scenario, self.origin, self.config)
        self.good = self.sim.graph.good_lanes(self.route)

    def _ego_agent(self, scenario: Scenario) -> VehicleAgent:
        vehicle = scenario.ego.vehicle
        pose = scenario.ego.pose[scenario.start_index]
        lane_id, _, _ = self._nearest_lane(pose[:2] - self.origin, float(pose[2]))
        expert = self.config.expert
        return VehicleAgent(
            lane_id=lane_id,
            s=0.0,
            speed=0.0,
            length=vehicle.length,
            width=vehicle.width,
            height=vehicle.height,
            route=list(self.route),
            driver=expert.driver,
            lane_change=expert.lane_change,
            center_offset=vehicle.rear_axle_to_center,
            rear_overhang=vehicle.rear_length,
            exits=False,
        )

    def _lane_segments(self):
        """Per lane: segment starts, vectors and headings of its centerline, for nearest-lane queries."""
        table = {}
        for lane_id, lane in self.world.lanes.items():
            a = lane.centerline[:-1]
            d = np.diff(lane.centerline, axis=0)
            table[lane_id] = (a, d, np.arctan2(d[:, 1], d[:, 0]), np.maximum((d * d).sum(axis=1), 1e-12))
        return table

    def _nearest_lane(self, xy: np.ndarray, heading: float, lanes: Optional[Sequence[str]] = None) -> Tuple[str, float, float]:
        """(lane id, distance, heading difference) of the lane that best matches a pose."""
        best = (None, math.inf, math.inf, math.inf)
        for lane_id in lanes if lanes is not None else self.world.lanes:
            a, d, angle, norm = self._segments[lane_id]
            t = np.clip(((xy - a) * d).sum(axis=1) / norm, 0.0, 1.0)
            distance = np.hypot(*(a + t[:, None] * d - xy).T)
            k = int(np.argmin(distance))
            turn = abs(float(wrap_angle(angle[k] - heading)))
            score = float(distance[k]) + HEADING_WEIGHT * turn
            if lanes is not None and lane_id not in self.good:
                score += OFF_ROUTE_PENALTY
            if score < best[3]:
                best = (lane_id, float(distance[k]), turn, score)
        return best[0], best[1], best[2]

    def _return_lane(self, xy: np.ndarray, heading: float) -> Tuple[str, List[str]]:
        """The lane to drive on and the roadblock route to follow from it."""
        route_lanes = [lane for block in self.route for lane in self.world.roadblocks[block].lane_ids]
        lane_id, distance, _ = self._nearest_lane(xy, heading, route_lanes)
        if distance <= ROUTE_SEARCH:
            return lane_id, self.route
        lane_id, _, _ = self._nearest_lane(xy, heading)
        return lane_id, [self.world.lanes[lane_id].roadblock_id, *self.route]

    def plan(self, row: int, pose: Sequence[float], speed: float, accel: float = 0.0) -> ExpertPlan:
        """The plan from `pose` at log row `row`.

        A lane change the driver starts at once (its lane is blocked, the route needs another lane) is
        planned as a return to the new lane from where the vehicle is: asked again half-way, the
        expert goes on with it instead of starting it over (a blend restarted every step never leaves
        its lane)."""
        xy = np.asarray(pose[:2], dtype=np.float64) - self.origin
        heading = float(pose[2])
        speed = max(float(speed), 0.0)
        lane_id, route = self._return_lane(xy, heading)
        params = self.config.expert.lane_return
        length = float(np.clip(params.duration * speed, params.min_length, params.max_length))
        rollout = self._drive_from(lane_id, route, xy, heading, speed, float(accel), length, row)
        changes = [change for change in self.sim.ego_changes if change[0] == 0]
        if changes:
            lane_id = changes[0][2]
            change = self.config.expert.lane_change
            length = float(np.clip(change.duration * speed, change.min_length, change.max_length))
            rollout = self._drive_from(lane_id, route, xy, heading, speed, float(accel), length, row)
        ref, direction, v, a = rollout
        poses = np.concatenate([ref + self.origin, atan2(direction[:, 1], direction[:, 0])[:, None]], axis=1)
        return ExpertPlan(poses, v, a, lane_id)

    def _drive_from(self, lane_id: str, route: List[str], xy: np.ndarray, heading: float, speed: float, accel: float,
                    length: float, row: int):
        """The rollout from a pose that joins `lane_id` over `length` m (the return profile), then drives on."""
        good = self.good if route is self.route else self.sim.graph.good_lanes(route)
        target = self.sim._plan_path(lane_id, route, good)
        s = target.nearest_s(xy)
        _, offset = target.project(xy[None], np.array([s]))
        _, tangent = target.sample(np.array(s))
        drift = math.tan(float(wrap_angle(heading - math.atan2(tangent[1], tangent[0]))))
        lead = self.config.expert.lane_return.tracking_lead * speed
        curve_ahead = float(np.interp(s + lead, target.s, target.curvature) - np.interp(s, target.s, target.curvature))
        beside = offset_path(target, s, return_profile(float(offset[0]), drift, curve_ahead, length, RETURN_MARGIN))
        path = blend_paths(beside, target, s, length + RETURN_MARGIN, self.sim.crossing_polygons, events_from=s)
        return self.sim.rollout(path, s, speed, accel, row, self.lights, self.horizon_steps)
