"""The on-disk scenario file: a zip archive of .npy arrays plus two JSON members (see docs/scenario_format.md).

Why this layout: `np.load(path)` opens it directly (arrays by name, the JSON members as bytes), any zip
tool lists it, there is no pickle, float64 keeps global coordinates exact, and the small `header.json`
can be read on its own so that indexing thousands of files never touches the arrays.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, IO, List, Mapping, Optional, Tuple, Union

import numpy as np

from polaris_planner.scene.errors import ScenarioFormatError
from polaris_planner.scene.polylines import pack_polylines, unpack_polylines
from polaris_planner.scene.schema import (
    FORMAT_VERSION,
    EgoTrack,
    Lane,
    MapData,
    PolygonArea,
    RoadBlock,
    Scenario,
    ScenarioMetadata,
    Tracks,
    TrafficLights,
    VehicleParameters,
)
from polaris_planner.scene.validation import AREA_LAYERS, DEFAULT_LIMITS, ValidationLimits, validate_scenario

PathLike = Union[str, os.PathLike]

FORMAT_NAME = "polaris-scenario"
SCENARIO_SUFFIX = ".polaris.npz"
HEADER_MEMBER = "header.json"
META_MEMBER = "meta.json"

# File prefix of each MapData polygon layer's arrays (singular, as the docs name them).
AREA_PREFIX: Dict[str, str] = {
    "drivable_areas": "drivable_area",
    "crosswalks": "crosswalk",
    "stop_lines": "stop_line",
    "carparks": "carpark",
    "pickup_dropoffs": "pickup_dropoff",
    "intersections": "intersection",
}
LANE_POLYLINES: Tuple[str, ...] = ("centerline", "left_boundary", "right_boundary")

# A fixed member date keeps files byte-identical for identical scenarios (generator determinism tests).
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_MEMBER_PERMISSIONS = 0o644 << 16
_FILE_PERMISSIONS = 0o644


@dataclass(frozen=True)
class WriteOptions:
    """How files are written. Level 1 deflate: float64 data barely compresses further at higher levels
    but costs several times the time; fsync makes the atomic rename survive a power cut too."""

    compresslevel: int = 1
    fsync: bool = True


def _array_specs(counts: Mapping[str, int]) -> Dict[str, Tuple[np.dtype, Tuple[Optional[int], ...]]]:
    """Every array member: name -> (dtype, shape); None = free length (concatenated points)."""
    steps, tracks, lights = counts["steps"], counts["tracks"], counts["traffic_lights"]
    specs: Dict[str, Tuple[np.dtype, Tuple[Optional[int], ...]]] = {
        "timestamps_us": (np.dtype(np.int64), (steps,)),
        "ego_pose": (np.dtype(np.float64), (steps, 3)),
        "ego_velocity": (np.dtype(np.float64), (steps, 2)),
        "ego_acceleration": (np.dtype(np.float64), (steps, 2)),
        "track_type": (np.dtype(np.int8), (tracks,)),
        "track_size": (np.dtype(np.float64), (tracks, 3)),
        "track_pose": (np.dtype(np.float64), (tracks, steps, 3)),
        "track_velocity": (np.dtype(np.float64), (tracks, steps, 2)),
        "track_valid": (np.dtype(np.bool_), (tracks, steps)),
        "traffic_light_status": (np.dtype(np.int8), (steps, lights)),
        "mission_goal": (np.dtype(np.float64), (3,)),
    }
    polylines = [(f"lane_{name}", counts["lanes"]) for name in LANE_POLYLINES]
    polylines.append(("roadblock_polygon", counts["roadblocks"]))
    polylines += [(f"{AREA_PREFIX[layer]}_polygon", counts[layer]) for layer in AREA_LAYERS]
    for prefix, count in polylines:
        specs[f"{prefix}_points"] = (np.dtype(np.float64), (None, 2))
        specs[f"{prefix}_offsets"] = (np.dtype(np.int64), (count + 1,))
    return specs


def _counts(scenario: Scenario) -> Dict[str, int]:
    counts = {
        "steps": scenario.num_steps,
        "tracks": scenario.tracks.count,
        "lanes": len(scenario.map.lanes),
        "roadblocks": len(scenario.map.roadblocks),
        "traffic_lights": len(scenario.traffic_lights.lane_ids),
    }
    counts.update({layer: len(getattr(scenario.map, layer)) for layer in AREA_LAYERS})
    return counts


# ---------------------------------------------------------------------------------------------- writing


def _header(scenario: Scenario) -> Dict[str, Any]:
    """Plain Python values only: numpy scalars (an np.int64 seed) are not JSON serialisable."""
    seed = scenario.metadata.seed
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "metadata": {**dataclasses.asdict(scenario.metadata), "seed": None if seed is None else int(seed)},
        "start_index": int(scenario.start_index),
        "start_timestamp_us": int(scenario.timestamps_us[0]),
        "counts": _counts(scenario),
        "vehicle": {key: float(value) for key, value in dataclasses.asdict(scenario.ego.vehicle).items()},
    }


def _meta(scenario: Scenario) -> Dict[str, Any]:
    map_data = scenario.map
    lanes = [
        {
            "id": lane.id,
            "roadblock_id": lane.roadblock_id,
            "speed_limit_mps": None if lane.speed_limit is None else float(lane.speed_limit),
            "predecessors": list(lane.predecessors),
            "successors": list(lane.successors),
            "left_neighbor": lane.left_neighbor,
            "right_neighbor": lane.right_neighbor,
            "is_connector": bool(lane.is_connector),
            "traffic_light_controlled": bool(lane.traffic_light_controlled),
        }
        for lane in map_data.lanes
    ]
    blocks = [
        {
            "id": block.id,
            "lane_ids": list(block.lane_ids),
            "is_connector": bool(block.is_connector),
            "predecessors": list(block.predecessors),
            "successors": list(block.successors),
        }
        for block in map_data.roadblocks
    ]
    meta: Dict[str, Any] = {"track_ids": list(scenario.tracks.track_ids), "lanes": lanes, "roadblocks": blocks}
    for layer in AREA_LAYERS:
        meta[layer] = [{"id": area.id, "lane_ids": list(area.lane_ids)} for area in getattr(map_data, layer)]
    meta["traffic_light_lane_ids"] = list(scenario.traffic_lights.lane_ids)
    meta["route_roadblock_ids"] = list(scenario.route_roadblock_ids)
    return meta


def _arrays(scenario: Scenario) -> Dict[str, np.ndarray]:
    ego, tracks, map_data = scenario.ego, scenario.tracks, scenario.map
    arrays = {
        "timestamps_us": scenario.timestamps_us,
        "ego_pose": ego.pose,
        "ego_velocity": ego.velocity,
        "ego_acceleration": ego.acceleration,
        "track_type": tracks.types.astype(np.int8),
        "track_size": tracks.size,
        "track_pose": tracks.pose,
        "track_velocity": tracks.velocity,
        "track_valid": tracks.valid,
        "traffic_light_status": scenario.traffic_lights.status.astype(np.int8),
        "mission_goal": scenario.mission_goal,
    }
    groups: List[Tuple[str, List[np.ndarray]]] = [
        (f"lane_{name}", [getattr(lane, name) for lane in map_data.lanes]) for name in LANE_POLYLINES
    ]
    groups.append(("roadblock_polygon", [block.polygon for block in map_data.roadblocks]))
    groups += [(f"{AREA_PREFIX[layer]}_polygon", [area.polygon for area in getattr(map_data, layer)]) for layer in AREA_LAYERS]
    for prefix, polylines in groups:
        arrays[f"{prefix}_points"], arrays[f"{prefix}_offsets"] = pack_polylines(polylines)
    return arrays


def _member_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.external_attr = _MEMBER_PERMISSIONS
    return info


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


def _write_archive(handle: IO[bytes], scenario: Scenario, options: WriteOptions) -> None:
    members = [
        (HEADER_MEMBER, json.dumps(_header(scenario), ensure_ascii=False, allow_nan=False).encode("utf-8")),
        (META_MEMBER, json.dumps(_meta(scenario), ensure_ascii=False, allow_nan=False).encode("utf-8")),
    ]
    members += [(f"{name}.npy", _npy_bytes(array)) for name, array in _arrays(scenario).items()]
    with zipfile.ZipFile(handle, "w") as archive:
        for name, content in members:
            archive.writestr(_member_info(name), content, compress_type=zipfile.ZIP_DEFLATED, compresslevel=options.compresslevel)


def save_scenario(
    scenario: Scenario,
    path: PathLike,
    *,
    require_simulation_length: bool = True,
    options: WriteOptions = WriteOptions(),
) -> Path:
    """Validate `scenario` and write it to `path` (must end in .polaris.npz) atomically.

    The archive is written to a temporary file in the same folder and renamed over `path`, so readers
    and crashes never see a half-written file. Returns the path written.
    """
    path = Path(path)
    if not path.name.endswith(SCENARIO_SUFFIX):
        raise ValueError(f"scenario file name {path.name!r} must end in {SCENARIO_SUFFIX!r}")
    validate_scenario(scenario, require_simulation_length=require_simulation_length)
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            _write_archive(handle, scenario, options)
            handle.flush()
            if options.fsync:
                os.fsync(handle.fileno())
        os.chmod(temporary, _FILE_PERMISSIONS)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


# ---------------------------------------------------------------------------------------------- reading

# What a damaged archive raises from zipfile/zlib/numpy; all of them become ScenarioFormatError.
_DAMAGE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError)


def _open_archive(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise FileNotFoundError(f"no scenario file at {path}")
    try:
        return zipfile.ZipFile(path)
    except _DAMAGE_ERRORS as error:
        raise ScenarioFormatError([f"not a readable zip archive (truncated or corrupt file?): {error}"], str(path)) from error


def _read_member(archive: zipfile.ZipFile, name: str, source: str) -> bytes:
    try:
        return archive.read(name)
    except KeyError:
        raise ScenarioFormatError([f"missing member {name!r}"], source) from None
    except _DAMAGE_ERRORS as error:
        raise ScenarioFormatError([f"member {name!r} is corrupt: {error}"], source) from error


def _read_json(archive: zipfile.ZipFile, name: str, source: str) -> Dict[str, Any]:
    raw = _read_member(archive, name, source)
    try:
        content = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ScenarioFormatError([f"{name} is not valid UTF-8 JSON: {error}"], source) from error
    if not isinstance(content, dict):
        raise ScenarioFormatError([f"{name}: expected a JSON object, got {type(content).__name__}"], source)
    return content


def _require(record: Mapping[str, Any], key: str, where: str, source: str, kind: type = object) -> Any:
    """record[key], or ScenarioFormatError naming the missing key or wrong JSON type."""
    if not isinstance(record, dict):
        raise ScenarioFormatError([f"{where}: expected a JSON object, got {type(record).__name__}"], source)
    if key not in record:
        raise ScenarioFormatError([f"{where}: missing key {key!r}"], source)
    value = record[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ScenarioFormatError([f"{where}.{key}: expected {kind.__name__}, got {type(value).__name__}"], source)
    return value


def read_header(path: PathLike) -> Dict[str, Any]:
    """The small header.json of a scenario file (format, metadata, counts), checked for format and version."""
    path = Path(path)
    with _open_archive(path) as archive:
        return _checked_header(_read_json(archive, HEADER_MEMBER, str(path)), str(path))


def _checked_header(header: Dict[str, Any], source: str) -> Dict[str, Any]:
    name = header.get("format")
    if name != FORMAT_NAME:
        raise ScenarioFormatError([f"{HEADER_MEMBER}: format is {name!r}, expected {FORMAT_NAME!r}"], source)
    version = _require(header, "format_version", HEADER_MEMBER, source, int)
    if version != FORMAT_VERSION:
        raise ScenarioFormatError([f"unknown format_version {version} (this reader supports {FORMAT_VERSION})"], source)
    metadata = _require(header, "metadata", HEADER_MEMBER, source, dict)
    for field in dataclasses.fields(ScenarioMetadata):
        if field.name not in metadata:
            raise ScenarioFormatError([f"{HEADER_MEMBER}.metadata: missing key {field.name!r}"], source)
    _require(header, "start_index", HEADER_MEMBER, source, int)
    _require(header, "start_timestamp_us", HEADER_MEMBER, source, int)
    counts = _require(header, "counts", HEADER_MEMBER, source, dict)
    for key in ("steps", "tracks", "lanes", "roadblocks", "traffic_lights", *AREA_LAYERS):
        value = _require(counts, key, f"{HEADER_MEMBER}.counts", source, int)
        if value < 0:
            raise ScenarioFormatError([f"{HEADER_MEMBER}.counts.{key}: negative ({value})"], source)
    return header


def _read_arrays(archive: zipfile.ZipFile, counts: Mapping[str, int], source: str) -> Dict[str, np.ndarray]:
    arrays: Dict[str, np.ndarray] = {}
    problems: List[str] = []
    for name, (dtype, shape) in _array_specs(counts).items():
        member = f"{name}.npy"
        try:
            with archive.open(member) as handle:
                array = np.lib.format.read_array(handle, allow_pickle=False)
                handle.read()  # reach the end of the member so that zipfile verifies its CRC
        except KeyError:
            problems.append(f"missing array {member!r}")
            continue
        except _DAMAGE_ERRORS as error:
            problems.append(f"array {member!r} is corrupt: {error}")
            continue
        if array.dtype != dtype:
            problems.append(f"array {name!r}: dtype {array.dtype}, expected {dtype}")
        elif array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
            wanted = "(" + ", ".join("*" if want is None else str(want) for want in shape) + ")"
            problems.append(f"array {name!r}: shape {array.shape}, expected {wanted} from {HEADER_MEMBER} counts")
        else:
            arrays[name] = array
    if problems:
        raise ScenarioFormatError(problems, source)
    for name in [key for key in arrays if key.endswith("_offsets")]:
        offsets, points = arrays[name], arrays[name[: -len("offsets")] + "points"]
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != len(points):
            problems.append(f"array {name!r}: offsets must start at 0, never decrease and end at {len(points)} (the point count)")
    if problems:
        raise ScenarioFormatError(problems, source)
    return arrays


def _records(meta: Mapping[str, Any], key: str, count: int, source: str) -> List[Any]:
    records = _require(meta, key, META_MEMBER, source, list)
    if len(records) != count:
        raise ScenarioFormatError([f"{META_MEMBER}.{key}: {len(records)} entries, {HEADER_MEMBER} counts say {count}"], source)
    return records


def _lanes(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], count: int, source: str) -> List[Lane]:
    lines = {name: unpack_polylines(arrays[f"lane_{name}_points"], arrays[f"lane_{name}_offsets"]) for name in LANE_POLYLINES}
    lanes = []
    for index, record in enumerate(_records(meta, "lanes", count, source)):
        where = f"{META_MEMBER}.lanes[{index}]"
        get = {key: _require(record, key, where, source) for key in (
            "id", "roadblock_id", "speed_limit_mps", "predecessors", "successors",
            "left_neighbor", "right_neighbor", "is_connector", "traffic_light_controlled")}
        lanes.append(
            Lane(
                id=get["id"],
                centerline=lines["centerline"][index],
                left_boundary=lines["left_boundary"][index],
                right_boundary=lines["right_boundary"][index],
                roadblock_id=get["roadblock_id"],
                speed_limit=get["speed_limit_mps"],
                predecessors=get["predecessors"],
                successors=get["successors"],
                left_neighbor=get["left_neighbor"],
                right_neighbor=get["right_neighbor"],
                is_connector=get["is_connector"],
                traffic_light_controlled=get["traffic_light_controlled"],
            )
        )
    return lanes


def _roadblocks(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], count: int, source: str) -> List[RoadBlock]:
    polygons = unpack_polylines(arrays["roadblock_polygon_points"], arrays["roadblock_polygon_offsets"])
    blocks = []
    for index, record in enumerate(_records(meta, "roadblocks", count, source)):
        where = f"{META_MEMBER}.roadblocks[{index}]"
        get = {key: _require(record, key, where, source) for key in ("id", "lane_ids", "is_connector", "predecessors", "successors")}
        blocks.append(RoadBlock(polygon=polygons[index], **get))
    return blocks


def _areas(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], layer: str, count: int, source: str) -> List[PolygonArea]:
    prefix = AREA_PREFIX[layer]
    polygons = unpack_polylines(arrays[f"{prefix}_polygon_points"], arrays[f"{prefix}_polygon_offsets"])
    areas = []
    for index, record in enumerate(_records(meta, layer, count, source)):
        where = f"{META_MEMBER}.{layer}[{index}]"
        areas.append(PolygonArea(
            id=_require(record, "id", where, source),
            polygon=polygons[index],
            lane_ids=_require(record, "lane_ids", where, source),
        ))
    return areas


def _vehicle(header: Mapping[str, Any], source: str) -> VehicleParameters:
    record = _require(header, "vehicle", HEADER_MEMBER, source, dict)
    values = {field.name: _require(record, field.name, f"{HEADER_MEMBER}.vehicle", source) for field in dataclasses.fields(VehicleParameters)}
    return VehicleParameters(**values)


def _assemble(header: Dict[str, Any], meta: Dict[str, Any], arrays: Dict[str, np.ndarray], source: str) -> Scenario:
    counts = header["counts"]
    metadata = ScenarioMetadata(**{field.name: header["metadata"][field.name] for field in dataclasses.fields(ScenarioMetadata)})
    map_data = MapData(
        name=metadata.map_name,
        lanes=_lanes(meta, arrays, counts["lanes"], source),
        roadblocks=_roadblocks(meta, arrays, counts["roadblocks"], source),
        **{layer: _areas(meta, arrays, layer, counts[layer], source) for layer in AREA_LAYERS},
    )
    return Scenario(
        metadata=metadata,
        timestamps_us=arrays["timestamps_us"],
        start_index=header["start_index"],
        ego=EgoTrack(arrays["ego_pose"], arrays["ego_velocity"], arrays["ego_acceleration"], _vehicle(header, source)),
        tracks=Tracks(
            track_ids=_records(meta, "track_ids", counts["tracks"], source),
            types=arrays["track_type"],
            size=arrays["track_size"],
            pose=arrays["track_pose"],
            velocity=arrays["track_velocity"],
            valid=arrays["track_valid"],
        ),
        map=map_data,
        traffic_lights=TrafficLights(
            lane_ids=_records(meta, "traffic_light_lane_ids", counts["traffic_lights"], source),
            status=arrays["traffic_light_status"],
        ),
        route_roadblock_ids=_require(meta, "route_roadblock_ids", META_MEMBER, source, list),
        mission_goal=arrays["mission_goal"],
        format_version=header["format_version"],
    )


def load_scenario(
    path: PathLike,
    *,
    require_simulation_length: bool = True,
    limits: ValidationLimits = DEFAULT_LIMITS,
) -> Scenario:
    """Read and validate a scenario file; ScenarioFormatError names what is wrong with a bad file.

    Pass require_simulation_length=False to read short (forecasting) logs that cannot be simulated.
    """
    path = Path(path)
    source = str(path)
    with _open_archive(path) as archive:
        header = _checked_header(_read_json(archive, HEADER_MEMBER, source), source)
        meta = _read_json(archive, META_MEMBER, source)
        arrays = _read_arrays(archive, header["counts"], source)
    stamps = arrays["timestamps_us"]
    if len(stamps) and int(stamps[0]) != header["start_timestamp_us"]:
        raise ScenarioFormatError(
            [f"{HEADER_MEMBER}.start_timestamp_us {header['start_timestamp_us']} differs from timestamps_us[0] {int(stamps[0])}"], source
        )
    scenario = _assemble(header, meta, arrays, source)
    validate_scenario(scenario, require_simulation_length=require_simulation_length, limits=limits, source=source)
    return scenario
