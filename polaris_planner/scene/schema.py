"""In-memory scenario model: the project's interchange point between worlds, files, the devkit and features.

Everything is in GLOBAL coordinates (float64 metres, radians), 10 Hz (`time_sampling`). A simulatable log has at least
`HISTORY_STEPS` (2 s) before its first simulated step (`start_index`) and at least one step after it;
a simulation runs min(its duration, what the log holds). Procedural logs hold the nuPlan window in
full: `SIMULATION_STEPS` (15 s) to simulate and `FUTURE_STEPS` (8 s) of expert future after it.
Numpy only: no torch, no devkit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Dict, List, Optional, Tuple

import numpy as np

from polaris_planner.time_sampling import FUTURE_STEPS, SIMULATION_STEPS

FORMAT_VERSION = 1
MIN_SIMULATED_STEPS = 1  # a simulatable log holds at least one step after start_index


class TrackType(IntEnum):
    """Track categories; values follow the nuPlan TrackedObjectType names we use."""

    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    STATIC_OBJECT = 3


class LightStatus(IntEnum):
    """Traffic-light status per lane connector; values follow nuPlan's TrafficLightStatusType order."""

    GREEN = 0
    YELLOW = 1
    RED = 2
    UNKNOWN = 3


@dataclass(frozen=True)
class VehicleParameters:
    """Ego vehicle geometry; defaults are nuPlan's Chrysler Pacifica."""

    length: float = 5.176
    width: float = 2.297
    height: float = 1.777
    wheelbase: float = 3.089
    rear_axle_to_center: float = 1.461
    front_length: float = 4.049
    rear_length: float = 1.127
    cog_position_from_rear_axle: float = 1.67


@dataclass
class EgoTrack:
    """Expert ego log. pose: (T, 3) rear-axle x, y, heading; velocity/acceleration: (T, 2) in the
    ego's body frame (x forward, y left), rear axle, as nuPlan's DynamicCarState stores them."""

    pose: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    vehicle: VehicleParameters = field(default_factory=VehicleParameters)


@dataclass
class Tracks:
    """Other road users. N tracks over T steps; pose (N, T, 3) box centre x, y, heading; velocity
    (N, T, 2) in the global frame; valid (N, T) observed at that step; size (N, 3) length, width, height."""

    track_ids: List[str]
    types: np.ndarray
    size: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray

    @property
    def count(self) -> int:
        return len(self.track_ids)


@dataclass
class Lane:
    """A lane or a lane connector (connectors join lanes through intersections; `is_connector`)."""

    id: str
    centerline: np.ndarray  # (K, 2), driving direction
    left_boundary: np.ndarray  # (K', 2)
    right_boundary: np.ndarray  # (K'', 2)
    roadblock_id: str
    speed_limit: Optional[float]  # m/s; None where unknown
    predecessors: List[str] = field(default_factory=list)
    successors: List[str] = field(default_factory=list)
    left_neighbor: Optional[str] = None
    right_neighbor: Optional[str] = None
    is_connector: bool = False
    traffic_light_controlled: bool = False


@dataclass
class RoadBlock:
    """A group of parallel lanes (or connectors) driven in the same direction."""

    id: str
    polygon: np.ndarray  # (K, 2) exterior ring, not closed
    lane_ids: List[str]
    is_connector: bool = False
    predecessors: List[str] = field(default_factory=list)
    successors: List[str] = field(default_factory=list)


@dataclass
class PolygonArea:
    """A map polygon: drivable area, crosswalk, stop line, car park, pick-up/drop-off, intersection.
    `lane_ids` links stop lines and crosswalks to the lanes/connectors they govern (may be empty)."""

    id: str
    polygon: np.ndarray  # (K, 2) exterior ring, not closed
    lane_ids: List[str] = field(default_factory=list)


@dataclass
class MapData:
    """A vector map. Ids are unique across all layers."""

    name: str
    lanes: List[Lane]
    roadblocks: List[RoadBlock]
    drivable_areas: List[PolygonArea] = field(default_factory=list)
    crosswalks: List[PolygonArea] = field(default_factory=list)
    stop_lines: List[PolygonArea] = field(default_factory=list)
    carparks: List[PolygonArea] = field(default_factory=list)
    pickup_dropoffs: List[PolygonArea] = field(default_factory=list)
    intersections: List[PolygonArea] = field(default_factory=list)

    def lane_by_id(self) -> Dict[str, Lane]:
        return {lane.id: lane for lane in self.lanes}

    def roadblock_by_id(self) -> Dict[str, RoadBlock]:
        return {block.id: block for block in self.roadblocks}


@dataclass
class TrafficLights:
    """Per-step light states. lane_ids: the L controlled lane connectors; status (T, L) LightStatus."""

    lane_ids: List[str]
    status: np.ndarray


@dataclass
class ScenarioMetadata:
    token: str  # unique scenario token (hex string, as nuPlan's)
    scenario_type: str  # one of nuPlan's scenario types
    log_name: str
    map_name: str
    seed: Optional[int] = None  # generator seed, None for converted logs
    source: str = "procedural"  # where the log came from ("procedural", "argoverse2", ...)


@dataclass
class Scenario:
    """One scenario log. timestamps_us (T,) int64 at 10 Hz; `start_index` is the first simulated step."""

    metadata: ScenarioMetadata
    timestamps_us: np.ndarray
    start_index: int
    ego: EgoTrack
    tracks: Tracks
    map: MapData
    traffic_lights: TrafficLights
    route_roadblock_ids: List[str]
    mission_goal: np.ndarray  # (3,) x, y, heading
    format_version: int = FORMAT_VERSION

    @property
    def num_steps(self) -> int:
        return int(self.timestamps_us.shape[0])

    @property
    def simulation_range(self) -> Tuple[int, int]:
        """[first, last] simulated step indices that still have a full expert future after them."""
        last = min(self.start_index + SIMULATION_STEPS, self.num_steps - 1 - FUTURE_STEPS)
        return self.start_index, last
