"""Argoverse 2 motion-forecasting files -> an in-memory scenario, in GLOBAL coordinates (float64).

A scenario is a folder holding `scenario_<id>.parquet` (one row per track and observed step) and
`log_map_archive_<id>.json` (the local vector map). We read both with pyarrow and the standard json
module instead of the `av2` package: `av2` drags in ~1.3 GB of dependencies (opencv, numba, kornia,
polars, ...) for what is a columnar table and a JSON document, and it is not needed at training or
submission time. The column names, categories and map keys below are the ones the challenge files use
(see the AV2 data schema); tests compare this reader with `av2`'s own loaders where `av2` is importable.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pyarrow.parquet as pq

SCENARIO_FILE_PREFIX = "scenario_"
MAP_FILE_PREFIX = "log_map_archive_"

# Columns we read from the scenario table (the file has a few more, e.g. map_id and slice_id).
TRACK_COLUMNS: Tuple[str, ...] = (
    "observed",
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
)
SCENARIO_COLUMNS: Tuple[str, ...] = ("scenario_id", "num_timestamps", "focal_track_id", "city", "start_timestamp")


class Av2FormatError(ValueError):
    """An AV2 file is missing, truncated or inconsistent; the message names the file and the problem."""


class TrackCategory(IntEnum):
    """`object_category` values of the scenario table (AV2 data schema)."""

    TRACK_FRAGMENT = 0
    UNSCORED_TRACK = 1
    SCORED_TRACK = 2
    FOCAL_TRACK = 3


@dataclass
class Av2Tracks:
    """N tracks over T steps. position/velocity (N, T, 2) and heading (N, T) are global; valid (N, T)
    marks the steps that have a row in the table; object_types are AV2's strings ('vehicle', ...)."""

    track_ids: List[str]
    object_types: List[str]
    categories: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray

    @property
    def count(self) -> int:
        return len(self.track_ids)

    def index(self, track_id: str) -> int:
        """Row of a track; KeyError naming the id when it is absent."""
        try:
            return self.track_ids.index(track_id)
        except ValueError:
            raise KeyError(f"track {track_id!r} is not in this scenario") from None


@dataclass
class Av2LaneSegment:
    """A lane segment; boundaries are (K, 3) polylines (x, y, z) in the driving direction."""

    id: int
    lane_type: str  # 'VEHICLE', 'BIKE' or 'BUS'
    is_intersection: bool
    left_boundary: np.ndarray
    right_boundary: np.ndarray
    predecessors: List[int]
    successors: List[int]
    left_neighbor_id: Optional[int]
    right_neighbor_id: Optional[int]


@dataclass
class Av2PedestrianCrossing:
    """A crosswalk given by its two long edges, each (2, 3), pointing the same way."""

    id: int
    edge1: np.ndarray
    edge2: np.ndarray


@dataclass
class Av2Map:
    lane_segments: List[Av2LaneSegment]
    pedestrian_crossings: List[Av2PedestrianCrossing]
    drivable_areas: List[np.ndarray]  # (K, 3) boundary rings


@dataclass
class Av2Scenario:
    scenario_id: str
    city: str
    focal_track_id: str
    num_steps: int
    tracks: Av2Tracks
    map: Av2Map
    start_timestamp_ns: int  # of step 0 (the file stores nanoseconds as float64)

    @property
    def focal_index(self) -> int:
        return self.tracks.index(self.focal_track_id)


def scenario_files(directory: Path | str) -> Tuple[Path, Path]:
    """(scenario parquet, map json) of one scenario folder; Av2FormatError when either is missing."""
    folder = Path(directory)
    parquets = sorted(folder.glob(f"{SCENARIO_FILE_PREFIX}*.parquet"))
    if len(parquets) != 1:
        raise Av2FormatError(f"{folder}: expected one {SCENARIO_FILE_PREFIX}<id>.parquet, found {len(parquets)}")
    scenario_id = parquets[0].stem[len(SCENARIO_FILE_PREFIX):]
    map_path = folder / f"{MAP_FILE_PREFIX}{scenario_id}.json"
    if not map_path.is_file():
        raise Av2FormatError(f"{folder}: map file {map_path.name} is missing")
    return parquets[0], map_path


def find_scenarios(root: Path | str) -> List[Path]:
    """All scenario folders below `root` (the split folders of the AV2 download), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise Av2FormatError(f"{root}: not a directory")
    return sorted({p.parent for p in root.rglob(f"{SCENARIO_FILE_PREFIX}*.parquet")})


def read_scenario(directory: Path | str) -> Av2Scenario:
    """Read one scenario folder (table and map)."""
    parquet_path, map_path = scenario_files(directory)
    scenario = read_scenario_table(parquet_path)
    scenario.map = read_map(map_path)
    return scenario


def read_scenario_table(path: Path | str) -> Av2Scenario:
    """Read the scenario table into dense (track, step) arrays; the returned map is empty."""
    path = Path(path)
    try:
        table = pq.read_table(path, columns=list(TRACK_COLUMNS + SCENARIO_COLUMNS))
    except FileNotFoundError:
        raise Av2FormatError(f"{path}: file not found") from None
    except (OSError, ValueError, KeyError) as error:  # truncated file, missing column, not parquet
        raise Av2FormatError(f"{path}: cannot read scenario table ({error})") from None
    if table.num_rows == 0:
        raise Av2FormatError(f"{path}: scenario table has no rows")
    columns = {name: table.column(name).to_numpy() for name in TRACK_COLUMNS + SCENARIO_COLUMNS}
    scenario_id = _single_value(columns, "scenario_id", path)
    num_steps = int(_single_value(columns, "num_timestamps", path))
    focal_track_id = str(_single_value(columns, "focal_track_id", path))
    city = str(_single_value(columns, "city", path))
    start_timestamp_ns = int(round(float(_single_value(columns, "start_timestamp", path))))

    track_ids, row_track = np.unique(columns["track_id"].astype(str), return_inverse=True)
    # Keep the order in which tracks first appear in the file (the order AV2's own loader uses).
    first_row = np.full(len(track_ids), len(row_track), dtype=np.int64)
    np.minimum.at(first_row, row_track, np.arange(len(row_track)))
    order = np.argsort(first_row, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    row_track = rank[row_track]
    track_ids = track_ids[order]

    steps = columns["timestep"].astype(np.int64)
    if steps.min() < 0 or steps.max() >= num_steps:
        raise Av2FormatError(f"{path}: timestep outside [0, {num_steps}) (num_timestamps)")
    count = len(track_ids)
    valid = np.zeros((count, num_steps), dtype=bool)
    if np.any(np.bincount(row_track * num_steps + steps, minlength=count * num_steps) > 1):
        raise Av2FormatError(f"{path}: a track has two rows for the same timestep")
    valid[row_track, steps] = True
    position = np.zeros((count, num_steps, 2), dtype=np.float64)
    position[row_track, steps] = np.stack([columns["position_x"], columns["position_y"]], -1)
    velocity = np.zeros((count, num_steps, 2), dtype=np.float64)
    velocity[row_track, steps] = np.stack([columns["velocity_x"], columns["velocity_y"]], -1)
    heading = np.zeros((count, num_steps), dtype=np.float64)
    heading[row_track, steps] = columns["heading"]

    categories = np.zeros(count, dtype=np.int64)
    categories[row_track] = columns["object_category"]
    object_types = np.empty(count, dtype=object)
    object_types[row_track] = columns["object_type"].astype(str)
    _check_track_constants(columns, row_track, categories, object_types, path)
    if not np.all(np.isfinite(position[valid])) or not np.all(np.isfinite(heading[valid])):
        raise Av2FormatError(f"{path}: non-finite position or heading")

    tracks = Av2Tracks(
        track_ids=[str(t) for t in track_ids],
        object_types=[str(t) for t in object_types],
        categories=categories,
        position=position,
        heading=heading,
        velocity=velocity,
        valid=valid,
    )
    if focal_track_id not in tracks.track_ids:
        raise Av2FormatError(f"{path}: focal track {focal_track_id!r} has no rows")
    if categories[tracks.index(focal_track_id)] != TrackCategory.FOCAL_TRACK:
        raise Av2FormatError(f"{path}: focal track {focal_track_id!r} is not in category FOCAL_TRACK")
    return Av2Scenario(
        scenario_id=str(scenario_id),
        city=city,
        focal_track_id=focal_track_id,
        num_steps=num_steps,
        tracks=tracks,
        map=Av2Map([], [], []),
        start_timestamp_ns=start_timestamp_ns,
    )


def _single_value(columns: Mapping[str, np.ndarray], name: str, path: Path):
    values = np.unique(columns[name].astype(str) if columns[name].dtype == object else columns[name])
    if len(values) != 1:
        raise Av2FormatError(f"{path}: column {name} must hold one value per file, found {len(values)}")
    return values[0]


def _check_track_constants(
    columns: Mapping[str, np.ndarray], row_track: np.ndarray, categories: np.ndarray,
    object_types: np.ndarray, path: Path,
) -> None:
    """A track keeps one category and one object type over all its rows."""
    if np.any(categories[row_track] != columns["object_category"]):
        raise Av2FormatError(f"{path}: a track changes object_category between rows")
    if np.any(object_types[row_track] != columns["object_type"].astype(str)):
        raise Av2FormatError(f"{path}: a track changes object_type between rows")


def read_map(path: Path | str) -> Av2Map:
    """Read `log_map_archive_<id>.json`: lane segments, pedestrian crossings, drivable areas."""
    path = Path(path)
    try:
        with open(path, "r", encoding="utf-8") as handle:
            document = json.load(handle)
    except FileNotFoundError:
        raise Av2FormatError(f"{path}: file not found") from None
    except json.JSONDecodeError as error:
        raise Av2FormatError(f"{path}: not valid JSON ({error})") from None
    for key in ("lane_segments", "pedestrian_crossings", "drivable_areas"):
        if not isinstance(document.get(key), dict):
            raise Av2FormatError(f"{path}: missing map layer {key!r}")
    try:
        lanes = [_lane_segment(entry) for entry in document["lane_segments"].values()]
        crossings = [
            Av2PedestrianCrossing(int(e["id"]), _polyline(e["edge1"]), _polyline(e["edge2"]))
            for e in document["pedestrian_crossings"].values()
        ]
        areas = [_polyline(e["area_boundary"]) for e in document["drivable_areas"].values()]
    except (KeyError, TypeError, ValueError) as error:
        raise Av2FormatError(f"{path}: malformed map entry ({type(error).__name__}: {error})") from None
    return Av2Map(lane_segments=lanes, pedestrian_crossings=crossings, drivable_areas=areas)


def _lane_segment(entry: Mapping) -> Av2LaneSegment:
    return Av2LaneSegment(
        id=int(entry["id"]),
        lane_type=str(entry["lane_type"]),
        is_intersection=bool(entry["is_intersection"]),
        left_boundary=_polyline(entry["left_lane_boundary"]),
        right_boundary=_polyline(entry["right_lane_boundary"]),
        predecessors=[int(i) for i in entry["predecessors"]],
        successors=[int(i) for i in entry["successors"]],
        left_neighbor_id=_optional_id(entry.get("left_neighbor_id")),
        right_neighbor_id=_optional_id(entry.get("right_neighbor_id")),
    )


def _optional_id(value) -> Optional[int]:
    return None if value is None else int(value)


def _polyline(points: Sequence[Mapping[str, float]]) -> np.ndarray:
    """[{x, y, z}, ...] -> (K, 3) float64; z defaults to 0 (some archives store 2D points)."""
    if len(points) == 0:
        raise ValueError("empty polyline")
    return np.array([[p["x"], p["y"], p.get("z", 0.0)] for p in points], dtype=np.float64)

