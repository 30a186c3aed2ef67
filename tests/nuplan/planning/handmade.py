"""Devkit objects built by hand for the planner tests: ego states, tracks, planner inputs, and one road.

The road: a straight road along +x made of roadblock rb1 (lane l1, x 0..100), roadblock connector rbc
(connector c1, x 100..110, with a traffic light), roadblock rb2 (lane l2, x 110..210), a crosswalk
across x = 150, and an unconnected roadblock rb9 (lane l9) far away. `road_map` builds it as the real
`PolarisMap` adapter, through the scenario writer API as a converted log would be, so the geometry is
exact and every query goes through the adapter the simulations use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np
from nuplan.common.actor_state.agent import Agent
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.oriented_box import OrientedBox
from nuplan.common.actor_state.scene_object import SceneObjectMetadata
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint
from nuplan.common.actor_state.tracked_objects import TrackedObjects
from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters
from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType
from nuplan.planning.simulation.history.simulation_history_buffer import SimulationHistoryBuffer
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks
from nuplan.planning.simulation.planner.abstract_planner import PlannerInitialization, PlannerInput
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import SimulationIteration

from polaris_planner.nuplan.map.map_api import PolarisMap
from polaris_planner.scene.builder import ScenarioBuilder
from polaris_planner.time_sampling import DT, STEP_US

START_US = 1_000_000_000
LANE_WIDTH = 3.5


def road_map(with_lanes: bool = True, lane_width: float = LANE_WIDTH) -> PolarisMap:
    """The road of the module docstring as a `PolarisMap` (without lanes: the crosswalk alone, and no
    drivable polygon a planner could read). The lanes' width is the road's: the roadblocks are theirs."""
    builder = ScenarioBuilder("hand", "hand_made", "hand_log", "hand-made road")
    steps = 30
    builder.set_timestamps(START_US + STEP_US * np.arange(steps), start_index=21)
    builder.set_ego(np.stack([20.0 + 0.5 * np.arange(steps), np.zeros(steps), np.zeros(steps)], axis=1))
    if with_lanes:
        def lane(lane_id, x0, x1, block, **links):
            centerline = np.stack([np.linspace(x0, x1, int(x1 - x0) + 1), np.zeros(int(x1 - x0) + 1)], axis=1)
            builder.add_lane(lane_id, centerline=centerline, width=lane_width, roadblock_id=block, **links)

        lane("l1", 0, 100, "rb1", speed_limit=15.0, successors=["c1"])
        lane("c1", 100, 110, "rbc", predecessors=["l1"], successors=["l2"], is_connector=True)
        lane("l2", 110, 210, "rb2", speed_limit=15.0, predecessors=["c1"])
        lane("l9", 5000, 5100, "rb9", speed_limit=15.0)
        builder.set_traffic_light("c1", 0)
        builder.add_drivable_area("road", [(0, -8), (210, -8), (210, 8), (0, 8)])
    builder.add_crosswalk("x1", [(148, -8), (152, -8), (152, 8), (148, 8)])
    builder.set_route(["rb1", "rbc", "rb2"] if with_lanes else [], np.array([200.0, 0.0, 0.0]))
    return PolarisMap(builder.build(require_simulation_length=False).map)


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
        return ego_state(self.start_x + self.speed * index * DT, speed=self.speed, time_us=START_US + index * STEP_US)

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
