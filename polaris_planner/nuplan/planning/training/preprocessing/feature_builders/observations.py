"""Devkit ego states, tracked objects and traffic lights -> the parts of a `SceneSnapshot`.

Everything stays global (float64), as the snapshot wants. The grid and the stacking of frames into
histories are devkit-free (`history_grid`); this module reads the devkit objects. Track frames are converted once and reused while the simulation buffer still holds
them (`FrameCache`), since the same objects are seen again at each of the next 20 steps.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Dict, Iterable, Optional, Sequence, Tuple

import numpy as np
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType
from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks

from polaris_planner.contract import AgentType, TrafficLightState
from polaris_planner.features.snapshot import EgoHistory
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.history_grid import FrameArrays

TRACKED_TO_AGENT_TYPE: Dict[TrackedObjectType, AgentType] = {
    TrackedObjectType.VEHICLE: AgentType.VEHICLE,
    TrackedObjectType.PEDESTRIAN: AgentType.PEDESTRIAN,
    TrackedObjectType.BICYCLE: AgentType.CYCLIST,
    TrackedObjectType.TRAFFIC_CONE: AgentType.OTHER,
    TrackedObjectType.BARRIER: AgentType.OTHER,
    TrackedObjectType.CZONE_SIGN: AgentType.OTHER,
    TrackedObjectType.GENERIC_OBJECT: AgentType.OTHER,
}
LIGHT_STATES: Dict[TrafficLightStatusType, TrafficLightState] = {
    TrafficLightStatusType.GREEN: TrafficLightState.GREEN,
    TrafficLightStatusType.YELLOW: TrafficLightState.YELLOW,
    TrafficLightStatusType.RED: TrafficLightState.RED,
    TrafficLightStatusType.UNKNOWN: TrafficLightState.UNKNOWN,
}


def frame_arrays(observation: DetectionsTracks) -> FrameArrays:
    """The tracked objects of one observation (types the network knows; the ego is not among them)."""
    objects = [o for o in observation.tracked_objects if o.tracked_object_type in TRACKED_TO_AGENT_TYPE]
    count = len(objects)
    types = np.empty(count, np.int64)
    size, pose, velocity = np.empty((count, 2)), np.empty((count, 3)), np.zeros((count, 2))
    tokens = []
    for row, obj in enumerate(objects):
        tokens.append(str(obj.track_token if obj.track_token is not None else obj.token))
        types[row] = int(TRACKED_TO_AGENT_TYPE[obj.tracked_object_type])
        box, centre = obj.box, obj.center
        size[row] = (box.length, box.width)
        pose[row] = (centre.x, centre.y, centre.heading)
        speed = getattr(obj, "velocity", None)  # static objects have none
        if speed is not None:
            velocity[row] = (speed.x, speed.y)
    return FrameArrays(tokens, types, size, pose, velocity)


class FrameCache:
    """`FrameArrays` per observation object, kept for the last `capacity` distinct observations.

    Holding the observation itself in the entry keeps its id from being reused while cached.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"FrameCache capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._entries: "OrderedDict[int, Tuple[DetectionsTracks, FrameArrays]]" = OrderedDict()

    def get(self, observation: DetectionsTracks) -> FrameArrays:
        key = id(observation)
        entry = self._entries.get(key)
        if entry is not None and entry[0] is observation:
            self._entries.move_to_end(key)
            return entry[1]
        frame = frame_arrays(observation)
        self._entries[key] = (observation, frame)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)
        return frame

    def __len__(self) -> int:
        return len(self._entries)


def ego_history(states: Sequence[EgoState], slots: np.ndarray, length: float, width: float) -> EgoHistory:
    """Rear-axle poses and global velocities of the ego on the grid `slots` (see `history_slots`)."""
    pose = np.zeros((slots.size, 3))
    velocity = np.zeros((slots.size, 2))
    for row, index in enumerate(slots):
        if index >= 0:
            pose[row], velocity[row] = ego_pose_velocity(states[index])
    return EgoHistory(pose=pose, velocity=velocity, valid=slots >= 0, length=length, width=width)


def ego_pose_velocity(state: EgoState) -> Tuple[np.ndarray, np.ndarray]:
    """Rear-axle pose (x, y, heading) and the rear-axle velocity turned from the body to the global frame."""
    axle = state.rear_axle
    body = state.dynamic_car_state.rear_axle_velocity_2d
    cos, sin = np.cos(axle.heading), np.sin(axle.heading)
    return (np.array([axle.x, axle.y, axle.heading]),
            np.array([cos * body.x - sin * body.y, sin * body.x + cos * body.y]))


def agent_futures(observations: Sequence[DetectionsTracks], agent_ids: Sequence[str]) -> Tuple[np.ndarray, np.ndarray]:
    """Future box-centre poses (N, F, 3) and validity (N, F) of the given tracks, in `agent_ids` order.

    Only the poses of known tracks are read (training targets need nothing else), which keeps the 80
    future frames of a training sample cheap.
    """
    rows = {token: row for row, token in enumerate(agent_ids)}
    pose = np.zeros((len(agent_ids), len(observations), 3))
    valid = np.zeros((len(agent_ids), len(observations)), bool)
    for step, observation in enumerate(observations):
        for obj in observation.tracked_objects:
            row = rows.get(str(obj.track_token if obj.track_token is not None else obj.token))
            if row is not None:
                centre = obj.center
                pose[row, step] = (centre.x, centre.y, centre.heading)
                valid[row, step] = True
    return pose, valid


def traffic_light_states(data: Optional[Iterable[TrafficLightStatusData]]) -> Dict[str, TrafficLightState]:
    """Lane connector id (as a string, as map elements store ids) -> light state."""
    return {str(light.lane_connector_id): LIGHT_STATES.get(light.status, TrafficLightState.UNKNOWN)
            for light in (data or ())}
