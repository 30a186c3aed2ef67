"""Devkit objects built by hand for the planner tests: ego states, tracks, planner inputs, a tiny map.

The map is duck-typed (only what the feature builder and the route repair call): a straight road
along +x made of roadblock rb1 (lane l1, x 0..100), roadblock connector rbc (connector c1, x 100..110,
with a traffic light), roadblock rb2 (lane l2, x 110..210), a crosswalk across x = 150, and an
unconnected roadblock rb9 (lane l9) far away.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Dict, List, Optional, Sequence

import numpy as np
from nuplan.common.actor_state.agent import Agent
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.oriented_box import OrientedBox
from nuplan.common.actor_state.scene_object import SceneObjectMetadata
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint
from nuplan.common.actor_state.tracked_objects import TrackedObjects
from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters
from nuplan.common.maps.maps_datatypes import SemanticMapLayer, TrafficLightStatusData, TrafficLightStatusType
from nuplan.planning.simulation.history.simulation_history_buffer import SimulationHistoryBuffer
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks
from nuplan.planning.simulation.planner.abstract_planner import PlannerInitialization, PlannerInput
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import SimulationIteration
from shapely.geometry import LineString, Point, Polygon

STEP_US = 100_000
START_US = 1_000_000_000


@dataclass
class Edge:
    """A lane, lane connector or roadblock (connector) of the tiny map."""

    id: str
    points: Optional[np.ndarray] = None  # centerline of lanes
    roadblock: Optional[str] = None
    speed_limit_mps: Optional[float] = 15.0
    lights: bool = False
    outgoing: List[str] = field(default_factory=list)
    map: Optional["TinyMap"] = None

    @property
    def baseline_path(self) -> SimpleNamespace:
        return SimpleNamespace(linestring=LineString(self.points))

    def get_roadblock_id(self) -> str:
        return self.roadblock

    def has_traffic_lights(self) -> bool:
        return self.lights

    @property
    def outgoing_edges(self) -> List["Edge"]:
        return [self.map.blocks[i] for i in self.outgoing]


class TinyMap:
    """`get_proximal_map_objects` and `get_map_object` over the road described in the module docstring."""

    def __init__(self, with_lanes: bool = True, road_half_width: Optional[float] = 4.0) -> None:
        def lane(lane_id, x0, x1, block, **kw):
            return Edge(lane_id, np.array([[x0, 0.0], [x1, 0.0]]), block, **kw)

        lanes = [lane("l1", 0, 100, "rb1"), lane("l2", 110, 210, "rb2"), lane("l9", 5000, 5100, "rb9")]
        connectors = [lane("c1", 100, 110, "rbc", lights=True, speed_limit_mps=None)]
        self.objects: Dict[SemanticMapLayer, Dict[str, object]] = {
            SemanticMapLayer.LANE: {e.id: e for e in lanes} if with_lanes else {},
            SemanticMapLayer.LANE_CONNECTOR: {e.id: e for e in connectors} if with_lanes else {},
            SemanticMapLayer.CROSSWALK: {"x1": SimpleNamespace(id="x1", polygon=Polygon(
                [(148, -8), (152, -8), (152, 8), (148, 8)]))},
        }
        if road_half_width is not None:  # the drivable area the hybrid planner reads: one outline around the road
            w = road_half_width
            self.objects[SemanticMapLayer.ROADBLOCK] = {"rb-area": SimpleNamespace(
                id="rb-area", polygon=Polygon([(-50, -w), (220, -w), (220, w), (-50, w)]))}
        self.blocks = {
            "rb1": Edge("rb1", outgoing=["rbc"]),
            "rbc": Edge("rbc", outgoing=["rb2"]),
            "rb2": Edge("rb2"),
            "rb9": Edge("rb9"),
        }
        for block in self.blocks.values():
            block.map = self
        self.proximal_calls = 0

    def get_proximal_map_objects(self, point, radius, layers):
        self.proximal_calls += 1
        here = Point(point.x, point.y)
        found = {}
        for layer in layers:
            items = self.objects.get(layer, {}).values()
            found[layer] = [o for o in items if _geometry(o, layer).distance(here) <= radius]
        return found

    def get_map_object(self, object_id, layer):
        """Roadblocks and the roadblock connector (what the route repair asks for)."""
        if layer == SemanticMapLayer.ROADBLOCK and object_id in ("rb1", "rb2", "rb9"):
            return self.blocks[object_id]
        if layer == SemanticMapLayer.ROADBLOCK_CONNECTOR and object_id == "rbc":
            return self.blocks[object_id]
        return None


def _geometry(obj, layer):
    return obj.polygon if layer in (SemanticMapLayer.CROSSWALK, SemanticMapLayer.ROADBLOCK) else obj.baseline_path.linestring


def ego_state(x: float, y: float = 0.0, heading: float = 0.0, speed: float = 0.0, time_us: int = START_US) -> EgoState:
    return EgoState.build_from_rear_axle(
        rear_axle_pose=StateSE2(x, y, heading),
        rear_axle_velocity_2d=StateVector2D(speed, 0.0),
        rear_axle_acceleration_2d=StateVector2D(0.0, 0.0),
        tire_steering_angle=0.0,
        time_point=TimePoint(time_us),
        vehicle_parameters=get_pacifica_parameters(),
    )


def vehicle(token: str, x: float, y: float, heading: float = 0.0, vx: float = 0.0, vy: float = 0.0,
            time_us: int = START_US, kind: TrackedObjectType = TrackedObjectType.VEHICLE) -> Agent:
    return Agent(
        tracked_object_type=kind,
        oriented_box=OrientedBox(StateSE2(x, y, heading), 4.5, 2.0, 1.5),
        velocity=StateVector2D(vx, vy),
        metadata=SceneObjectMetadata(timestamp_us=time_us, token=f"{token}-{time_us}", track_id=None,
                                     track_token=token),
    )


@dataclass
class Drive:
    """An ego driving along +x at constant speed, with agents moving at constant velocity."""

    speed: float = 5.0
    start_x: float = 20.0
    agents: Sequence[tuple] = (("lead", 15.0, 0.0, 5.0),)  # (token, offset x ahead of the ego, y, speed)
    steps: int = 22  # history buffer length (2 s + current, as the devkit's 2.1 s buffer at 10 Hz)

    def ego(self, index: int) -> EgoState:
        return ego_state(self.start_x + self.speed * index * 0.1, speed=self.speed, time_us=START_US + index * STEP_US)

    def tracks(self, index: int) -> DetectionsTracks:
        time_us = START_US + index * STEP_US
        objects = [vehicle(token, self.start_x + dx + v * index * 0.1, y, vx=v, time_us=time_us)
                   for token, dx, y, v in self.agents]
        return DetectionsTracks(TrackedObjects(objects))

    def planner_input(self, last: int, lights: Optional[List[TrafficLightStatusData]] = None) -> PlannerInput:
        first = max(0, last - self.steps + 1)
        indices = range(first, last + 1)
        buffer = SimulationHistoryBuffer.initialize_from_list(
            self.steps, [self.ego(i) for i in indices], [self.tracks(i) for i in indices], 0.1)
        iteration = SimulationIteration(TimePoint(START_US + last * STEP_US), last)
        return PlannerInput(iteration=iteration, history=buffer, traffic_light_data=lights)


def red_light(connector_id: str = "c1") -> TrafficLightStatusData:
    return TrafficLightStatusData(status=TrafficLightStatusType.RED, lane_connector_id=connector_id, timestamp=START_US)


def initialization(map_api, route: Sequence[str] = ("rb1", "rbc", "rb2")) -> PlannerInitialization:
    return PlannerInitialization(route_roadblock_ids=list(route), mission_goal=StateSE2(200.0, 0.0, 0.0),
                                 map_api=map_api)
