"""ScenarioBuilder: the writer API for converting recorded logs (and for tests) into a valid Scenario.

It fills what recorded data usually lacks: lane boundaries from a centerline and width (or the
centerline from the boundaries), roadblocks from lane neighbour links, velocities and accelerations
from poses, box sizes by type, the route from the ego's own path and the mission goal from its last
pose. `build()` validates, so a converter learns at once what its data still misses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from polaris_planner.scene.errors import ScenarioFormatError
from polaris_planner.scene.kinematics import body_to_global, derivative, global_to_body, masked_derivative
from polaris_planner.scene.polylines import boundaries_from_centerline, centerline_from_boundaries, open_ring
from polaris_planner.scene.routing import route_from_poses
from polaris_planner.scene.schema import (
    EgoTrack,
    Lane,
    LightStatus,
    MapData,
    PolygonArea,
    RoadBlock,
    Scenario,
    ScenarioMetadata,
    Tracks,
    TrackType,
    TrafficLights,
    VehicleParameters,
)
from polaris_planner.scene.topology import group_side_by_side, order_left_to_right, roadblock_links, roadblock_outline
from polaris_planner.scene.overlaps import warn_overlapping_lanes
from polaris_planner.scene.validation import AREA_LAYERS, validate_scenario

ArrayLike = Union[np.ndarray, Sequence]
TrackTypeLike = Union[TrackType, int, str]


def _default_track_sizes() -> Dict[TrackType, Tuple[float, float, float]]:
    return {
        TrackType.VEHICLE: (4.6, 1.9, 1.6),
        TrackType.PEDESTRIAN: (0.6, 0.6, 1.7),
        TrackType.BICYCLE: (1.8, 0.6, 1.7),
        TrackType.STATIC_OBJECT: (1.0, 1.0, 1.0),
    }


@dataclass(frozen=True)
class BuilderDefaults:
    """Fallbacks for data a recorded log lacks. Box sizes are typical for each type (length, width,
    height, metres); a 2-value size gets the type's height. A pose farther than
    `route_max_distance` metres from every lane does not contribute to the derived route."""

    track_sizes: Mapping[TrackType, Tuple[float, float, float]] = field(default_factory=_default_track_sizes)
    route_max_distance: float = 4.0
    derived_roadblock_prefix: str = "roadblock_"


def _points(name: str, value: ArrayLike, min_points: int) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] < 2:
        raise ScenarioFormatError([f"{name}: shape {array.shape}, expected (K, 2) (x, y; extra columns such as z are dropped)"])
    array = np.ascontiguousarray(array[:, :2])
    if len(array) < min_points:
        raise ScenarioFormatError([f"{name}: {len(array)} points, need >= {min_points}"])
    return array


def _optional_floats(value: Optional[ArrayLike]) -> Optional[np.ndarray]:
    return None if value is None else np.array(value, dtype=np.float64)


def _track_type(value: TrackTypeLike) -> TrackType:
    try:
        return TrackType[value.upper()] if isinstance(value, str) else TrackType(int(value))
    except (KeyError, ValueError):
        known = ", ".join(member.name.lower() for member in TrackType)
        raise ScenarioFormatError([f"unknown track type {value!r} (known: {known})"]) from None


@dataclass
class _RoadblockDraft:
    """A roadblock as given; None fields are derived at build()."""

    lane_ids: List[str]
    polygon: Optional[np.ndarray] = None
    is_connector: Optional[bool] = None
    predecessors: Optional[List[str]] = None
    successors: Optional[List[str]] = None


@dataclass
class _TrackDraft:
    track_type: TrackType
    size: np.ndarray
    pose: np.ndarray
    velocity: Optional[np.ndarray]
    valid: Optional[np.ndarray]


class ScenarioBuilder:
    """Collects one log piece by piece; `build()` fills defaults and returns a validated Scenario.

    Coordinates are global (float64 metres, radians); timestamps in microseconds at 10 Hz.
    """

    def __init__(
        self,
        token: str,
        scenario_type: str,
        log_name: str,
        map_name: str,
        *,
        source: str = "converted",
        seed: Optional[int] = None,
        defaults: BuilderDefaults = BuilderDefaults(),
    ) -> None:
        self._metadata = ScenarioMetadata(token, scenario_type, log_name, map_name, seed=seed, source=source)
        self._defaults = defaults
        self._timestamps: Optional[np.ndarray] = None
        self._start_index = 0
        self._ego: Optional[Tuple[np.ndarray, Optional[np.ndarray], Optional[np.ndarray], VehicleParameters]] = None
        self._tracks: Dict[str, _TrackDraft] = {}
        self._lanes: Dict[str, Lane] = {}
        self._lane_block: Dict[str, Optional[str]] = {}
        self._roadblocks: Dict[str, _RoadblockDraft] = {}
        self._areas: Dict[str, List[PolygonArea]] = {layer: [] for layer in AREA_LAYERS}
        self._lights: Dict[str, np.ndarray] = {}
        self._route: Optional[List[str]] = None
        self._mission_goal: Optional[np.ndarray] = None

    # ------------------------------------------------------------------------------------ timing, agents

    def set_timestamps(self, timestamps_us: ArrayLike, start_index: int) -> "ScenarioBuilder":
        """10 Hz timestamps (microseconds, int64) and the index of the first simulated (current) step."""
        stamps = np.asarray(timestamps_us)
        if not np.issubdtype(stamps.dtype, np.integer):
            raise ScenarioFormatError([f"timestamps_us: dtype {stamps.dtype}, expected integers (microseconds)"])
        self._timestamps = stamps.astype(np.int64).reshape(-1)
        self._start_index = int(start_index)
        return self

    def set_ego(
        self,
        pose: ArrayLike,
        velocity: Optional[ArrayLike] = None,
        acceleration: Optional[ArrayLike] = None,
        vehicle: VehicleParameters = VehicleParameters(),
    ) -> "ScenarioBuilder":
        """Ego rear-axle pose (T, 3); velocity/acceleration (T, 2) in the BODY frame (derived when None;
        see kinematics.global_to_body for logs that store them in the global frame)."""
        self._ego = (np.array(pose, dtype=np.float64), _optional_floats(velocity), _optional_floats(acceleration), vehicle)
        return self

    def add_track(
        self,
        track_id: str,
        track_type: TrackTypeLike,
        size: Optional[ArrayLike],
        pose: ArrayLike,
        velocity: Optional[ArrayLike] = None,
        valid: Optional[ArrayLike] = None,
    ) -> "ScenarioBuilder":
        """One road user: box-centre pose (T, 3) and GLOBAL velocity (T, 2) over the whole log.

        valid defaults to the steps whose pose is finite (use NaN for unobserved steps); values at
        invalid steps are replaced by 0. size: (length, width[, height]) or None for the type's default.
        """
        track_id = str(track_id)
        if track_id in self._tracks:
            raise ScenarioFormatError([f"track {track_id!r} was added twice"])
        kind = _track_type(track_type)
        default = self._defaults.track_sizes[kind]
        box = np.array(default if size is None else size, dtype=np.float64).reshape(-1)
        if box.shape not in ((2,), (3,)):
            raise ScenarioFormatError([f"track {track_id!r}: size has {box.size} values, expected (length, width[, height])"])
        if box.shape == (2,):
            box = np.append(box, default[2])
        self._tracks[track_id] = _TrackDraft(
            kind,
            box,
            np.array(pose, dtype=np.float64),
            _optional_floats(velocity),
            None if valid is None else np.asarray(valid, dtype=bool),
        )
        return self

    # ------------------------------------------------------------------------------------------------ map

    def add_lane(
        self,
        lane_id: str,
        *,
        centerline: Optional[ArrayLike] = None,
        left_boundary: Optional[ArrayLike] = None,
        right_boundary: Optional[ArrayLike] = None,
        width: Optional[Union[float, ArrayLike]] = None,
        roadblock_id: Optional[str] = None,
        speed_limit: Optional[float] = None,
        predecessors: Sequence[str] = (),
        successors: Sequence[str] = (),
        left_neighbor: Optional[str] = None,
        right_neighbor: Optional[str] = None,
        is_connector: bool = False,
        traffic_light_controlled: bool = False,
    ) -> "ScenarioBuilder":
        """A lane or (is_connector=True) a lane connector, in driving direction.

        Give both boundaries (the centerline, if absent, is their mean) or a centerline and `width`
        (metres, scalar or per point). roadblock_id None: grouped with its neighbours into a derived
        roadblock at build(). speed_limit in m/s (None = unknown).
        """
        if lane_id in self._lanes:
            raise ScenarioFormatError([f"lane {lane_id!r} was added twice"])
        where = f"lane {lane_id!r}"
        left = None if left_boundary is None else _points(f"{where}.left_boundary", left_boundary, 2)
        right = None if right_boundary is None else _points(f"{where}.right_boundary", right_boundary, 2)
        center = None if centerline is None else _points(f"{where}.centerline", centerline, 2)
        if left is None or right is None:
            if center is None or width is None:
                raise ScenarioFormatError([f"{where}: give left_boundary and right_boundary, or centerline and width"])
            try:
                derived_left, derived_right = boundaries_from_centerline(center, width)
            except ValueError as error:
                raise ScenarioFormatError([f"{where}: {error}"]) from None
            left = derived_left if left is None else left
            right = derived_right if right is None else right
        if center is None:
            center = centerline_from_boundaries(left, right)
        self._lanes[lane_id] = Lane(
            id=lane_id,
            centerline=center,
            left_boundary=left,
            right_boundary=right,
            roadblock_id="",  # resolved at build()
            speed_limit=None if speed_limit is None else float(speed_limit),
            predecessors=list(predecessors),
            successors=list(successors),
            left_neighbor=left_neighbor,
            right_neighbor=right_neighbor,
            is_connector=bool(is_connector),
            traffic_light_controlled=bool(traffic_light_controlled),
        )
        self._lane_block[lane_id] = roadblock_id
        return self

    def add_roadblock(
        self,
        roadblock_id: str,
        lane_ids: Sequence[str],
        *,
        polygon: Optional[ArrayLike] = None,
        is_connector: Optional[bool] = None,
        predecessors: Optional[Sequence[str]] = None,
        successors: Optional[Sequence[str]] = None,
    ) -> "ScenarioBuilder":
        """A roadblock (connector) of the given lanes. None fields are derived at build(): the outline
        from the lanes' boundaries, is_connector from the lanes, links from the lanes' links."""
        if roadblock_id in self._roadblocks:
            raise ScenarioFormatError([f"roadblock {roadblock_id!r} was added twice"])
        outline = None if polygon is None else open_ring(_points(f"roadblock {roadblock_id!r}.polygon", polygon, 3))
        self._roadblocks[roadblock_id] = _RoadblockDraft(
            list(lane_ids),
            outline,
            is_connector,
            None if predecessors is None else list(predecessors),
            None if successors is None else list(successors),
        )
        return self

    def _add_area(self, layer: str, area_id: str, polygon: ArrayLike, lane_ids: Sequence[str]) -> "ScenarioBuilder":
        ring = open_ring(_points(f"{layer} {area_id!r}.polygon", polygon, 3))
        self._areas[layer].append(PolygonArea(area_id, ring, list(lane_ids)))
        return self

    def add_drivable_area(self, area_id: str, polygon: ArrayLike) -> "ScenarioBuilder":
        """A drivable-area polygon (K, 2); a closing vertex that repeats the first is dropped."""
        return self._add_area("drivable_areas", area_id, polygon, ())

    def add_crosswalk(self, area_id: str, polygon: ArrayLike, lane_ids: Sequence[str] = ()) -> "ScenarioBuilder":
        """A crosswalk polygon, optionally linked to the lanes/connectors crossing it."""
        return self._add_area("crosswalks", area_id, polygon, lane_ids)

    def add_stop_line(self, area_id: str, polygon: ArrayLike, lane_ids: Sequence[str] = ()) -> "ScenarioBuilder":
        """A stop-line polygon (nuPlan stores stop lines as thin polygons) and the lanes it governs."""
        return self._add_area("stop_lines", area_id, polygon, lane_ids)

    def add_carpark(self, area_id: str, polygon: ArrayLike) -> "ScenarioBuilder":
        return self._add_area("carparks", area_id, polygon, ())

    def add_pickup_dropoff(self, area_id: str, polygon: ArrayLike) -> "ScenarioBuilder":
        return self._add_area("pickup_dropoffs", area_id, polygon, ())

    def add_intersection(self, area_id: str, polygon: ArrayLike) -> "ScenarioBuilder":
        return self._add_area("intersections", area_id, polygon, ())

    # --------------------------------------------------------------------------------- lights and route

    def set_traffic_light(self, lane_id: str, status: Union[LightStatus, int, ArrayLike]) -> "ScenarioBuilder":
        """Light state of one controlled lane connector: one LightStatus for the whole log or (T,) per step.
        The lane is marked traffic_light_controlled at build()."""
        values = np.asarray(status)
        known = [member.value for member in LightStatus]
        if not np.issubdtype(values.dtype, np.integer) or not np.all(np.isin(values, known)):
            raise ScenarioFormatError([f"traffic light of lane {lane_id!r}: status must hold LightStatus values {known}"])
        self._lights[lane_id] = values.astype(np.int8)
        return self

    def set_route(self, roadblock_ids: Optional[Sequence[str]] = None, mission_goal: Optional[ArrayLike] = None) -> "ScenarioBuilder":
        """Route roadblock ids in driving order and the mission goal (x, y, heading); either may stay None
        to be derived (route from the ego's path over the map, goal = the ego's last pose)."""
        self._route = None if roadblock_ids is None else list(roadblock_ids)
        self._mission_goal = _optional_floats(mission_goal)
        return self

    # ------------------------------------------------------------------------------------------- building

    def build(self, *, require_simulation_length: bool = True) -> Scenario:
        """Fill the defaults, validate and return the Scenario (ScenarioFormatError names what is wrong);
        overlapping ordinary lanes are valid and named in a warning (`scene.overlaps`).

        require_simulation_length=False accepts logs without history or a step to simulate.
        """
        if self._timestamps is None or self._ego is None:
            missing = [name for name, value in (("set_timestamps", self._timestamps), ("set_ego", self._ego)) if value is None]
            raise ScenarioFormatError([f"call {' and '.join(missing)} before build()"])
        times_s = (self._timestamps - self._timestamps[0]) * 1e-6
        ego = self._build_ego(times_s)
        map_data = self._build_map()
        steps = len(self._timestamps)
        scenario = Scenario(
            metadata=self._metadata,
            timestamps_us=self._timestamps.copy(),
            start_index=self._start_index,
            ego=ego,
            tracks=self._build_tracks(times_s),
            map=map_data,
            traffic_lights=self._build_lights(steps),
            route_roadblock_ids=list(self._route) if self._route is not None
            else route_from_poses(ego.pose, map_data.lanes, self._defaults.route_max_distance),
            mission_goal=ego.pose[-1].copy() if self._mission_goal is None else self._mission_goal.copy(),
        )
        validate_scenario(scenario, require_simulation_length=require_simulation_length)
        warn_overlapping_lanes(scenario.map)
        return scenario

    def _build_ego(self, times_s: np.ndarray) -> EgoTrack:
        pose, velocity, acceleration, vehicle = self._ego
        steps = len(times_s)
        for name, value, width in (("pose", pose, 3), ("velocity", velocity, 2), ("acceleration", acceleration, 2)):
            if value is not None and value.shape != (steps, width):
                raise ScenarioFormatError([f"ego {name}: shape {value.shape}, expected ({steps}, {width}) matching the timestamps"])
        if velocity is None:
            velocity = global_to_body(derivative(pose[:, :2], times_s), pose[:, 2])
        if acceleration is None:
            acceleration = global_to_body(derivative(body_to_global(velocity, pose[:, 2]), times_s), pose[:, 2])
        return EgoTrack(pose.copy(), velocity.copy(), acceleration.copy(), vehicle)

    def _build_lights(self, steps: int) -> TrafficLights:
        columns = []
        for lane_id, status in self._lights.items():
            if status.shape not in ((), (steps,)):
                raise ScenarioFormatError([f"traffic light of lane {lane_id!r}: status shape {status.shape}, expected () or ({steps},)"])
            columns.append(np.broadcast_to(status, (steps,)))
        status = np.stack(columns, axis=1) if columns else np.zeros((steps, 0), dtype=np.int8)
        return TrafficLights(lane_ids=list(self._lights), status=status.astype(np.int8))

    def _build_tracks(self, times_s: np.ndarray) -> Tracks:
        steps = len(times_s)
        poses, velocities, valids = [], [], []
        for track_id, draft in self._tracks.items():
            if draft.pose.shape != (steps, 3):
                raise ScenarioFormatError([f"track {track_id!r}: pose shape {draft.pose.shape}, expected ({steps}, 3) matching the timestamps"])
            valid = np.all(np.isfinite(draft.pose), axis=1) if draft.valid is None else draft.valid
            if valid.shape != (steps,):
                raise ScenarioFormatError([f"track {track_id!r}: valid shape {valid.shape}, expected ({steps},)"])
            pose = np.where(valid[:, None], draft.pose, 0.0)
            if draft.velocity is None:
                velocity = masked_derivative(pose[:, :2], times_s, valid)
            elif draft.velocity.shape != (steps, 2):
                raise ScenarioFormatError([f"track {track_id!r}: velocity shape {draft.velocity.shape}, expected ({steps}, 2)"])
            else:
                velocity = np.where(valid[:, None], draft.velocity, 0.0)
            poses.append(pose)
            velocities.append(velocity)
            valids.append(valid)
        drafts = list(self._tracks.values())
        return Tracks(
            track_ids=list(self._tracks),
            types=np.array([draft.track_type for draft in drafts], dtype=np.int8),
            size=np.array([draft.size for draft in drafts], dtype=np.float64).reshape(-1, 3),
            pose=np.array(poses, dtype=np.float64).reshape(-1, steps, 3),
            velocity=np.array(velocities, dtype=np.float64).reshape(-1, steps, 2),
            valid=np.array(valids, dtype=bool).reshape(-1, steps),
        )

    def _assign_roadblocks(self) -> Dict[str, str]:
        """lane id -> roadblock id: explicit roadblocks, lanes' own roadblock_id, then neighbour groups."""
        block_of: Dict[str, str] = {}
        for block_id, draft in self._roadblocks.items():
            for lane_id in draft.lane_ids:
                named = self._lane_block.get(lane_id)
                if named is not None and named != block_id:
                    raise ScenarioFormatError([f"lane {lane_id!r} names roadblock {named!r} but roadblock {block_id!r} lists it"])
                block_of[lane_id] = block_id
        for lane_id, named in self._lane_block.items():
            if named is not None:
                block_of.setdefault(lane_id, named)
        used = set(self._lanes) | set(self._roadblocks) | set(block_of.values())
        used |= {area.id for areas in self._areas.values() for area in areas}
        ungrouped = [lane_id for lane_id in self._lanes if lane_id not in block_of]
        for group in group_side_by_side(ungrouped, self._lanes):
            block_id = f"{self._defaults.derived_roadblock_prefix}{group[0]}"
            suffix = 1
            while block_id in used:
                block_id = f"{self._defaults.derived_roadblock_prefix}{group[0]}_{suffix}"
                suffix += 1
            used.add(block_id)
            block_of.update({lane_id: block_id for lane_id in group})
        return block_of

    def _build_map(self) -> MapData:
        lanes = self._lanes
        block_of = self._assign_roadblocks()
        members: Dict[str, List[str]] = {}
        for lane_id, block_id in block_of.items():
            members.setdefault(block_id, []).append(lane_id)
        for block_id, draft in self._roadblocks.items():
            members[block_id] = list(draft.lane_ids)  # the caller's order, unknown ids kept for validation to name
        blocks = []
        for block_id, lane_ids in members.items():
            draft = self._roadblocks.get(block_id, _RoadblockDraft(lane_ids))
            polygon, is_connector = draft.polygon, draft.is_connector
            known = [lane_id for lane_id in lane_ids if lane_id in lanes]
            if polygon is None:
                ordered = order_left_to_right(known, lanes) if known else None
                if ordered is None:
                    raise ScenarioFormatError([
                        f"roadblock {block_id!r}: cannot order its lanes {lane_ids} left to right from their neighbour links; pass polygon="
                    ])
                polygon = roadblock_outline(ordered, lanes)
            if is_connector is None:
                flags = {lanes[lane_id].is_connector for lane_id in known}
                if len(flags) > 1:
                    raise ScenarioFormatError([f"roadblock {block_id!r}: mixes lanes and lane connectors; pass is_connector="])
                is_connector = flags.pop() if flags else False
            blocks.append(RoadBlock(
                id=block_id,
                polygon=polygon,
                lane_ids=list(lane_ids),
                is_connector=bool(is_connector),
                predecessors=roadblock_links(known, lanes, block_of, "predecessors") if draft.predecessors is None else draft.predecessors,
                successors=roadblock_links(known, lanes, block_of, "successors") if draft.successors is None else draft.successors,
            ))
        final_lanes = [
            dataclasses.replace(
                lane,
                roadblock_id=block_of[lane.id],
                traffic_light_controlled=lane.traffic_light_controlled or lane.id in self._lights,
            )
            for lane in lanes.values()
        ]
        return MapData(
            name=self._metadata.map_name,
            lanes=final_lanes,
            roadblocks=blocks,
            **{layer: list(areas) for layer, areas in self._areas.items()},
        )
