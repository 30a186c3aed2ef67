"""An AV2 scenario -> the network's input contract, in the frame of one agent at its current step.

The paper's AV2 setting: 50 history steps (t = 0..49, 5 s at 10 Hz), 60 future steps, scene radius
150 m, lanes resampled to 20 points. Agent and map selection follow the published preprocessing, so
that converted checkpoints of the authors see the inputs they were trained on:
- agents: observed at the current step and closer than the radius to the centre agent; agents whose
  current position is farther than 5 m from every lane point are dropped as outliers (the centre,
  focal and scored agents are always kept);
- map: lane segments with at least one centerline point inside the square |x|, |y| < radius of the
  centre frame; points outside it are invalid and zeroed; token keypoint = mean of the two middle
  points, heading = direction between them.
Everything is computed in float64 in global coordinates and cast to float32 after the frame change.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Literal, Optional, Tuple

import numpy as np

from polaris_planner.av2.polylines import crosswalk_outlines, lane_centerlines
from polaris_planner.av2.reader import Av2Scenario, TrackCategory
from polaris_planner.contract import AgentType, MapElementType, PolarisSample, empty_sample
from polaris_planner.geometry.polar import heading_to_local, rotate_vectors, to_local_frame
from polaris_planner.time_sampling import AV2_FUTURE, AV2_HISTORY

# AV2 object types (data schema) onto the contract's four actor types. Buses drive like vehicles;
# motorcyclists share the cyclists' two-wheeler dynamics; static, background, construction and
# riderless-bicycle tracks do not move on their own and share OTHER with unknown objects.
OBJECT_TYPE_TO_AGENT_TYPE: Dict[str, AgentType] = {
    "vehicle": AgentType.VEHICLE,
    "bus": AgentType.VEHICLE,
    "pedestrian": AgentType.PEDESTRIAN,
    "cyclist": AgentType.CYCLIST,
    "motorcyclist": AgentType.CYCLIST,
    "static": AgentType.OTHER,
    "background": AgentType.OTHER,
    "construction": AgentType.OTHER,
    "riderless_bicycle": AgentType.OTHER,
    "unknown": AgentType.OTHER,
}

# The authors' lane-type embedding indices (used with map_typing="av2_lane_type").
AV2_LANE_TYPE_INDEX: Dict[str, int] = {"VEHICLE": 0, "BIKE": 1, "BUS": 2}

MapTyping = Literal["element", "av2_lane_type"]
VelocityFrame = Literal["local", "global"]


@dataclass(frozen=True)
class Av2FeatureConfig:
    """Feature settings; defaults are the paper's AV2 configuration.

    map_typing: "element" fills `map_type` with the contract's meaning (LANE outside intersections,
    LANE_CONNECTOR inside, CROSSWALK for pedestrian crossings). "av2_lane_type" reproduces the
    published code instead: indices 0/1/2 = VEHICLE/BIKE/BUS lanes and no crosswalks; use it only
    with checkpoints converted from the authors (their type embedding was trained on that meaning).
    velocity_frame: "local" rotates AV2's velocities into the centre frame (the contract's meaning);
    "global" leaves them in map axes, as the published preprocessing did (again: converted
    checkpoints only). `published()` sets both.
    """

    current_step: int = AV2_HISTORY.num_steps - 1  # 49
    history_steps: int = AV2_HISTORY.num_steps
    future_steps: int = AV2_FUTURE.num_steps
    radius_m: float = 150.0
    lane_points: int = 20
    map_typing: MapTyping = "element"
    velocity_frame: VelocityFrame = "local"
    max_lane_distance_m: Optional[float] = 5.0  # outlier filter; None keeps every agent in range
    max_agents: Optional[int] = None  # None: all agents in range (the paper); else nearest first
    # Agent types whose futures supervise the other-agent head (the authors skip OTHER); the centre,
    # focal and scored agents are always supervised where observed.
    supervised_types: Tuple[AgentType, ...] = (AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.CYCLIST)

    def __post_init__(self) -> None:
        if self.history_steps < 1 or self.history_steps > self.current_step + 1:
            raise ValueError(f"history_steps must be in [1, current_step + 1], got {self.history_steps}")
        if self.future_steps < 1:
            raise ValueError(f"future_steps must be positive, got {self.future_steps}")
        if self.radius_m <= 0:
            raise ValueError(f"radius_m must be positive, got {self.radius_m}")
        if self.lane_points < 2:
            raise ValueError(f"lane_points must be at least 2, got {self.lane_points}")
        if self.map_typing not in ("element", "av2_lane_type"):
            raise ValueError(f"map_typing must be 'element' or 'av2_lane_type', got {self.map_typing!r}")
        if self.velocity_frame not in ("local", "global"):
            raise ValueError(f"velocity_frame must be 'local' or 'global', got {self.velocity_frame!r}")
        if self.max_agents is not None and self.max_agents < 1:
            raise ValueError(f"max_agents must be positive or None, got {self.max_agents}")

    @property
    def history_length(self) -> int:
        """The contract's T (history steps including the current one), as the Lightning module asks."""
        return self.history_steps

    @classmethod
    def published(cls, **overrides) -> "Av2FeatureConfig":
        """The inputs the authors' released checkpoints were trained on (see the class doc)."""
        return cls(**{"map_typing": "av2_lane_type", "velocity_frame": "global", **overrides})


@dataclass
class Av2SampleMeta:
    """What a sample needs to go back to the challenge: ids and the frame (global float64)."""

    scenario_id: str
    city: str
    focal_track_id: str
    center_track_id: str  # the agent whose frame this is (agent index 0)
    track_ids: List[str]  # per agent row of the sample
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (x, y, heading) of the frame

    def to_dict(self) -> Dict[str, object]:
        return {
            "scenario_id": self.scenario_id,
            "city": self.city,
            "focal_track_id": self.focal_track_id,
            "center_track_id": self.center_track_id,
            "track_ids": list(self.track_ids),
            "origin": [float(v) for v in self.origin],
        }

    @classmethod
    def from_dict(cls, values: Dict[str, object]) -> "Av2SampleMeta":
        return cls(
            scenario_id=str(values["scenario_id"]),
            city=str(values["city"]),
            focal_track_id=str(values["focal_track_id"]),
            center_track_id=str(values["center_track_id"]),
            track_ids=[str(t) for t in values["track_ids"]],  # type: ignore[union-attr]
            origin=np.asarray(values["origin"], dtype=np.float64),
        )


def agent_type_of(object_type: str) -> AgentType:
    try:
        return OBJECT_TYPE_TO_AGENT_TYPE[object_type]
    except KeyError:
        raise ValueError(f"unknown AV2 object_type {object_type!r}") from None


def scored_track_ids(scenario: Av2Scenario) -> List[str]:
    """Focal and scored tracks: the actors of the multi-agent challenge (focal first)."""
    categories = scenario.tracks.categories
    scored = [
        t for t, c in zip(scenario.tracks.track_ids, categories)
        if c == TrackCategory.SCORED_TRACK and t != scenario.focal_track_id
    ]
    return [scenario.focal_track_id] + scored


def build_sample(
    scenario: Av2Scenario, config: Av2FeatureConfig = Av2FeatureConfig(), center_track_id: Optional[str] = None,
) -> Tuple[PolarisSample, Av2SampleMeta]:
    """Contract sample in the frame of `center_track_id` (default: the focal track) at the current step."""
    center_id = scenario.focal_track_id if center_track_id is None else center_track_id
    tracks = scenario.tracks
    step = config.current_step
    if step + 1 > scenario.num_steps:
        raise ValueError(f"scenario {scenario.scenario_id} has {scenario.num_steps} steps, current step is {step}")
    center = tracks.index(center_id)
    if not tracks.valid[center, step]:
        raise ValueError(f"track {center_id!r} of scenario {scenario.scenario_id} is not observed at step {step}")
    origin = np.array([*tracks.position[center, step], tracks.heading[center, step]], dtype=np.float64)

    map_xy, map_valid, map_types = _map_elements(scenario, config, origin)
    agents = _select_agents(scenario, config, center, origin, map_xy, map_valid, map_types)

    sample = empty_sample(len(agents), len(map_types), config.history_steps, config.future_steps, config.lane_points)
    _fill_agents(sample, scenario, config, agents, origin)
    _fill_map(sample, map_xy, map_valid, map_types)
    meta = Av2SampleMeta(
        scenario_id=scenario.scenario_id,
        city=scenario.city,
        focal_track_id=scenario.focal_track_id,
        center_track_id=center_id,
        track_ids=[tracks.track_ids[i] for i in agents],
        origin=origin,
    )
    return sample, meta


def _map_elements(
    scenario: Av2Scenario, config: Av2FeatureConfig, origin: np.ndarray,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local (M, P, 2) float64 points (unmasked), (M, P) in-range flags and (M,) types of kept elements."""
    lanes = scenario.map.lane_segments
    points = [lane_centerlines(lanes, config.lane_points)]
    if config.map_typing == "element":
        types = [int(MapElementType.LANE_CONNECTOR if lane.is_intersection else MapElementType.LANE) for lane in lanes]
        crossings = scenario.map.pedestrian_crossings
        points.append(crosswalk_outlines(crossings, config.lane_points))
        types += [int(MapElementType.CROSSWALK)] * len(crossings)
    else:
        try:
            types = [AV2_LANE_TYPE_INDEX[lane.lane_type] for lane in lanes]
        except KeyError as error:
            raise ValueError(f"scenario {scenario.scenario_id}: unknown lane_type {error.args[0]!r}") from None
    local = to_local_frame(np.concatenate(points, axis=0), origin)
    in_range = np.all(np.abs(local) < config.radius_m, axis=-1)
    kept = in_range.any(axis=-1)
    return local[kept], in_range[kept], np.asarray(types, dtype=np.int64)[kept]


def _select_agents(
    scenario: Av2Scenario, config: Av2FeatureConfig, center: int, origin: np.ndarray,
    map_xy: np.ndarray, map_valid: np.ndarray, map_types: np.ndarray,
) -> List[int]:
    """Track rows of the sample's agents: the centre first, then the others in file order."""
    tracks = scenario.tracks
    step = config.current_step
    current = tracks.position[:, step]
    distance = np.linalg.norm(current - origin[:2], axis=-1)
    candidate = tracks.valid[:, step] & (distance < config.radius_m)
    always = (tracks.categories == TrackCategory.SCORED_TRACK) | (tracks.categories == TrackCategory.FOCAL_TRACK)
    if config.max_lane_distance_m is not None:
        lane_rows = map_types != int(MapElementType.CROSSWALK) if config.map_typing == "element" else slice(None)
        lane_points = map_xy[lane_rows][map_valid[lane_rows]]
        local_current = to_local_frame(current, origin)
        if len(lane_points):
            nearest = np.min(np.linalg.norm(local_current[:, None] - lane_points[None], axis=-1), axis=1)
        else:
            nearest = np.full(len(current), np.inf)
        candidate &= (nearest < config.max_lane_distance_m) | always
    candidate[center] = False
    others = np.flatnonzero(candidate)
    if config.max_agents is not None and len(others) > config.max_agents - 1:
        nearest_first = others[np.argsort(distance[others], kind="stable")][: config.max_agents - 1]
        others = np.sort(nearest_first)
    return [center] + [int(i) for i in others]


def _fill_agents(
    sample: PolarisSample, scenario: Av2Scenario, config: Av2FeatureConfig, agents: List[int], origin: np.ndarray,
) -> None:
    tracks = scenario.tracks
    rows = np.asarray(agents)
    step = config.current_step
    history = np.arange(step - config.history_steps + 1, step + 1)
    future = np.arange(step + 1, step + 1 + config.future_steps)
    future_in_log = future < scenario.num_steps
    future = np.where(future_in_log, future, 0)

    hist_valid = tracks.valid[rows][:, history]
    hist_xy = to_local_frame(tracks.position[rows][:, history], origin)
    hist_heading = heading_to_local(tracks.heading[rows][:, history], float(origin[2]))
    hist_velocity = tracks.velocity[rows][:, history]
    if config.velocity_frame == "local":
        hist_velocity = rotate_vectors(hist_velocity, -float(origin[2]))
    sample.agent_history_xy[:] = np.where(hist_valid[..., None], hist_xy, 0.0)
    sample.agent_history_heading[:] = np.where(hist_valid, hist_heading, 0.0)
    sample.agent_history_velocity[:] = np.where(hist_valid[..., None], hist_velocity, 0.0)
    sample.agent_history_valid[:] = hist_valid

    types = np.array([agent_type_of(tracks.object_types[i]) for i in rows], dtype=np.int64)
    sample.agent_type[:] = types
    sample.agent_keypoint_xy[:] = hist_xy[:, -1]
    sample.agent_keypoint_heading[:] = hist_heading[:, -1]
    sample.agent_valid[:] = True
    categories = tracks.categories[rows]
    scored = (categories == TrackCategory.SCORED_TRACK) | (categories == TrackCategory.FOCAL_TRACK)
    sample.agent_scored[:] = scored

    supervised = np.isin(types, [int(t) for t in config.supervised_types]) | scored
    supervised[0] = True
    fut_valid = tracks.valid[rows][:, future] & future_in_log[None] & supervised[:, None]
    fut_xy = to_local_frame(tracks.position[rows][:, future], origin)
    fut_heading = heading_to_local(tracks.heading[rows][:, future], float(origin[2]))
    sample.target_xy[:] = np.where(fut_valid[..., None], fut_xy, 0.0)
    sample.target_heading[:] = np.where(fut_valid, fut_heading, 0.0)
    sample.target_valid[:] = fut_valid


def _fill_map(sample: PolarisSample, map_xy: np.ndarray, map_valid: np.ndarray, map_types: np.ndarray) -> None:
    count = map_xy.shape[1]
    mid_a, mid_b = map_xy[:, count // 2 - 1], map_xy[:, count // 2]
    sample.map_points_xy[:] = np.where(map_valid[..., None], map_xy, 0.0)
    sample.map_points_valid[:] = map_valid
    sample.map_type[:] = map_types
    sample.map_keypoint_xy[:] = 0.5 * (mid_a + mid_b)
    direction = mid_b - mid_a
    sample.map_keypoint_heading[:] = np.arctan2(direction[:, 1], direction[:, 0])
    sample.map_valid[:] = True
