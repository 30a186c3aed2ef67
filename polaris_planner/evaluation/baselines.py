"""Rule baselines every learned result is compared with: constant velocity and lane following.

Both return ONE ego-frame future (positions (F, 2), headings (F,)) at the contract's future steps, the
same frame and timing as the network's targets, so they are scored by the very same metric code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, List, Optional, Sequence, Set, Tuple

import numpy as np

from polaris_planner.contract import MapElementType, PolarisSample
from polaris_planner.features.map_element import MapElement
from polaris_planner.features.snapshot import SceneSnapshot, SnapshotMap
from polaris_planner.geometry.polar import pose_to_local, wrap_angle
from polaris_planner.time_sampling import DT

Trajectory = Tuple[np.ndarray, np.ndarray]  # (F, 2) ego-frame positions, (F,) ego-frame headings


def future_times(num_steps: int, dt: float) -> np.ndarray:
    """(F,) times of the future steps: the first one `dt` after the current step."""
    return np.arange(1, num_steps + 1, dtype=np.float64) * dt


def current_ego_velocity(sample: PolarisSample, dt: float) -> np.ndarray:
    """Ego velocity (2,) in the ego frame at the current step; from the last two positions when the
    velocity field is not observed."""
    valid = sample.agent_history_valid[0]
    if valid[-1] and np.all(np.isfinite(sample.agent_history_velocity[0, -1])):
        return sample.agent_history_velocity[0, -1].astype(np.float64)
    if valid.shape[0] >= 2 and valid[-1] and valid[-2]:
        return (sample.agent_history_xy[0, -1] - sample.agent_history_xy[0, -2]).astype(np.float64) / dt
    return np.zeros(2)


def constant_velocity(sample: PolarisSample, dt: float = DT) -> Trajectory:
    """The ego keeps its current velocity vector and heading (the ego sits at the origin, heading 0)."""
    num_steps = sample.target_xy.shape[1]
    velocity = current_ego_velocity(sample, dt)
    start = sample.agent_history_xy[0, -1].astype(np.float64)
    xy = start + future_times(num_steps, dt)[:, None] * velocity[None, :]
    heading = np.full(num_steps, float(sample.agent_history_heading[0, -1]))
    return xy, heading


@dataclass(frozen=True)
class LaneFollowingConfig:
    """How the baseline picks its lane and path.

    A lane is chosen by lateral distance plus a penalty per radian of heading difference (so a lane of
    the opposite direction next to the ego is never taken); lanes more than `max_heading_difference_rad`
    off are not candidates. The snapshot map is a flat list of polylines, so successors are found
    geometrically: a lane whose first point lies within `successor_gap_m` of another's last point
    continues it. Successors on the route are preferred, straighter ones first; the path ends after
    `max_successors` lanes and is then extended straight.
    """

    heading_penalty_m_per_rad: float = 4.0
    max_heading_difference_rad: float = math.pi / 2
    successor_gap_m: float = 0.5
    max_successors: int = 50


@dataclass(frozen=True)
class CenterLane:
    """A drivable centerline of the lane graph (lane or lane connector)."""

    id: str
    centerline: np.ndarray  # (K, 2) global, driving direction, positive length
    roadblock_id: Optional[str]
    successors: Tuple[int, ...]  # indices into the graph's lane list


def _cumulative_length(polyline: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])


def _direction(polyline: np.ndarray, at_end: bool) -> float:
    seg = polyline[-1] - polyline[-2] if at_end else polyline[1] - polyline[0]
    return math.atan2(seg[1], seg[0])


class LaneGraph:
    """Lanes of one map with geometric successors; build once per map and reuse across snapshots."""

    def __init__(self, elements: Sequence[MapElement], config: LaneFollowingConfig = LaneFollowingConfig()) -> None:
        drivable = (MapElementType.LANE, MapElementType.LANE_CONNECTOR)
        lines, meta = [], []
        for element in elements:
            if element.element_type not in drivable:
                continue
            line = np.asarray(element.points, dtype=np.float64)
            line = line[np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-9])]
            if len(line) >= 2:
                lines.append(line)
                meta.append((element.id, element.roadblock_id))
        starts = np.array([line[0] for line in lines]).reshape(-1, 2)
        ends = np.array([line[-1] for line in lines]).reshape(-1, 2)
        gaps = np.linalg.norm(ends[:, None, :] - starts[None, :, :], axis=-1) if lines else np.zeros((0, 0))
        self.lanes: List[CenterLane] = []
        for i, (line, (lane_id, block)) in enumerate(zip(lines, meta)):
            following = [j for j in np.flatnonzero(gaps[i] <= config.successor_gap_m) if j != i]
            turn = [abs(float(wrap_angle(np.float64(_direction(lines[j], False) - _direction(line, True)))))
                    for j in following]
            ordered = tuple(int(following[k]) for k in np.argsort(turn, kind="stable"))
            self.lanes.append(CenterLane(lane_id, line, block, ordered))
        self.config = config

    @classmethod
    def from_snapshot_map(cls, snapshot_map: SnapshotMap, config: LaneFollowingConfig = LaneFollowingConfig()) -> "LaneGraph":
        return cls(snapshot_map.elements, config)

    def choose(self, ego_pose: np.ndarray, route: Set[str]) -> Optional[Tuple[int, float]]:
        """Index of the lane the ego drives on and the ego's arc length along it; route lanes first."""
        on_route = [i for i, lane in enumerate(self.lanes) if lane.roadblock_id in route]
        return self._closest(on_route, ego_pose) or self._closest(range(len(self.lanes)), ego_pose)

    def _closest(self, candidates: Iterable[int], ego_pose: np.ndarray) -> Optional[Tuple[int, float]]:
        ranked = self.ranked(candidates, ego_pose)
        return None if not ranked else (ranked[0][1], ranked[0][2])

    def ranked(self, candidates: Iterable[int], ego_pose: np.ndarray) -> List[Tuple[float, int, float, float]]:
        """(cost, lane index, the ego's arc length along it, its distance to it) of every candidate lane
        within the heading limit, cheapest first (cost: distance + heading penalty)."""
        ranked = []
        for i in candidates:
            dist, s, heading = _project(self.lanes[i].centerline, ego_pose[:2])
            diff = abs(float(wrap_angle(np.float64(heading - ego_pose[2]))))
            if diff > self.config.max_heading_difference_rad:
                continue
            ranked.append((dist + self.config.heading_penalty_m_per_rad * diff, i, s, dist))
        return sorted(ranked, key=lambda entry: entry[0])

    def path(self, start: int, route: Set[str], min_length: float) -> np.ndarray:
        """Centerline of lane `start` followed by successors (route ones first) until `min_length`."""
        pieces = [self.lanes[start].centerline]
        length = float(_cumulative_length(pieces[0])[-1])
        current, seen = start, {start}
        for _ in range(self.config.max_successors):
            if length >= min_length:
                break
            options = [j for j in self.lanes[current].successors if j not in seen]
            if not options:
                break
            on_route = [j for j in options if self.lanes[j].roadblock_id in route]
            current = (on_route or options)[0]
            seen.add(current)
            line = self.lanes[current].centerline
            pieces.append(line[1:] if np.linalg.norm(line[0] - pieces[-1][-1]) < 1e-9 else line)
            length += float(_cumulative_length(np.concatenate([pieces[-2][-1:], pieces[-1]]))[-1])
        return np.concatenate(pieces)


def _project(polyline: np.ndarray, point: np.ndarray) -> Tuple[float, float, float]:
    """(distance to the polyline, arc length of the closest point, segment heading there)."""
    start, end = polyline[:-1], polyline[1:]
    seg = end - start
    seg_len2 = np.maximum((seg**2).sum(axis=1), 1e-12)
    t = np.clip(((point - start) * seg).sum(axis=1) / seg_len2, 0.0, 1.0)
    closest = start + t[:, None] * seg
    dist = np.linalg.norm(closest - point, axis=1)
    i = int(np.argmin(dist))
    s = _cumulative_length(polyline)[i] + t[i] * math.sqrt(seg_len2[i])
    return float(dist[i]), float(s), math.atan2(seg[i, 1], seg[i, 0])


def _sample_along(path: np.ndarray, distances: np.ndarray) -> Trajectory:
    """Global positions and headings at arc lengths along `path`, straight beyond its end."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    path = path[keep]
    cum = _cumulative_length(path)
    seg = np.diff(path, axis=0)
    seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
    index = np.clip(np.searchsorted(cum, distances, side="right") - 1, 0, len(seg) - 1)
    frac = (distances - cum[index]) / np.maximum(cum[index + 1] - cum[index], 1e-12)
    xy = path[index] + frac[:, None] * seg[index]  # frac > 1 on the last segment extends it straight
    return xy, seg_heading[index]


def lane_following(
    graph: LaneGraph,
    route_roadblock_ids: Sequence[str],
    ego_pose: np.ndarray,
    speed: float,
    num_steps: int,
    dt: float = DT,
) -> Trajectory:
    """The ego keeps its current speed along the centerline of its route lane (global map and pose in,
    ego-frame future out). Off the route, the nearest lane of any roadblock is used; with no usable lane
    it degrades to driving straight ahead at that speed."""
    return along_route(graph, route_roadblock_ids, ego_pose, abs(float(speed)) * future_times(num_steps, dt))


def along_route(graph: LaneGraph, route_roadblock_ids: Sequence[str], ego_pose: np.ndarray,
                distances: np.ndarray) -> Trajectory:
    """Ego-frame positions and headings at `distances` (m, increasing) along the centerline of the
    ego's route lane and its successors, from the ego's projection onto it (the lane choice of
    `lane_following`); straight ahead of the ego where no lane is usable."""
    ego_pose = np.asarray(ego_pose, dtype=np.float64)
    distances = np.asarray(distances, dtype=np.float64)
    route = set(route_roadblock_ids)
    chosen = graph.choose(ego_pose, route)
    if chosen is None:
        xy = np.stack([distances, np.zeros_like(distances)], axis=-1)
        return xy, np.zeros(len(distances))
    return along_lane(graph, chosen[0], chosen[1], route, ego_pose, distances)


def along_lane(graph: LaneGraph, lane: int, s0: float, route: Set[str], ego_pose: np.ndarray,
               distances: np.ndarray) -> Trajectory:
    """`along_route` from arc length `s0` of a given lane of the graph."""
    path = graph.path(lane, route, s0 + float(distances[-1]) + 1.0)
    xy, heading = _sample_along(path, s0 + distances)
    local = pose_to_local(np.concatenate([xy, heading[:, None]], axis=-1), np.asarray(ego_pose, dtype=np.float64))
    return local[:, :2], local[:, 2]


def reach(graph: LaneGraph, lane: int, s0: float, route: Set[str], min_length: float) -> float:
    """How far (m) the lane and its successors (route ones first) go on from arc length `s0`, up to
    about `min_length` (where `LaneGraph.path` stops adding lanes)."""
    return float(_cumulative_length(graph.path(lane, route, s0 + min_length))[-1]) - s0


def lane_following_from_snapshot(
    snapshot: SceneSnapshot, num_steps: int, dt: float = DT, graph: Optional[LaneGraph] = None
) -> Trajectory:
    """`lane_following` at the snapshot's current ego state; pass `graph` to reuse one per map."""
    graph = graph or LaneGraph.from_snapshot_map(snapshot.map)
    speed = float(np.linalg.norm(snapshot.ego.velocity[-1]))
    return lane_following(graph, snapshot.route_roadblock_ids, snapshot.ego.pose[-1], speed, num_steps, dt)
