"""Joint 10 Hz simulation of the ego, traffic and pedestrians on a world map.

Every vehicle (the ego is vehicle 0) moves along its own path with an IDM+ controller: the command
is the smaller of a free-road term (towards a speed profile that respects limits and curves ahead)
and an interaction term per obstacle. Obstacles are found by projecting every other box onto the
vehicle's path: a box whose lateral extent reaches into the vehicle's swept corridor ahead is in the
way. Boxes predicted (along their own paths) to enter the corridor soon count as obstacles too,
which makes drivers yield to crossing and merging traffic. Red and yellow lights, occupied
crosswalks and lane ends add stationary obstacles. Lane changes (required by the route, around a
blocked lane, or wished for) replace the path by a smooth blend once the target lane has safe gaps.
All vehicles are updated together from the same snapshot, so everybody reacts to everybody.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Set, Tuple

import numpy as np
from shapely.geometry import Polygon

from polaris_planner.scene.schema import LightStatus
from polaris_planner.time_sampling import DT
from polaris_planner.worlds.agents import Cast, VehicleAgent
from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.control import Drivers, command, safe_speed, speed_profile
from polaris_planner.worlds.gaps import gap_speed, gaps_suffice
from polaris_planner.worlds.geometry import atan2
from polaris_planner.worlds.junctions import Crossing
from polaris_planner.worlds.lanegraph import LaneGraph
from polaris_planner.worlds.mapbuild import WorldMap
from polaris_planner.worlds.paths import PATH_SPACING, Path, blend_paths, path_from_lanes
from polaris_planner.worlds.pedestrians import Crowd
from polaris_planner.worlds.signals import SignalPlan

UNDECIDED, GO, STOP = 0, 1, 2
COLUMNS = 4  # path geometry table: x, y, tangent x, tangent y (curvature and speed profile kept apart)
MAX_STOPS = 4  # stop lines per path
MAX_CROSSINGS = 6  # crosswalks per path
NO_EVENT = 1e9
BEHIND_LENGTH = 50.0  # m of lanes kept behind a path's start, to locate vehicles behind the driver
FREE_PREVIEW = 0.5  # s: the desired speed is read this far ahead on the speed profile
CONFLICT_PERIOD = 2  # steps between the ego's predictions of boxes entering its corridor
CANDIDATE_PERIOD = 5  # steps between refreshes of the (vehicle, box) pairs worth projecting
CANDIDATE_SLACK = 15.0  # m added to the reach for those refreshes (two boxes close 15 m in 0.5 s at most)
PROJECTION_STEPS = 2  # Newton steps per projection (one is not enough from a chord guess on a tight turn)
REACH_BASE = 25.0  # m: traffic considers boxes within REACH_BASE + REACH_TIME * speed (+ margin)
REACH_TIME = 4.0  # s
REACH_MARGIN = 15.0  # m for box extents and curved paths
EGO_LOOK_BACK = 60.0  # m behind the ego within which boxes may be predicted to come up beside it


@dataclass
class SimulationLog:
    """Everything the scenario export needs, in the local frame. Vehicle 0 is the ego."""

    ref_xy: np.ndarray  # (N, T, 2) reference points (ego: rear axle)
    center_xy: np.ndarray  # (N, T, 2) box centres
    heading: np.ndarray  # (N, T), from the logged unit directions (bit-stable atan2)
    speed: np.ndarray  # (N, T)
    accel: np.ndarray  # (N, T)
    curvature: np.ndarray  # (N, T) of the path at the reference point
    active: np.ndarray  # (N, T)
    ped_xy: np.ndarray  # (P, T, 2)
    ped_velocity: np.ndarray  # (P, T, 2)
    ped_on_crossing: np.ndarray  # (P, T)
    light_status: np.ndarray  # (T, G)
    ego_lanes: List[str]  # lane under the ego's reference point per step
    ego_lane_changes: List[Tuple[int, str, str]]  # (step, from lane, to lane) when a change starts
    ego_route: List[str]


@dataclass
class _Boxes:
    xy: np.ndarray
    direction: np.ndarray  # (M, 2) unit vectors along each box (no angles: see geometry.atan2)
    half_length: np.ndarray
    half_width: np.ndarray
    velocity: np.ndarray
    active: np.ndarray


@dataclass
class _Obstacles:
    """Obstacles of this step: one entry per (vehicle, box) in the way, plus stop-type gaps (N, 3)."""

    vehicle: np.ndarray
    other: np.ndarray  # index of the box in the way (vehicles, then statics, then pedestrians)
    gap: np.ndarray
    speed: np.ndarray
    static: np.ndarray
    stop_gaps: np.ndarray

    def blocked(self, count: int, distance: np.ndarray) -> np.ndarray:
        """Per vehicle: a static object stands in its lane within `distance`, or its nearest obstacle is
        a stationary vehicle queued within a car length or two of one (waiting behind it is futile)."""
        static = np.full(count, np.inf)
        if len(self.gap) == 0:
            return np.zeros(count, dtype=bool)
        np.minimum.at(static, self.vehicle[self.static], self.gap[self.static])
        nearest = np.full(count, np.inf)
        np.minimum.at(nearest, self.vehicle, self.gap)
        first = np.full(count, -1)
        order = np.argsort(-self.gap)  # later writes win: the smallest gap per vehicle is written last
        first[self.vehicle[order]] = order
        speed = np.where(first >= 0, self.speed[np.maximum(first, 0)], np.inf)
        finite = np.isfinite(static)
        behind_static = np.full(count, np.inf)
        behind_static[finite] = static[finite] - np.minimum(nearest[finite], static[finite])
        queued = (speed < 0.3) & (behind_static > 1.0) & (behind_static < 25.0) & (static < 2 * distance)
        return (static < distance) | queued


@dataclass
class _Vehicle:
    spec: VehicleAgent
    path: Path
    route: List[str]
    good: Set[str]
    wish: Optional[Tuple[float, str]] = None


class Simulation:
    """Runs a `Cast` on a `WorldMap` for `steps` steps of DT seconds."""

    def __init__(
        self,
        world: WorldMap,
        cast: Cast,
        crossings: Sequence[Crossing],
        signal_plan: Optional[SignalPlan],
        config: WorldConfig,
        steps: int,
    ) -> None:
        self.world, self.config, self.steps = world, config, steps
        self.graph = LaneGraph(world)
        self.crossings = list(crossings)
        rings = {area.id: area.polygon for area in world.crosswalks}
        self.crossing_polygons = [Polygon(rings[c.area_id]) for c in self.crossings]
        self.plan = signal_plan
        self.cast = cast
        self._paths: Dict[Tuple, Path] = {}
        self.vehicles: List[_Vehicle] = []
        for spec in cast.vehicles:
            good = self.graph.good_lanes(spec.route)
            path = self._plan_path(spec.lane_id, spec.route, good)
            self.vehicles.append(_Vehicle(spec, path, list(spec.route), good, wish=spec.wish_change))
        n = len(self.vehicles)
        spec_of = [v.spec for v in self.vehicles]
        self.length = np.array([v.length for v in spec_of])
        self.width = np.array([v.width for v in spec_of])
        self.front = np.array([v.front for v in spec_of])
        self.rear = np.array([v.rear for v in spec_of])
        self.center_offset = np.array([v.center_offset for v in spec_of])
        self.drivers = Drivers.of(spec_of)
        self.blocked_distance = np.array([v.lane_change.blocked_distance for v in spec_of])
        self.exits = np.array([v.exits for v in spec_of])
        self.decision_period = np.array([v.lane_change.decision_period for v in spec_of])
        self.change_room = np.array([v.lane_change.min_length + 1.0 for v in spec_of])
        self.merge_speed = np.full(n, np.inf)  # speed to drop to while waiting for a gap to change lanes
        self.merge_until = np.zeros(n, dtype=np.int64)
        self.change_end = np.full(n, -np.inf)  # s where each vehicle's current lane change ends
        self.wish_time = np.array([np.inf if v.wish is None else v.wish[0] for v in self.vehicles])
        self.step = 0
        self._candidates: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._conflicts: Optional[Tuple[np.ndarray, np.ndarray, np.ndarray, float]] = None
        self.s = np.array([v.spec.s for v in self.vehicles], dtype=np.float64)
        self.v = np.array([v.speed for v in spec_of], dtype=np.float64)
        self.a = np.zeros(n)
        self.active = np.ones(n, dtype=bool)
        self.capacity = 0
        self._allocate(max(len(v.path.xy) for v in self.vehicles) + 400)
        for i in range(n):
            self._install(i, self.vehicles[i].path)
        self._init_statics()
        self.crowd = Crowd(cast.pedestrians)

    # ----------------------------------------------------------------------------------- setup

    def _plan_path(self, lane_id: str, route: Sequence[str], good: Set[str]) -> Path:
        """The path along the route from `lane_id`; a dead end where it cannot reach the route's end."""
        lanes = self.graph.follow(lane_id, route, good)
        dead_end = self.world.lanes[lanes[-1]].roadblock_id != route[-1]
        behind = self.graph.predecessors_behind(lane_id, BEHIND_LENGTH)
        key = (tuple(lanes), tuple(behind), dead_end)
        if key not in self._paths:  # many vehicles share a lane sequence; paths are never modified
            self._paths[key] = path_from_lanes(self.world, lanes, behind, dead_end, self.crossing_polygons)
        return self._paths[key]

    def _allocate(self, capacity: int) -> None:
        """(N, capacity, COLUMNS) path table; grows (keeping content) when a longer path arrives."""
        n = len(self.vehicles)
        table = np.zeros((n, capacity, COLUMNS))
        profile = np.zeros((n, capacity, 2))
        if self.capacity:
            table[:, : self.capacity] = self.table
            profile[:, : self.capacity] = self.profile
        else:
            self.origin = np.zeros(n)
            self.last = np.zeros(n)
            self.path_end = np.zeros(n)
            self.dead_end = np.zeros(n, dtype=bool)
            self.stop_s = np.full((n, MAX_STOPS), NO_EVENT)
            self.stop_group = np.zeros((n, MAX_STOPS), dtype=np.int64)
            self.decision = np.zeros((n, MAX_STOPS), dtype=np.int64)
            self.next_stop = np.zeros(n, dtype=np.int64)
            self.cross_in = np.full((n, MAX_CROSSINGS), NO_EVENT)
            self.cross_out = np.full((n, MAX_CROSSINGS), NO_EVENT)
            self.cross_idx = np.zeros((n, MAX_CROSSINGS), dtype=np.int64)
        self.capacity = capacity
        self.table, self.profile = table, profile
        self.flat = table.reshape(-1, COLUMNS)
        self.flat_profile = profile.reshape(-1, 2)

    def _install(self, i: int, path: Path) -> None:
        """Make `path` vehicle i's path (arrays for the vectorised step)."""
        if len(path.xy) > self.capacity:
            self._allocate(len(path.xy) + 400)
        k = len(path.xy)
        self.vehicles[i].path = path
        self.table[i, :k, 0:2], self.table[i, :k, 2:4] = path.xy, path.tangent
        self.profile[i, :k, 0] = path.curvature
        self.profile[i, :k, 1] = speed_profile(path, self.vehicles[i].spec.driver, self.front[i])
        self.origin[i], self.last[i] = path.s_origin, k - 1.000001
        self.path_end[i], self.dead_end[i] = path.end, path.dead_end
        self.stop_s[i], self.cross_in[i], self.cross_out[i] = NO_EVENT, NO_EVENT, NO_EVENT
        self.decision[i] = UNDECIDED
        self.next_stop[i] = 0
        for e, (s_stop, group) in enumerate(path.stops[:MAX_STOPS]):
            self.stop_s[i, e], self.stop_group[i, e] = s_stop, group
        for e, (s_in, s_out, idx) in enumerate(path.crossings[:MAX_CROSSINGS]):
            self.cross_in[i, e], self.cross_out[i, e], self.cross_idx[i, e] = s_in, s_out, idx

    def _init_statics(self) -> None:
        statics = self.cast.statics
        self.static_xy = np.array([o.center for o in statics], dtype=np.float64).reshape(-1, 2)
        self.static_direction = np.array([[math.cos(o.heading), math.sin(o.heading)] for o in statics]).reshape(-1, 2)
        self.static_hl = np.array([o.length / 2 for o in statics])
        self.static_hw = np.array([o.width / 2 for o in statics])

    # ------------------------------------------------------------------------------- lookups

    def _sample(self, rows: np.ndarray, s: np.ndarray, table: Optional[np.ndarray] = None) -> np.ndarray:
        """Rows of a path table (default: geometry; or `self.flat_profile`) of vehicles `rows` at arc
        lengths `s`, linearly interpolated."""
        table = self.flat if table is None else table
        f = np.minimum(np.maximum((s - self.origin[rows]) / PATH_SPACING, 0.0), self.last[rows])
        i = f.astype(np.int64)
        flat = rows * self.capacity + i
        low = table[flat]
        return low + (table[flat + 1] - low) * (f - i)[..., None]

    def _project(self, rows: np.ndarray, points: np.ndarray, guess: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length on the paths of `rows`, lateral offset (left positive) and path tangent of `points`
        (Newton steps along the local tangent from `guess`)."""
        base = rows * self.capacity
        origin, last = self.origin[rows], self.last[rows]
        px, py = points[:, 0], points[:, 1]
        s = guess
        for step in range(PROJECTION_STEPS + 1):
            f = np.minimum(np.maximum((s - origin) * (1.0 / PATH_SPACING), 0.0), last)
            i = f.astype(np.int64)
            low = self.flat[base + i]
            sample = low + (self.flat[base + i + 1] - low) * (f - i)[:, None]
            dx, dy = px - sample[:, 0], py - sample[:, 1]
            if step < PROJECTION_STEPS:
                s = s + dx * sample[:, 2] + dy * sample[:, 3]
        lateral = sample[:, 2] * dy - sample[:, 3] * dx
        return s, lateral, sample[:, 2:4]

    # --------------------------------------------------------------------------------- step

    def run(self) -> SimulationLog:
        n, steps = len(self.vehicles), self.steps
        p = len(self.cast.pedestrians)
        log_ref = np.zeros((n, steps, 2))
        log_center = np.zeros((n, steps, 2))
        log_direction = np.zeros((n, steps, 2))
        log_speed = np.zeros((n, steps))
        log_accel = np.zeros((n, steps))
        log_kappa = np.zeros((n, steps))
        log_active = np.zeros((n, steps), dtype=bool)
        log_ped = np.zeros((p, steps, 2))
        log_ped_vel = np.zeros((p, steps, 2))
        log_ped_on = np.zeros((p, steps), dtype=bool)
        times = np.arange(steps) * DT
        lights = self.plan.status(times) if self.plan is not None else np.zeros((steps, 0), dtype=np.int64)
        walk_left = self.plan.walk_time_left(times) if self.plan is not None else np.zeros(steps)
        ego_lanes: List[str] = []
        self.ego_changes = []
        rows = np.arange(n)
        self._settle_speeds(lights[0])
        for t in range(steps):
            self.step = t
            ref, direction, center = self._poses()
            log_ref[:, t], log_center[:, t], log_direction[:, t] = ref, center, direction
            log_kappa[:, t] = self._sample(rows, self.s, self.flat_profile)[:, 0]
            log_active[:, t] = self.active
            log_ped[:, t], log_ped_vel[:, t] = self.crowd.xy, self.crowd.velocity
            on_crossing = self.crowd.on_crossing()
            log_ped_on[:, t] = on_crossing
            ego_lanes.append(self.vehicles[0].path.lane_at(self.s[0]))
            log_speed[:, t] = self.v
            log_accel[:, t] = self._drive(t, ref, direction, center, lights[t], on_crossing)
            self._retire_exited()
            self.crowd.step(lambda ped, crossing_time: self._may_cross(ped, t * DT, walk_left[t], crossing_time))
        return SimulationLog(
            ref_xy=log_ref,
            center_xy=log_center,
            heading=atan2(log_direction[..., 1], log_direction[..., 0]),
            speed=log_speed,
            accel=log_accel,
            curvature=log_kappa,
            active=log_active,
            ped_xy=log_ped,
            ped_velocity=log_ped_vel,
            ped_on_crossing=log_ped_on,
            light_status=lights,
            ego_lanes=ego_lanes,
            ego_lane_changes=self.ego_changes,
            ego_route=list(self.vehicles[0].route),
        )

    def _poses(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference points, unit directions and box centres of the driven vehicles now."""
        state = self._sample(np.arange(len(self.vehicles)), self.s)
        ref, tangent = state[:, 0:2], state[:, 2:4]
        direction = tangent / np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
        return ref, direction, ref + self.center_offset[:, None] * direction

    def _drive(self, t: int, ref, direction, center, lights: np.ndarray, on_crossing: np.ndarray) -> np.ndarray:
        """One step of every driven vehicle: obstacles, lane changes, the IDM+ command, integration.
        Returns the acceleration actually applied (zero below standstill)."""
        obstacles = self._obstacles(ref, direction, center, lights, on_crossing)
        self._decide_lane_changes(t, center, direction, obstacles)
        accel = self._command(obstacles)
        v_new = np.maximum(self.v + accel * DT, 0.0)
        v_new = np.where((v_new < 0.01) & (accel <= 0.0), 0.0, v_new)
        actual = (v_new - self.v) / DT
        self.s = self.s + np.where(self.active, 0.5 * (self.v + v_new) * DT, 0.0)
        self.v, self.a = np.where(self.active, v_new, 0.0), np.where(self.active, actual, 0.0)
        return actual

    def _first_static(self, boxes: _Boxes) -> int:
        """Box index of the first static object: driven vehicles and replayed ones come before."""
        return len(boxes.xy) - len(self.crowd) - len(self.static_xy)

    def _others(self, center: np.ndarray, direction: np.ndarray) -> _Boxes:
        """Boxes of everyone: vehicles first, then static objects, then pedestrians."""
        vel = self.v[:, None] * direction
        return _Boxes(
            xy=np.concatenate([center, self.static_xy, self.crowd.xy]),
            direction=np.concatenate([direction, self.static_direction, self.crowd.direction]),
            half_length=np.concatenate([self.length / 2, self.static_hl, self.crowd.half_length]),
            half_width=np.concatenate([self.width / 2, self.static_hw, self.crowd.half_width]),
            velocity=np.concatenate([vel, np.zeros_like(self.static_xy), self.crowd.velocity]),
            active=np.concatenate([self.active, np.ones(len(self.static_xy), bool), np.ones(len(self.crowd), bool)]),
        )

    @staticmethod
    def _extents(tx: np.ndarray, ty: np.ndarray, direction: np.ndarray, hl: np.ndarray, hw: np.ndarray):
        """Half extents of boxes (unit `direction`) along and across a path with local tangent (tx, ty)."""
        c, s = direction[:, 0], direction[:, 1]
        cos = np.abs(tx * c + ty * s)
        sin = np.abs(tx * s - ty * c)
        return hl * cos + hw * sin, hl * sin + hw * cos

    def _obstacles(self, ref, tangent, center, lights, on_crossing) -> _Obstacles:
        """Who is in whose way: (vehicle, box) pairs with gap and speed along the vehicle's path, plus
        stop-type obstacles (lights, occupied crosswalks, lane ends) per vehicle."""
        traffic = self.config.traffic
        n = len(self.vehicles)
        boxes = self._others(center, tangent)
        # Obstacles farther than the distance covered in a few seconds do not change the command
        # (the ego looks the whole lookahead ahead); boxes just behind matter for passing, and the ego
        # also looks further back, for boxes that may come up beside it (see _ego_conflicts).
        reach = np.minimum(traffic.lookahead, REACH_BASE + REACH_TIME * self.v) + REACH_MARGIN
        reach[0] = traffic.lookahead + REACH_MARGIN
        behind = np.full(n, -8.0)
        behind[0] = -EGO_LOOK_BACK
        if self.step % CANDIDATE_PERIOD == 0 or self._candidates is None:
            self._candidates = self._candidate_pairs(boxes, ref, tangent, reach + CANDIDATE_SLACK, behind - CANDIDATE_SLACK)
        ii, jj = self._candidates
        dx, dy = boxes.xy[jj, 0] - ref[ii, 0], boxes.xy[jj, 1] - ref[ii, 1]
        along = dx * tangent[ii, 0] + dy * tangent[ii, 1]
        keep = (along > behind[ii]) & (dx * dx + dy * dy < reach[ii] ** 2) & boxes.active[jj] & self.active[ii]
        ii, jj, along = ii[keep], jj[keep], along[keep]
        s_proj, lateral, tan_at = self._project(ii, boxes.xy[jj], self.s[ii] + along)
        ext_lon, ext_lat = self._extents(tan_at[:, 0], tan_at[:, 1], boxes.direction[jj], boxes.half_length[jj], boxes.half_width[jj])
        in_band = np.abs(lateral) < self.width[ii] / 2 + ext_lat + traffic.lateral_margin
        gap = s_proj - ext_lon - (self.s + self.front)[ii]
        ahead = s_proj > (self.s + self.center_offset)[ii]
        is_obstacle = in_band & ahead & (gap < traffic.lookahead)
        speed = np.maximum(boxes.velocity[jj, 0] * tan_at[:, 0] + boxes.velocity[jj, 1] * tan_at[:, 1], 0.0)
        pair_vehicle, pair_other = ii[is_obstacle], jj[is_obstacle]
        pair_gap, pair_speed = gap[is_obstacle], speed[is_obstacle]
        first_static = self._first_static(boxes)
        pair_static = (jj[is_obstacle] >= first_static) & (jj[is_obstacle] < first_static + len(self.static_xy))
        # The ego also yields to boxes predicted to enter its corridor (crossing, merging, cutting in).
        ego_band = np.zeros(len(boxes.xy), dtype=bool)
        ego_band[jj[(ii == 0) & in_band]] = True
        ego_near = np.zeros(len(boxes.xy), dtype=bool)
        ego_near[jj[ii == 0]] = True
        if self.step % CONFLICT_PERIOD == 0 or self._conflicts is None:
            self._conflicts = (*self._ego_conflicts(boxes, ego_near & ~ego_band), float(self.s[0]))
        # In between refreshes the predicted conflict points stay put, so their gaps shrink as the ego moves.
        conflict_other, conflict_gap, conflict_speed, s_then = self._conflicts
        conflict_gap = np.maximum(conflict_gap - (self.s[0] - s_then), 0.0)
        stop_gaps = np.stack([self._light_gaps(lights), self._crossing_gaps(on_crossing), self._dead_end_gaps()], axis=1)
        return _Obstacles(
            vehicle=np.concatenate([pair_vehicle, np.zeros(len(conflict_gap), dtype=np.int64)]),
            other=np.concatenate([pair_other, conflict_other]),
            gap=np.concatenate([pair_gap, conflict_gap]),
            speed=np.concatenate([pair_speed, conflict_speed]),
            static=np.concatenate([pair_static, np.zeros(len(conflict_gap), dtype=bool)]),
            stop_gaps=stop_gaps,
        )

    def _candidate_pairs(self, boxes: _Boxes, ref: np.ndarray, tangent: np.ndarray, reach: np.ndarray, behind: np.ndarray):
        """(vehicle, box) pairs close enough to matter within the next CANDIDATE_PERIOD steps."""
        n = len(self.vehicles)
        dx = boxes.xy[None, :, 0] - ref[:, 0:1]
        dy = boxes.xy[None, :, 1] - ref[:, 1:2]
        along = dx * tangent[:, 0:1] + dy * tangent[:, 1:2]
        near = (along > behind[:, None]) & (dx * dx + dy * dy < (reach * reach)[:, None])
        near &= boxes.active[None] & self.active[:, None]
        near[np.arange(n), np.arange(n)] = False
        return np.nonzero(near)

    def _ego_conflicts(self, boxes: _Boxes, candidates_mask: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes near the ego but outside its corridor that are predicted (vehicles along their own
        paths, pedestrians at constant velocity) to enter it: their index, gap and speed along the
        ego's path. The ego yields if it would get there before they are through."""
        expert, traffic = self.config.expert, self.config.traffic
        n = len(self.vehicles)
        first_static = self._first_static(boxes)
        first_ped = first_static + len(self.static_xy)
        index = np.arange(len(boxes.xy))
        candidates = np.nonzero(candidates_mask & ((index < first_static) | (index >= first_ped)))[0]
        if len(candidates) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
        horizons = np.asarray(expert.prediction_horizons)
        who = np.tile(candidates, len(horizons))
        tau = np.repeat(horizons, len(candidates))
        is_vehicle = who < n
        pts = np.empty((len(who), 2))
        vel = np.empty((len(who), 2))
        direction = boxes.direction[who].copy()
        rows = who[is_vehicle]
        future = self._sample(rows, self.s[rows] + self.v[rows] * tau[is_vehicle])
        pts[is_vehicle] = future[:, 0:2] + self.center_offset[rows, None] * future[:, 2:4]
        vel[is_vehicle] = self.v[rows, None] * future[:, 2:4]
        direction[is_vehicle] = future[:, 2:4] / np.hypot(future[:, 2], future[:, 3])[:, None]
        self._predict_others(who, tau, ~is_vehicle, first_ped, pts, vel, direction)
        ego = self._sample(np.zeros(1, dtype=np.int64), self.s[:1])[0]
        along = (pts[:, 0] - ego[0]) * ego[2] + (pts[:, 1] - ego[1]) * ego[3]
        s_proj, lateral, tan_at = self._project(np.zeros(len(pts), dtype=np.int64), pts, self.s[0] + along)
        ext_lon, ext_lat = self._extents(tan_at[:, 0], tan_at[:, 1], direction, boxes.half_length[who], boxes.half_width[who])
        entering = np.abs(lateral) < self.width[0] / 2 + ext_lat + traffic.lateral_margin
        gap = s_proj - ext_lon - (self.s[0] + self.front[0])
        arrival = gap / max(self.v[0], 1.0)
        conflict = entering & (along > -8.0) & (gap > -0.5) & (gap < traffic.lookahead) & (arrival < tau + expert.yield_margin)
        speed = np.maximum(vel[:, 0] * tan_at[:, 0] + vel[:, 1] * tan_at[:, 1], 0.0)
        return who[conflict], np.maximum(gap[conflict], 0.0), speed[conflict]

    def _predict_others(self, who, tau, mask, first_ped, pts, vel, direction) -> None:
        """Fill in (where `mask`) where boxes `who` that no path drives will be `tau` seconds from now:
        pedestrians walk on at constant velocity."""
        ped = who[mask] - first_ped
        pts[mask] = self.crowd.xy[ped] + self.crowd.velocity[ped] * tau[mask, None]
        vel[mask] = self.crowd.velocity[ped]

    def _command(self, obstacles: _Obstacles) -> np.ndarray:
        """IDM+ acceleration per vehicle (see control.command); zero for vehicles that have left."""
        n = len(self.vehicles)
        desired = self._sample(np.arange(n), self.s + self.v * FREE_PREVIEW, self.flat_profile)[:, 1]
        merge_speed = np.where(self.merge_until > self.step, self.merge_speed, np.inf)
        accel = command(
            self.drivers, self.v, self.a, obstacles.vehicle, obstacles.gap, obstacles.speed, obstacles.stop_gaps, desired, merge_speed
        )
        return np.where(self.active, accel, 0.0)

    def _settle_speeds(self, lights: np.ndarray) -> None:
        """Lower initial speeds where the gap ahead would otherwise call for hard braking at once."""
        rows = np.arange(len(self.vehicles))
        on_crossing = self.crowd.on_crossing()
        for _ in range(2):
            state = self._sample(rows, self.s)
            ref, tangent = state[:, 0:2], state[:, 2:4]
            direction = tangent / np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
            center = ref + self.center_offset[:, None] * direction
            obstacles = self._obstacles(ref, direction, center, lights, on_crossing)
            self.decision[:] = UNDECIDED
            safe = np.full(len(rows), np.inf)
            k = obstacles.vehicle
            d = self.drivers
            np.minimum.at(safe, k, safe_speed(d, k, obstacles.gap, obstacles.speed, d.min_gap[k]))
            for column in range(obstacles.stop_gaps.shape[1]):
                safe = np.minimum(safe, safe_speed(d, rows, obstacles.stop_gaps[:, column], np.zeros(len(rows)), d.stop_gap))
            self.v = np.minimum(self.v, safe)

    def _light_gaps(self, lights: np.ndarray) -> np.ndarray:
        """Gap to the stop line each vehicle stops at: red, or yellow when stopping is comfortable."""
        n = len(self.vehicles)
        if lights.size == 0:
            return np.full(n, np.inf)
        rows = np.arange(n)
        front = self.s + self.front
        # The next stop line is the first one the front bumper has not passed (by more than 0.3 m).
        passed = self.stop_s[rows, self.next_stop] <= front - 0.3
        while passed.any():
            self.next_stop = np.where(passed, np.minimum(self.next_stop + 1, MAX_STOPS - 1), self.next_stop)
            still = self.stop_s[rows, self.next_stop] <= front - 0.3
            passed = still & passed & (self.next_stop < MAX_STOPS - 1)
        first = self.next_stop
        s_stop = self.stop_s[rows, first]
        has = s_stop > front - 0.3
        status = lights[self.stop_group[rows, first]]
        gap = s_stop - front
        green = status == int(LightStatus.GREEN)
        red = status == int(LightStatus.RED)
        decision = np.where(green, UNDECIDED, self.decision[rows, first])
        needed = self.v**2 / (2.0 * np.maximum(gap, 0.1))
        undecided = ~green & (decision == UNDECIDED)
        limit = np.where(red, 0.8 * self.drivers.max_decel, self.drivers.yellow_decel)
        decision = np.where(undecided, np.where(needed > limit, GO, STOP), decision)
        # A driver that went on at yellow still stops at red if that remains comfortable.
        decision = np.where(red & (decision == GO) & (needed < 0.8 * self.drivers.yellow_decel) & (gap > 0.5), STOP, decision)
        self.decision[rows, first] = decision
        return np.where(has & (decision == STOP), gap, np.inf)

    def _crossing_gaps(self, on_crossing: np.ndarray) -> np.ndarray:
        n = len(self.vehicles)
        if len(self.crossings) == 0:
            return np.full(n, np.inf)
        occupied = self._occupied_crossings(on_crossing)
        front = self.s + self.front
        waiting = (self.cross_in > (front - 0.2)[:, None]) & occupied[self.cross_idx] & (self.cross_in < NO_EVENT)
        gaps = np.where(waiting, self.cross_in - front[:, None] - 0.5, np.inf)
        return gaps.min(axis=1)

    def _occupied_crossings(self, on_crossing: np.ndarray) -> np.ndarray:
        """(C,) crossings with a pedestrian between their kerbs."""
        occupied = np.zeros(len(self.crossings), dtype=bool)
        for k, ped in enumerate(self.cast.pedestrians):
            if on_crossing[k] and ped.crossing is not None:
                occupied[ped.crossing] = True
        return occupied

    def _dead_end_gaps(self) -> np.ndarray:
        """Where a lane ends, drivers stop a shortest lane change before its end, so that they can
        still move over from standstill once a gap opens."""
        return np.where(self.dead_end, self.path_end - self.s - self.front - self.change_room, np.inf)

    def _retire_exited(self) -> None:
        gone = self.exits & ~self.dead_end & (self.s > self.path_end)
        gone[0] = False
        self.active &= ~gone

    # ------------------------------------------------------------------------- pedestrians

    def _may_cross(self, ped, time: float, walk_left: float, crossing_time: float) -> bool:
        """A pedestrian steps out only when due, in its walk phase if signalised, and when every vehicle
        that will pass the crosswalk can still stop comfortably before it (or has not come close)."""
        if time < ped.start_time:
            return False
        crossing = self.crossings[ped.crossing]
        if crossing.signalised and walk_left < crossing_time:
            return False
        front = self.s + self.front
        rear = self.s - self.rear
        mine = (self.cross_idx == ped.crossing) & (self.cross_in < NO_EVENT)
        distance = self.cross_in - front[:, None]
        stopping = self.config.traffic.pedestrian_stopping_distance(self.v)[:, None]
        inside = (front[:, None] > self.cross_in) & (rear[:, None] < self.cross_out)
        unsafe = mine & self.active[:, None] & (inside | ((distance >= 0) & (distance < stopping)))
        return not bool(unsafe.any())

    # ------------------------------------------------------------------------- lane changes

    def _decide_lane_changes(self, t: int, center: np.ndarray, direction: np.ndarray, obstacles: _Obstacles) -> None:
        blocked_all = obstacles.blocked(len(self.vehicles), self.blocked_distance)
        due_now = self.active & ((t + np.arange(len(self.vehicles))) % self.decision_period == 0)
        # Only a path that dead-ends (the route needs another lane), a blocked lane or a wish that has
        # come can start a lane change; nobody starts one while still in the last.
        reason = self.dead_end | blocked_all | (self.wish_time <= t * DT)
        for i in np.nonzero(due_now & reason & (self.s >= self.change_end))[0]:
            vehicle = self.vehicles[i]
            params = vehicle.spec.lane_change
            lane_id = vehicle.path.lane_at(self.s[i])
            if self.world.lanes[lane_id].is_connector:
                continue
            blocked = bool(blocked_all[i])
            due = self.path_end[i] - self.s[i] < max(params.required_distance, params.required_time * self.v[i])
            side = self._lane_change_side(vehicle, lane_id, t, blocked, due and self.dead_end[i])
            target = None if side is None else self.graph.neighbor(lane_id, side)
            if target is not None:
                self._try_lane_change(i, t, lane_id, target, center, direction)

    def _lane_change_side(self, vehicle: _Vehicle, lane_id: str, t: int, blocked: bool, due: bool) -> Optional[str]:
        """Why and where to change lanes: the route requires it and the lane's end is near (`due`), a
        static object blocks the lane (overtake on the left where possible), or a traffic driver's wish."""
        required = self.graph.required_change(lane_id, vehicle.good)
        if required is not None:
            return required.side if due or blocked else None
        if blocked:
            for side in ("left", "right"):
                target = self.graph.neighbor(lane_id, side)
                if target is not None and target in vehicle.good:
                    return side
        if vehicle.wish is not None and t * DT >= vehicle.wish[0]:
            target = self.graph.neighbor(lane_id, vehicle.wish[1])
            if target is not None and target in vehicle.good:
                return vehicle.wish[1]
        return None

    def _try_lane_change(self, i: int, t: int, lane_id: str, target: str, center: np.ndarray, direction: np.ndarray) -> None:
        vehicle = self.vehicles[i]
        params = vehicle.spec.lane_change
        length = float(np.clip(params.duration * self.v[i], params.min_length, params.max_length))
        room = self.path_end[i] - self.s[i] - self.front[i] - 1.0
        if self.dead_end[i] and room < length:
            if room < max(params.min_length, params.min_duration * self.v[i]):
                return  # too short at this speed: the lane end slows the driver down, then it fits
            length = room
        target_path = self._plan_path(target, vehicle.route, vehicle.good)
        hold = self._gap_blockers(i, target_path, length, center, direction)
        if hold is not None:
            # No room yet: line up with a gap beside us, and try again at the next decision.
            self.merge_speed[i] = hold
            self.merge_until[i] = t + params.decision_period
            return
        new_path = blend_paths(vehicle.path, target_path, float(self.s[i]), length, self.crossing_polygons)
        self._install(i, new_path)
        self.change_end[i] = float(self.s[i]) + length
        vehicle.wish = None
        self.wish_time[i] = np.inf
        if i == 0:
            self.ego_changes.append((t, lane_id, target))

    def _gap_blockers(self, i: int, target: Path, length: float, center: np.ndarray, direction: np.ndarray) -> Optional[float]:
        """None when the target lane has room now (no static object on the way in, enough gap to the
        new leader and from the new follower: time headways plus a faster follower's closing distance).
        Otherwise the speed to hold so as to line up with the nearest gap that would do (inf: none)."""
        params = self.vehicles[i].spec.lane_change
        ref = self._sample(np.array([i]), self.s[i : i + 1])[0, 0:2]
        s_me = target.nearest_s(ref)
        boxes = self._others(center, direction)
        delta = boxes.xy - ref
        along = delta[:, 0] * direction[i, 0] + delta[:, 1] * direction[i, 1]
        near = boxes.active & (np.abs(along) < 150.0)
        near[i] = False
        idx = np.nonzero(near)[0]
        if len(idx) == 0:
            return None
        s_o, lateral = target.project(boxes.xy[idx], s_me + along[idx])
        _, tangent = target.sample(s_o)
        ext_lon, ext_lat = self._extents(tangent[:, 0], tangent[:, 1], boxes.direction[idx], boxes.half_length[idx], boxes.half_width[idx])
        in_lane = np.abs(lateral) < self.width[i] / 2 + ext_lat + 0.3
        rel, ext_lon, idx = (s_o - s_me)[in_lane], ext_lon[in_lane], idx[in_lane]
        along = tangent[in_lane]
        speed = np.maximum(boxes.velocity[idx, 0] * along[:, 0] + boxes.velocity[idx, 1] * along[:, 1], 0.0)
        if ((idx >= self._first_static(boxes)) & (rel > 0) & (rel - ext_lon - self.front[i] < length + 20.0)).any():
            return np.inf  # a static object stands in the way of the manoeuvre
        v = float(self.v[i])
        # Where the lane ends (or leaves the route) drivers accept tighter gaps, except in front of the ego.
        forced = bool(self.dead_end[i])
        front_headway = params.forced_front_headway if forced else params.front_headway
        rear_headway = np.full(len(idx), params.forced_rear_headway if forced else params.rear_headway)
        rear_headway[idx == 0] = max(params.rear_headway, self.vehicles[0].spec.lane_change.rear_headway)
        if gaps_suffice(rel, ext_lon, speed, v, self.front[i], self.rear[i], params, front_headway, rear_headway):
            return None
        top = float(self._sample(np.array([i]), self.s[i : i + 1], self.flat_profile)[0, 1])
        room = float(self.path_end[i] - self.s[i]) if forced else np.inf
        return gap_speed(rel, ext_lon, speed, v, top, self.front[i], self.rear[i], params, front_headway, rear_headway, room)
