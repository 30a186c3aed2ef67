"""Route repair: make the mission's roadblock list a connected path that starts where the ego is.

nuPlan routes are recorded per log and are often broken: consecutive roadblocks that are not linked
in the roadblock graph, ids the map does not know, duplicates, or a route that starts one block
ahead of the ego. The network only sees `map_on_route` flags, so a hole in the route is a hole in what
it is told to follow. The repair (the approach peer planners use, implemented here on our own terms):
1. drop duplicates and ids the map does not know;
2. bridge consecutive roadblocks that are not linked by a breadth-first search forward through the
   roadblock graph (bounded depth);
3. when the ego's current roadblock is not on the route, search forward from it to one of the first
   route blocks and splice the path in; failing that, simply prepend the current block.
The search runs on a small `RoadblockGraph` protocol, so it is tested without the devkit.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Optional, Protocol, Sequence, Set, Tuple

import numpy as np

from polaris_planner.contract import MapElementType
from polaris_planner.features.map_element import MapElement
from polaris_planner.geometry.polar import wrap_angle

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RouteRepairConfig:
    """Search bounds and the matching of the ego to a roadblock (all values are ours)."""

    max_search_depth: int = 12  # roadblocks a bridging path may pass through
    start_search_blocks: int = 3  # the ego's block may join the route at one of its first N blocks
    max_match_distance: float = 4.0  # m from the ego's rear axle to a lane centerline
    max_heading_error: float = np.pi / 3  # rad between the ego and the lane direction


class RoadblockGraph(Protocol):
    """What the repair needs to know about the map's roadblocks and roadblock connectors."""

    def exists(self, roadblock_id: str) -> bool: ...

    def successors(self, roadblock_id: str) -> Sequence[str]: ...


@dataclass
class RepairedRoute:
    """The repaired route and what was done to it (for the log and the tests)."""

    roadblock_ids: Tuple[str, ...]
    dropped: List[str] = field(default_factory=list)  # duplicates and ids unknown to the map
    bridged: List[str] = field(default_factory=list)  # inserted between consecutive blocks
    unbridged: List[Tuple[str, str]] = field(default_factory=list)  # gaps no path was found for
    start: List[str] = field(default_factory=list)  # prepended ahead of the original route

    @property
    def changed(self) -> bool:
        return bool(self.dropped or self.bridged or self.start)


def shortest_path(graph: RoadblockGraph, source: str, targets: Set[str], max_depth: int) -> Optional[List[str]]:
    """Fewest-blocks forward path [source, ..., target] to any of `targets`, at most `max_depth` edges."""
    if source in targets:
        return [source]
    parent: Dict[str, Optional[str]] = {source: None}
    frontier = deque([(source, 0)])
    while frontier:
        node, depth = frontier.popleft()
        if depth >= max_depth:
            continue
        for succ in graph.successors(node):
            if succ in parent:
                continue
            parent[succ] = node
            if succ in targets:
                path = [succ]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])  # type: ignore[arg-type]
                return path[::-1]
            frontier.append((succ, depth + 1))
    return None


def repair_route(route: Iterable[str], graph: RoadblockGraph, current_roadblock: Optional[str],
                 config: RouteRepairConfig = RouteRepairConfig()) -> RepairedRoute:
    """The repaired route; `current_roadblock` is the ego's block (None when it is on no lane)."""
    result = RepairedRoute(roadblock_ids=())
    known: List[str] = []
    for roadblock_id in (str(r) for r in route):
        if roadblock_id in known or not graph.exists(roadblock_id):
            result.dropped.append(roadblock_id)
        else:
            known.append(roadblock_id)
    repaired: List[str] = known[:1]
    for previous, following in zip(known, known[1:]):
        if following not in graph.successors(previous):
            path = shortest_path(graph, previous, {following}, config.max_search_depth)
            if path is None:
                result.unbridged.append((previous, following))
            else:
                middle = [block for block in path[1:-1] if block not in repaired and block not in known]
                repaired += middle
                result.bridged += middle
        repaired.append(following)
    if current_roadblock is not None and current_roadblock not in repaired:
        heads = set(repaired[: config.start_search_blocks])
        path = shortest_path(graph, current_roadblock, heads, config.max_search_depth) if heads else None
        if path is None:
            result.start = [current_roadblock]
        else:
            result.start = path[:-1]
            repaired = repaired[repaired.index(path[-1]):]
        repaired = [block for block in result.start if block not in repaired] + repaired
    result.roadblock_ids = tuple(repaired)
    return result


def current_roadblock(elements: Sequence[MapElement], pose: np.ndarray, route: Sequence[str],
                      config: RouteRepairConfig = RouteRepairConfig()) -> Optional[str]:
    """The roadblock of the lane or lane connector under the ego (rear-axle `pose` x, y, heading).

    Candidates are centerlines within `max_match_distance` whose direction at the nearest point is within
    `max_heading_error` of the ego's heading; blocks already on the route win, then the nearest.
    """
    best: Optional[Tuple[bool, float, str]] = None
    on_route = set(route)
    for element in elements:
        if element.element_type == MapElementType.CROSSWALK or element.roadblock_id is None:
            continue
        distance, heading = _nearest_on_polyline(element.points, pose[:2])
        if distance > config.max_match_distance or abs(wrap_angle(heading - pose[2])) > config.max_heading_error:
            continue
        key = (element.roadblock_id not in on_route, distance, element.roadblock_id)
        if best is None or key < best:
            best = key
    return None if best is None else best[2]


def _nearest_on_polyline(points: np.ndarray, xy: np.ndarray) -> Tuple[float, float]:
    """Distance from `xy` to the polyline and the polyline's direction at the nearest point."""
    starts, vectors = points[:-1], np.diff(points, axis=0)
    lengths_sq = np.einsum("sd,sd->s", vectors, vectors)
    t = np.clip(np.einsum("sd,sd->s", xy - starts, vectors) / np.maximum(lengths_sq, 1e-12), 0.0, 1.0)
    distances = np.linalg.norm(starts + t[:, None] * vectors - xy, axis=1)
    distances[lengths_sq < 1e-12] = np.inf  # repeated points have no direction
    nearest = int(np.argmin(distances))
    return float(distances[nearest]), float(np.arctan2(vectors[nearest, 1], vectors[nearest, 0]))
