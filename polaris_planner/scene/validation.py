"""Validation of in-memory scenarios: one function that files, the writer and the generator all call.

Checks run in two stages: first types, shapes and dtypes (later checks index arrays by those shapes),
then content (timing, lengths, finiteness, enum ranges, id references). Every problem found in a stage
is reported at once, each naming the field and element that is wrong.
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from polaris_planner.scene.errors import ScenarioFormatError
from polaris_planner.scene.schema import (
    FORMAT_VERSION,
    MIN_SIMULATED_STEPS,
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
from polaris_planner.time_sampling import DT, HISTORY_STEPS, STEP_US

# The polygon layers of MapData, in file order; shared with the reader and writer.
AREA_LAYERS: Tuple[str, ...] = (
    "drivable_areas",
    "crosswalks",
    "stop_lines",
    "carparks",
    "pickup_dropoffs",
    "intersections",
)

_MIN_POLYLINE_POINTS = 2
_MIN_POLYGON_POINTS = 3


@dataclass(frozen=True)
class ValidationLimits:
    """What a log must satisfy. Defaults: nuPlan's 10 Hz, 2 s of history, at least one simulated step
    (the simulation then runs min(scenario_duration, what the log holds))."""

    history_steps: int = HISTORY_STEPS
    simulated_steps: int = MIN_SIMULATED_STEPS
    step_us: int = STEP_US
    # Recorded 10 Hz logs jitter by a few milliseconds (nuPlan's lidar sweeps); 20 Hz or 5 Hz must fail.
    step_tolerance_us: int = 20_000

    @property
    def min_steps_from_start(self) -> int:
        """Steps from start_index on: the start itself plus the simulated steps."""
        return self.simulated_steps + 1


DEFAULT_LIMITS = ValidationLimits()


def is_simulatable(num_steps: int, start_index: int, limits: ValidationLimits = DEFAULT_LIMITS) -> bool:
    """Whether a log has the planner's history and at least one step to simulate."""
    return start_index >= limits.history_steps and num_steps - start_index >= limits.min_steps_from_start


class _Problems:
    """Collects problem descriptions; the array checks return whether the value is usable further."""

    def __init__(self) -> None:
        self.items: List[str] = []

    def add(self, message: str) -> None:
        self.items.append(message)

    def array(self, name: str, value: object, shape: Sequence[Optional[int]], kind: str) -> bool:
        """kind: 'f64' float64, 'i64' int64, 'int' any integer dtype, 'bool'. None in shape = any size."""
        if not isinstance(value, np.ndarray):
            self.add(f"{name}: expected a numpy array, got {type(value).__name__}")
            return False
        ok = True
        if value.ndim != len(shape) or any(want is not None and got != want for got, want in zip(value.shape, shape)):
            wanted = "(" + ", ".join("*" if want is None else str(want) for want in shape) + ")"
            self.add(f"{name}: shape {value.shape}, expected {wanted}")
            ok = False
        dtype_ok = {
            "f64": value.dtype == np.float64,
            "i64": value.dtype == np.int64,
            "int": np.issubdtype(value.dtype, np.integer),
            "bool": value.dtype == np.bool_,
        }[kind]
        if not dtype_ok:
            wanted = {"f64": "float64", "i64": "int64", "int": "an integer dtype", "bool": "bool"}[kind]
            hint = " (global coordinates need float64: float32 keeps only centimetres at 1e5 m)" if kind == "f64" else ""
            self.add(f"{name}: dtype {value.dtype}, expected {wanted}{hint}")
            ok = False
        return ok

    def text(self, name: str, value: object, allow_empty: bool = False) -> None:
        if not isinstance(value, str):
            self.add(f"{name}: expected a string, got {type(value).__name__}")
        elif not value and not allow_empty:
            self.add(f"{name}: must not be empty")

    def text_list(self, name: str, value: object) -> None:
        if not isinstance(value, list):
            self.add(f"{name}: expected a list of strings, got {type(value).__name__}")
        elif not all(isinstance(item, str) for item in value):
            self.add(f"{name}: expected a list of strings, found {sorted({type(i).__name__ for i in value})}")

    def optional_text(self, name: str, value: object) -> None:
        if value is not None and not isinstance(value, str):
            self.add(f"{name}: expected a string or None, got {type(value).__name__}")

    def flag(self, name: str, value: object) -> None:
        if not isinstance(value, (bool, np.bool_)):
            self.add(f"{name}: expected a bool, got {type(value).__name__}")

    def raise_if_any(self, source: Optional[str]) -> None:
        if self.items:
            raise ScenarioFormatError(self.items, source)


def _is_integer(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _polyline_fields(lane: Lane) -> Tuple[Tuple[str, np.ndarray], ...]:
    return (("centerline", lane.centerline), ("left_boundary", lane.left_boundary), ("right_boundary", lane.right_boundary))


def _check_structure(scenario: Scenario, problems: _Problems) -> None:
    """Types, shapes and dtypes of every field."""
    if scenario.format_version != FORMAT_VERSION:
        problems.add(f"format_version {scenario.format_version!r} is not supported (this code reads version {FORMAT_VERSION})")
    parts = (
        ("metadata", scenario.metadata, ScenarioMetadata),
        ("ego", scenario.ego, EgoTrack),
        ("tracks", scenario.tracks, Tracks),
        ("traffic_lights", scenario.traffic_lights, TrafficLights),
    )
    wrong = [f"{name}: expected {kind.__name__}, got {type(part).__name__}" for name, part, kind in parts if not isinstance(part, kind)]
    if wrong:
        for message in wrong:
            problems.add(message)
        return
    meta = scenario.metadata
    for key in ("token", "scenario_type", "log_name", "map_name", "source"):
        problems.text(f"metadata.{key}", getattr(meta, key))
    if meta.seed is not None and not _is_integer(meta.seed):
        problems.add(f"metadata.seed: expected an integer or None, got {type(meta.seed).__name__}")

    steps = None
    if problems.array("timestamps_us", scenario.timestamps_us, (None,), "i64"):
        steps = scenario.timestamps_us.shape[0]
    if not _is_integer(scenario.start_index):
        problems.add(f"start_index: expected an integer, got {type(scenario.start_index).__name__}")

    ego = scenario.ego
    problems.array("ego.pose", ego.pose, (steps, 3), "f64")
    problems.array("ego.velocity", ego.velocity, (steps, 2), "f64")
    problems.array("ego.acceleration", ego.acceleration, (steps, 2), "f64")
    if not isinstance(ego.vehicle, VehicleParameters):
        problems.add(f"ego.vehicle: expected VehicleParameters, got {type(ego.vehicle).__name__}")

    tracks = scenario.tracks
    problems.text_list("tracks.track_ids", tracks.track_ids)
    count = len(tracks.track_ids) if isinstance(tracks.track_ids, list) else None
    problems.array("tracks.types", tracks.types, (count,), "int")
    problems.array("tracks.size", tracks.size, (count, 3), "f64")
    problems.array("tracks.pose", tracks.pose, (count, steps, 3), "f64")
    problems.array("tracks.velocity", tracks.velocity, (count, steps, 2), "f64")
    problems.array("tracks.valid", tracks.valid, (count, steps), "bool")

    _check_map_structure(scenario.map, problems)

    lights = scenario.traffic_lights
    problems.text_list("traffic_lights.lane_ids", lights.lane_ids)
    lit = len(lights.lane_ids) if isinstance(lights.lane_ids, list) else None
    problems.array("traffic_lights.status", lights.status, (steps, lit), "int")
    problems.text_list("route_roadblock_ids", scenario.route_roadblock_ids)
    problems.array("mission_goal", scenario.mission_goal, (3,), "f64")


def _check_map_structure(map_data: MapData, problems: _Problems) -> None:
    if not isinstance(map_data, MapData):
        problems.add(f"map: expected MapData, got {type(map_data).__name__}")
        return
    problems.text("map.name", map_data.name)
    for index, lane in enumerate(map_data.lanes):
        where = f"lane {lane.id!r}" if isinstance(lane, Lane) else f"map.lanes[{index}]"
        if not isinstance(lane, Lane):
            problems.add(f"{where}: expected Lane, got {type(lane).__name__}")
            continue
        problems.text(f"{where}.id", lane.id)
        for name, line in _polyline_fields(lane):
            if problems.array(f"{where}.{name}", line, (None, 2), "f64") and len(line) < _MIN_POLYLINE_POINTS:
                problems.add(f"{where}.{name}: {len(line)} points, need >= {_MIN_POLYLINE_POINTS}")
        problems.text(f"{where}.roadblock_id", lane.roadblock_id)
        if lane.speed_limit is not None and not _is_real(lane.speed_limit):
            problems.add(f"{where}.speed_limit: expected a number (m/s) or None, got {type(lane.speed_limit).__name__}")
        problems.text_list(f"{where}.predecessors", lane.predecessors)
        problems.text_list(f"{where}.successors", lane.successors)
        problems.optional_text(f"{where}.left_neighbor", lane.left_neighbor)
        problems.optional_text(f"{where}.right_neighbor", lane.right_neighbor)
        problems.flag(f"{where}.is_connector", lane.is_connector)
        problems.flag(f"{where}.traffic_light_controlled", lane.traffic_light_controlled)
    for index, block in enumerate(map_data.roadblocks):
        where = f"roadblock {block.id!r}" if isinstance(block, RoadBlock) else f"map.roadblocks[{index}]"
        if not isinstance(block, RoadBlock):
            problems.add(f"{where}: expected RoadBlock, got {type(block).__name__}")
            continue
        problems.text(f"{where}.id", block.id)
        _check_polygon_structure(f"{where}.polygon", block.polygon, problems)
        problems.text_list(f"{where}.lane_ids", block.lane_ids)
        problems.flag(f"{where}.is_connector", block.is_connector)
        problems.text_list(f"{where}.predecessors", block.predecessors)
        problems.text_list(f"{where}.successors", block.successors)
    for layer in AREA_LAYERS:
        for index, area in enumerate(getattr(map_data, layer)):
            where = f"{layer} {area.id!r}" if isinstance(area, PolygonArea) else f"map.{layer}[{index}]"
            if not isinstance(area, PolygonArea):
                problems.add(f"{where}: expected PolygonArea, got {type(area).__name__}")
                continue
            problems.text(f"{where}.id", area.id)
            _check_polygon_structure(f"{where}.polygon", area.polygon, problems)
            problems.text_list(f"{where}.lane_ids", area.lane_ids)


def _check_polygon_structure(name: str, polygon: object, problems: _Problems) -> None:
    if problems.array(name, polygon, (None, 2), "f64") and len(polygon) < _MIN_POLYGON_POINTS:
        problems.add(f"{name}: {len(polygon)} points, need >= {_MIN_POLYGON_POINTS}")


def _check_timing(scenario: Scenario, require_simulation_length: bool, limits: ValidationLimits, problems: _Problems) -> None:
    stamps = scenario.timestamps_us
    steps = len(stamps)
    if steps < 2:
        problems.add(f"timestamps_us: {steps} steps, need >= 2")
        return
    deltas = np.diff(stamps)
    bad = np.flatnonzero(np.abs(deltas - limits.step_us) > limits.step_tolerance_us)
    if bad.size:
        first = int(bad[0])
        kind = "not increasing" if deltas[first] <= 0 else "not 10 Hz"
        problems.add(
            f"timestamps_us: {kind}: step {first} -> {first + 1} is {int(deltas[first])} us, expected "
            f"{limits.step_us} +- {limits.step_tolerance_us} us ({bad.size} bad steps)"
        )
    start = int(scenario.start_index)
    if not 0 <= start < steps:
        problems.add(f"start_index {start} is outside the log's {steps} steps")
        return
    if not require_simulation_length:
        return
    if start < limits.history_steps:
        problems.add(
            f"log too short: start_index {start} leaves {start} history steps, need >= {limits.history_steps} "
            f"({limits.history_steps * DT:.1f} s of planner history)"
        )
    after = steps - start
    if after < limits.min_steps_from_start:
        problems.add(
            f"log too short: {after} steps from start_index {start} on, need >= {limits.min_steps_from_start} "
            f"(at least {limits.simulated_steps} simulated step after the start); "
            "pass require_simulation_length=False to store a log that cannot be simulated"
        )


def _check_finite(name: str, values: np.ndarray, problems: _Problems) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        problems.add(f"{name}: {int(bad.sum())} non-finite values (first at index {first})")


def _check_values(scenario: Scenario, problems: _Problems) -> None:
    """Finiteness, enum ranges and physical ranges of every numeric field."""
    ego, tracks = scenario.ego, scenario.tracks
    for name, values in (
        ("ego.pose", ego.pose),
        ("ego.velocity", ego.velocity),
        ("ego.acceleration", ego.acceleration),
        ("tracks.size", tracks.size),
        ("tracks.pose", tracks.pose),
        ("tracks.velocity", tracks.velocity),
        ("mission_goal", scenario.mission_goal),
    ):
        _check_finite(name, values, problems)
    for field in dataclasses.fields(ego.vehicle):
        value = getattr(ego.vehicle, field.name)
        if not (_is_real(value) and np.isfinite(value) and value > 0):
            problems.add(f"ego.vehicle.{field.name}: {value!r}, expected a positive finite number")
    known_types = np.array([member.value for member in TrackType])
    unknown = ~np.isin(tracks.types, known_types)
    if unknown.any():
        first = int(np.flatnonzero(unknown)[0])
        problems.add(f"tracks.types: track {tracks.track_ids[first]!r} has unknown type {int(tracks.types[first])} (known: {known_types.tolist()})")
    small = np.flatnonzero(np.any(tracks.size <= 0, axis=1))
    if small.size:
        problems.add(f"tracks.size: track {tracks.track_ids[int(small[0])]!r} has a non-positive box size {tracks.size[small[0]].tolist()}")
    known_states = np.array([member.value for member in LightStatus])
    unknown = ~np.isin(scenario.traffic_lights.status, known_states)
    if unknown.any():
        step, column = (int(i) for i in np.argwhere(unknown)[0])
        problems.add(
            f"traffic_lights.status: lane {scenario.traffic_lights.lane_ids[column]!r} at step {step} has unknown "
            f"status {int(scenario.traffic_lights.status[step, column])} (known: {known_states.tolist()})"
        )
    _check_map_values(scenario.map, problems)


def _check_map_values(map_data: MapData, problems: _Problems) -> None:
    for lane in map_data.lanes:
        for name, line in _polyline_fields(lane):
            _check_finite(f"lane {lane.id!r}.{name}", line, problems)
        if lane.speed_limit is not None and not (np.isfinite(lane.speed_limit) and lane.speed_limit > 0):
            problems.add(f"lane {lane.id!r}.speed_limit: {lane.speed_limit!r}, expected a positive finite m/s value or None")
    polygons = [(f"roadblock {block.id!r}", block.polygon) for block in map_data.roadblocks]
    polygons += [(f"{layer} {area.id!r}", area.polygon) for layer in AREA_LAYERS for area in getattr(map_data, layer)]
    for where, polygon in polygons:
        _check_finite(f"{where}.polygon", polygon, problems)
        if np.array_equal(polygon[0], polygon[-1]):
            problems.add(f"{where}.polygon: ring is closed (last point repeats the first); store rings open")


def _map_ids(map_data: MapData, problems: _Problems) -> Dict[str, str]:
    """id -> layer name, reporting ids used twice (ids are unique across all layers)."""
    layers: Dict[str, str] = {}
    groups = [("lane", map_data.lanes), ("roadblock", map_data.roadblocks)]
    groups += [(layer, getattr(map_data, layer)) for layer in AREA_LAYERS]
    for layer, elements in groups:
        for element in elements:
            if element.id in layers:
                problems.add(f"map id {element.id!r} is used twice ({layers[element.id]} and {layer}); ids must be unique across layers")
            else:
                layers[element.id] = layer
    return layers


def _check_references(scenario: Scenario, require_simulation_length: bool, problems: _Problems) -> None:
    """Every id that one element names must exist, in the right layer, consistently both ways."""
    map_data = scenario.map
    if scenario.metadata.map_name != map_data.name:
        problems.add(f"map.name {map_data.name!r} differs from metadata.map_name {scenario.metadata.map_name!r}")
    seen = set()
    for track_id in scenario.tracks.track_ids:
        if track_id in seen:
            problems.add(f"tracks.track_ids: track id {track_id!r} is used twice")
        seen.add(track_id)
    _map_ids(map_data, problems)
    lanes = map_data.lane_by_id()
    blocks = map_data.roadblock_by_id()
    for lane in map_data.lanes:
        where = f"lane {lane.id!r}"
        block = blocks.get(lane.roadblock_id)
        if block is None:
            problems.add(f"{where}: roadblock_id {lane.roadblock_id!r} is not a roadblock")
        else:
            if lane.id not in block.lane_ids:
                problems.add(f"{where}: has roadblock_id {block.id!r} but is not in that roadblock's lane_ids")
            if bool(block.is_connector) != bool(lane.is_connector):
                problems.add(f"{where}: is_connector={bool(lane.is_connector)} but its roadblock {block.id!r} has is_connector={bool(block.is_connector)}")
        for relation in ("predecessors", "successors"):
            for other in getattr(lane, relation):
                if other not in lanes:
                    problems.add(f"{where}: {relation[:-1]} {other!r} is not a lane")
        for relation in ("left_neighbor", "right_neighbor"):
            other = getattr(lane, relation)
            if other is not None and other not in lanes:
                problems.add(f"{where}: {relation} {other!r} is not a lane")
        if lane.traffic_light_controlled and not lane.is_connector:
            connectors = [other for other in lane.successors if other in lanes and lanes[other].is_connector]
            problems.add(
                f"{where}: traffic_light_controlled (or given a light) but an ordinary lane; lights belong on the "
                "lane connectors they release, as in nuPlan, where the devkit's IDM and metrics look them up: "
                f"set the light on its successor connectors {connectors} instead"
            )
    for block in map_data.roadblocks:
        where = f"roadblock {block.id!r}"
        if not block.lane_ids:
            problems.add(f"{where}: has no lanes")
        for lane_id in block.lane_ids:
            lane = lanes.get(lane_id)
            if lane is None:
                problems.add(f"{where}: lane {lane_id!r} is not a lane")
            elif lane.roadblock_id != block.id:
                problems.add(f"{where}: lists lane {lane_id!r} whose roadblock_id is {lane.roadblock_id!r}")
        for relation in ("predecessors", "successors"):
            for other in getattr(block, relation):
                if other not in blocks:
                    problems.add(f"{where}: {relation[:-1]} {other!r} is not a roadblock")
    for layer in AREA_LAYERS:
        for area in getattr(map_data, layer):
            for lane_id in area.lane_ids:
                if lane_id not in lanes:
                    problems.add(f"{layer} {area.id!r}: lane {lane_id!r} is not a lane")
    lit = set()
    for lane_id in scenario.traffic_lights.lane_ids:
        if lane_id in lit:
            problems.add(f"traffic_lights.lane_ids: lane {lane_id!r} is listed twice")
        lit.add(lane_id)
        lane = lanes.get(lane_id)
        if lane is None:
            problems.add(f"traffic_lights.lane_ids: {lane_id!r} is not a lane")
        elif not lane.traffic_light_controlled:
            problems.add(f"traffic_lights.lane_ids: lane {lane_id!r} has a light but traffic_light_controlled=False")
    if require_simulation_length and not scenario.route_roadblock_ids:
        problems.add("route_roadblock_ids: empty; a simulated scenario needs the expert's route")
    for block_id in scenario.route_roadblock_ids:
        if block_id not in blocks:
            problems.add(f"route_roadblock_ids: roadblock {block_id!r} is unknown")


def validate_scenario(
    scenario: Scenario,
    *,
    require_simulation_length: bool = True,
    limits: ValidationLimits = DEFAULT_LIMITS,
    source: Optional[str] = None,
) -> None:
    """Raise ScenarioFormatError listing everything wrong with `scenario`; return None when it is valid.

    require_simulation_length=False accepts short logs (forecasting data, >= 2 steps, empty route) that
    can be stored and read but not simulated. `source` (a path) prefixes the error message.
    """
    if not isinstance(scenario, Scenario):
        raise ScenarioFormatError([f"expected a Scenario, got {type(scenario).__name__}"], source)
    problems = _Problems()
    _check_structure(scenario, problems)
    problems.raise_if_any(source)
    _check_timing(scenario, require_simulation_length, limits, problems)
    _check_values(scenario, problems)
    _check_references(scenario, require_simulation_length, problems)
    problems.raise_if_any(source)

