"""Log rows of a `polaris_planner.scene.schema.Scenario` as the devkit's state objects.

The devkit's database gives ego states with zero steering and angular acceleration; a synthetic log
knows its full kinematics, so yaw rate and yaw acceleration are differentiated from the headings and
the steering angle follows from the kinematic bicycle relation (curvature x wheelbase), which lets
the two-stage controller start a closed-loop run already turning along a curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np
from nuplan.common.actor_state.agent import Agent
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.oriented_box import OrientedBox
from nuplan.common.actor_state.scene_object import SceneObjectMetadata
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint
from nuplan.common.actor_state.static_object import StaticObject
from nuplan.common.actor_state.tracked_objects import TrackedObject, TrackedObjects
from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType
from nuplan.common.actor_state.vehicle_parameters import VehicleParameters, get_pacifica_parameters
from nuplan.common.actor_state.waypoint import Waypoint
from nuplan.common.geometry.interpolate_state import interpolate_future_waypoints
from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType
from nuplan.planning.simulation.trajectory.predicted_trajectory import PredictedTrajectory
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

from polaris_planner.scene import schema
from polaris_planner.scene.kinematics import derivative
from polaris_planner.time_sampling import US_PER_S

TRACK_TYPES: Dict[int, TrackedObjectType] = {
    int(schema.TrackType.VEHICLE): TrackedObjectType.VEHICLE,
    int(schema.TrackType.PEDESTRIAN): TrackedObjectType.PEDESTRIAN,
    int(schema.TrackType.BICYCLE): TrackedObjectType.BICYCLE,
    int(schema.TrackType.STATIC_OBJECT): TrackedObjectType.GENERIC_OBJECT,
}


@dataclass(frozen=True)
class SteeringSettings:
    """Steering is only derived above a speed where yaw rate / speed is a stable curvature estimate."""

    min_speed: float = 1.0  # [m/s]
    max_angle: float = np.pi / 3  # [rad] the devkit's kinematic bicycle steering limit


def to_vehicle_parameters(vehicle: schema.VehicleParameters) -> VehicleParameters:
    """The devkit's VehicleParameters (its own Pacifica object when the geometry is the Pacifica's)."""
    pacifica = get_pacifica_parameters()
    same = np.allclose(
        [vehicle.width, vehicle.front_length, vehicle.rear_length, vehicle.wheelbase, vehicle.cog_position_from_rear_axle],
        [pacifica.width, pacifica.front_length, pacifica.rear_length, pacifica.wheel_base, pacifica.cog_position_from_rear_axle],
    )
    if same:
        return pacifica
    return VehicleParameters(
        width=vehicle.width,
        front_length=vehicle.front_length,
        rear_length=vehicle.rear_length,
        cog_position_from_rear_axle=vehicle.cog_position_from_rear_axle,
        wheel_base=vehicle.wheelbase,
        vehicle_name="polaris_ego",
        vehicle_type="synthetic",
        height=vehicle.height,
    )


def light_lane_id(lane_id: str) -> object:
    """The devkit types TrafficLightStatusData.lane_connector_id as int (its map ids are numeric);
    numeric ids are passed as int, others as str (every consumer applies str() before a lookup)."""
    return int(lane_id) if lane_id.isdigit() else lane_id


class LogTables:
    """Per-scenario arrays derived once: ego yaw rate / acceleration, steering, track ids."""

    def __init__(self, scenario: schema.Scenario, steering: SteeringSettings = SteeringSettings()):
        self.scenario = scenario
        times_s = (scenario.timestamps_us - scenario.timestamps_us[0]) * 1e-6
        heading = np.unwrap(scenario.ego.pose[:, 2])
        self.yaw_rate = derivative(heading, times_s)
        self.yaw_acceleration = derivative(self.yaw_rate, times_s)
        speed = scenario.ego.velocity[:, 0]
        curvature = np.where(np.abs(speed) >= steering.min_speed, self.yaw_rate / np.maximum(np.abs(speed), 1e-9), 0.0)
        curvature = np.where(speed < 0, -curvature, curvature)
        self.steering = np.clip(np.arctan(curvature * scenario.ego.vehicle.wheelbase), -steering.max_angle, steering.max_angle)
        self.track_types = [TRACK_TYPES[int(value)] for value in scenario.tracks.types]
        self.track_index = {track_id: index for index, track_id in enumerate(scenario.tracks.track_ids)}

    def ego_state(self, index: int, vehicle: VehicleParameters) -> EgoState:
        ego = self.scenario.ego
        x, y, heading = ego.pose[index]
        return EgoState.build_from_rear_axle(
            rear_axle_pose=StateSE2(float(x), float(y), float(heading)),
            rear_axle_velocity_2d=StateVector2D(float(ego.velocity[index, 0]), float(ego.velocity[index, 1])),
            rear_axle_acceleration_2d=StateVector2D(float(ego.acceleration[index, 0]), float(ego.acceleration[index, 1])),
            tire_steering_angle=float(self.steering[index]),
            time_point=TimePoint(int(self.scenario.timestamps_us[index])),
            vehicle_parameters=vehicle,
            angular_vel=float(self.yaw_rate[index]),
            angular_accel=float(self.yaw_acceleration[index]),
        )

    def _box(self, track: int, index: int) -> OrientedBox:
        tracks = self.scenario.tracks
        x, y, heading = tracks.pose[track, index]
        length, width, height = tracks.size[track]
        return OrientedBox(StateSE2(float(x), float(y), float(heading)), length=float(length), width=float(width), height=float(height))

    def _velocity(self, track: int, index: int) -> StateVector2D:
        vx, vy = self.scenario.tracks.velocity[track, index]
        return StateVector2D(float(vx), float(vy))

    def tracked_object(self, track: int, index: int) -> TrackedObject:
        """Track `track` at log step `index` (which must be a valid step of it)."""
        track_id = self.scenario.tracks.track_ids[track]
        object_type = self.track_types[track]
        metadata = SceneObjectMetadata(
            timestamp_us=int(self.scenario.timestamps_us[index]),
            token=f"{track_id}@{index}",
            track_id=track,
            track_token=track_id,
            category_name=object_type.fullname,
        )
        box = self._box(track, index)
        if object_type == TrackedObjectType.GENERIC_OBJECT:
            return StaticObject(object_type, box, metadata)
        return Agent(object_type, box, self._velocity(track, index), metadata, angular_velocity=np.nan, predictions=[])

    def _future(self, track: int, index: int, sampling: TrajectorySampling) -> List[Optional[Waypoint]]:
        """Observed waypoints from `index` to horizon + one interval later, resampled like the devkit does."""
        stamps = self.scenario.timestamps_us
        end_us = stamps[index] + int(US_PER_S * (sampling.time_horizon + sampling.interval_length))
        steps = [k for k in range(index, len(stamps)) if stamps[k] <= end_us and self.scenario.tracks.valid[track, k]]
        waypoints = [Waypoint(TimePoint(int(stamps[k])), self._box(track, k), self._velocity(track, k)) for k in steps]
        if len(waypoints) == 1:
            return waypoints
        return interpolate_future_waypoints(waypoints, sampling.time_horizon, sampling.interval_length)

    def objects_at(self, index: int, sampling: Optional[TrajectorySampling] = None) -> TrackedObjects:
        tracks = np.flatnonzero(self.scenario.tracks.valid[:, index])
        return TrackedObjects(self._with_futures([(int(t), index) for t in tracks], sampling))

    def objects_in_window(
        self, indices: Sequence[int], track_tokens: Optional[set], sampling: Optional[TrajectorySampling]
    ) -> TrackedObjects:
        """Every observation at the given steps, ordered by time, then track token (the devkit's order)."""
        valid = self.scenario.tracks.valid
        ids = self.scenario.tracks.track_ids
        order = sorted(range(len(ids)), key=lambda track: ids[track])
        rows = [
            (track, index)
            for index in indices
            for track in order
            if valid[track, index] and (track_tokens is None or ids[track] in track_tokens)
        ]
        return TrackedObjects(self._with_futures(rows, sampling))

    def _with_futures(self, rows: Sequence[tuple], sampling: Optional[TrajectorySampling]) -> List[TrackedObject]:
        objects = []
        for track, index in rows:
            tracked = self.tracked_object(track, index)
            if sampling is not None and isinstance(tracked, Agent):
                tracked.predictions = [PredictedTrajectory(1.0, self._future(track, index, sampling))]
            objects.append(tracked)
        return objects

    def traffic_lights(self, index: int) -> List[TrafficLightStatusData]:
        lights = self.scenario.traffic_lights
        stamp = int(self.scenario.timestamps_us[index])
        return [
            TrafficLightStatusData(TrafficLightStatusType(int(status)), light_lane_id(lane_id), stamp)
            for lane_id, status in zip(lights.lane_ids, lights.status[index])
        ]
