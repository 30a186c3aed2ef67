"""`SceneSnapshot`: what the feature extraction needs to know about one moment, free of any devkit.

Every front door builds one of these (from a `Scenario` via `snapshot_from_scenario`, from nuPlan
objects via the devkit adapters) and hands it to `build_sample`, so there is exactly one feature
implementation. Everything is GLOBAL (float64 metres, radians); histories run oldest first with the
current step last, at 10 Hz. The map part is deliberately generic: a flat list of `MapElement`s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from polaris_planner.contract import AgentType, TrafficLightState
from polaris_planner.features.map_element import MapElement, SnapshotError, checked_array
from polaris_planner.features.map_index import MapIndex
from polaris_planner.scene.schema import VehicleParameters

_DEFAULT_VEHICLE = VehicleParameters()


@dataclass(eq=False)
class EgoHistory:
    """Ego rear-axle poses (T, 3) and velocities (T, 2, global frame), oldest first, current last."""

    pose: np.ndarray
    velocity: np.ndarray
    valid: Optional[np.ndarray] = None  # (T,) bool; None = all observed
    length: float = _DEFAULT_VEHICLE.length
    width: float = _DEFAULT_VEHICLE.width

    def __post_init__(self) -> None:
        self.pose = checked_array(self.pose, "ego.pose", np.float64, (None, 3))
        steps = self.pose.shape[0]
        if steps < 1:
            raise SnapshotError("ego.pose: needs at least the current step")
        self.velocity = checked_array(self.velocity, "ego.velocity", np.float64, (steps, 2))
        valid = np.ones(steps, dtype=bool) if self.valid is None else self.valid
        self.valid = checked_array(valid, "ego.valid", np.bool_, (steps,))
        if not self.valid[-1]:
            raise SnapshotError("ego.valid: the current (last) step must be observed")
        if not (np.isfinite(self.pose[-1]).all() and np.isfinite(self.velocity[-1]).all()):
            raise SnapshotError(f"ego: current state is not finite: pose {self.pose[-1]}, velocity {self.velocity[-1]}")
        if not (self.length > 0 and self.width > 0):
            raise SnapshotError(f"ego: box size must be positive, got {self.length} x {self.width}")

    @property
    def steps(self) -> int:
        return int(self.pose.shape[0])


@dataclass(eq=False)
class AgentHistories:
    """N other road users over the ego's T steps. pose (N, T, 3) box centre x, y, heading; velocity
    (N, T, 2) global frame; valid (N, T); types (N,) `AgentType`; size (N, 2) length, width.
    Non-finite values at valid steps are tolerated: the builder treats those steps as unobserved."""

    ids: Sequence[str]
    types: np.ndarray
    size: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        self.ids = list(self.ids)
        count = len(self.ids)
        self.types = checked_array(self.types, "agents.types", np.int64, (count,))
        known = np.isin(self.types, [int(t) for t in AgentType])
        if not known.all():
            raise SnapshotError(f"agents.types: unknown AgentType values {sorted(set(self.types[~known].tolist()))}")
        self.size = checked_array(self.size, "agents.size", np.float64, (count, 2))
        self.pose = checked_array(self.pose, "agents.pose", np.float64, (count, None, 3))
        steps = self.pose.shape[1]
        self.velocity = checked_array(self.velocity, "agents.velocity", np.float64, (count, steps, 2))
        self.valid = checked_array(self.valid, "agents.valid", np.bool_, (count, steps))

    @classmethod
    def empty(cls, steps: int) -> "AgentHistories":
        """No other road users (a valid, common case)."""
        return cls([], np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, steps, 3)),
                   np.zeros((0, steps, 2)), np.zeros((0, steps), bool))

    @property
    def count(self) -> int:
        return len(self.ids)


@dataclass(eq=False)
class Futures:
    """Ground-truth futures for training targets, starting one step after the current one.
    ego_pose (F, 3) rear axle; agent_pose (N, F, 3) box centres, agents in `AgentHistories` order."""

    ego_pose: np.ndarray
    agent_pose: np.ndarray
    agent_valid: np.ndarray
    ego_valid: Optional[np.ndarray] = None  # (F,); None = all observed

    def __post_init__(self) -> None:
        self.ego_pose = checked_array(self.ego_pose, "future.ego_pose", np.float64, (None, 3))
        steps = self.ego_pose.shape[0]
        valid = np.ones(steps, dtype=bool) if self.ego_valid is None else self.ego_valid
        self.ego_valid = checked_array(valid, "future.ego_valid", np.bool_, (steps,))
        self.agent_pose = checked_array(self.agent_pose, "future.agent_pose", np.float64, (None, steps, 3))
        count = self.agent_pose.shape[0]
        self.agent_valid = checked_array(self.agent_valid, "future.agent_valid", np.bool_, (count, steps))

    @property
    def steps(self) -> int:
        return int(self.ego_pose.shape[0])


class SnapshotMap:
    """The map elements around (or of) a scene, plus the spatial indexes built over them.

    Keep ONE instance per map and share it between snapshots: the index (segmentation, resampling,
    R-tree) is built on first use per segmentation setting and reused, which makes repeated snapshots
    of the same map cheap. Indexes are dropped when pickling and rebuilt lazily.
    """

    def __init__(self, elements: Sequence[MapElement]) -> None:
        self.elements: Tuple[MapElement, ...] = tuple(elements)
        ids = [e.id for e in self.elements]
        if len(set(ids)) != len(ids):
            duplicates = sorted({i for i in ids if ids.count(i) > 1})
            raise SnapshotError(f"map element ids must be unique; duplicated: {duplicates[:10]}")
        self._indexes: Dict[Tuple[float, int], MapIndex] = {}

    def __len__(self) -> int:
        return len(self.elements)

    def index(self, max_segment_length: float, points_per_element: int) -> MapIndex:
        key = (float(max_segment_length), int(points_per_element))
        if key not in self._indexes:
            self._indexes[key] = MapIndex(self.elements, max_segment_length, points_per_element)
        return self._indexes[key]

    def __getstate__(self) -> dict:
        return {"elements": self.elements}

    def __setstate__(self, state: dict) -> None:
        self.elements = state["elements"]
        self._indexes = {}


@dataclass(eq=False)
class SceneSnapshot:
    """One moment of a scene: the input of `build_sample`."""

    ego: EgoHistory
    agents: AgentHistories
    map: SnapshotMap
    route_roadblock_ids: Sequence[str] = ()
    traffic_lights: Mapping[str, TrafficLightState] = field(default_factory=dict)  # lane connector id -> state
    future: Optional[Futures] = None  # training targets; None at inference

    def __post_init__(self) -> None:
        self.route_roadblock_ids = tuple(self.route_roadblock_ids)
        if self.agents.pose.shape[1] != self.ego.steps:
            raise SnapshotError(
                f"agents cover {self.agents.pose.shape[1]} history steps but the ego {self.ego.steps}")
        if self.future is not None and self.future.agent_pose.shape[0] != self.agents.count:
            raise SnapshotError(
                f"future.agent_pose has {self.future.agent_pose.shape[0]} agents, agents has {self.agents.count}")
        try:
            self.traffic_lights = {str(k): TrafficLightState(v) for k, v in self.traffic_lights.items()}
        except ValueError as error:
            raise SnapshotError(f"traffic_lights: {error}") from error
