"""Map objects of a synthetic map: lanes, lane connectors, roadblocks (and connectors), polygons.

Each object keeps a reference to its `PolarisMap` (typed as the devkit's `AbstractMap`, so that this
module does not import the map that imports it) and resolves graph links (incoming/outgoing edges,
parents, stop lines) through it by id, so objects are created once per map and links never copy data.
Pickling an object pickles its map (which pickles as a small recipe) plus the object's layer and id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, List, Optional, Tuple

import numpy as np
from nuplan.common.actor_state.state_representation import Point2D
from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.common.maps.abstract_map_objects import (
    Intersection,
    Lane,
    LaneConnector,
    LaneGraphEdgeMapObject,
    PolygonMapObject,
    PolylineMapObject,
    RoadBlockGraphEdgeMapObject,
    StopLine,
)
from nuplan.common.maps.maps_datatypes import IntersectionType, LaneConnectorType, SemanticMapLayer, StopLineType
from shapely.geometry import Point, Polygon

from polaris_planner.nuplan.map.polyline import PolarisPolyline
from polaris_planner.scene import schema


@dataclass(frozen=True)
class TurnSettings:
    """Heading change thresholds that classify a lane connector's turn."""

    straight_max_rad: float = math.radians(30.0)
    uturn_min_rad: float = math.radians(150.0)


DEFAULT_TURN_SETTINGS = TurnSettings()


def ring_polygon(points: np.ndarray, object_id: str) -> Polygon:
    """A valid shapely polygon from an open ring (self-touching rings are repaired by buffer(0))."""
    polygon = Polygon(np.asarray(points, dtype=np.float64)[:, :2])
    if not polygon.is_valid:
        polygon = polygon.buffer(0)
    if polygon.is_empty or polygon.geom_type != "Polygon":
        raise ValueError(f"map object {object_id!r}: its outline does not form a single polygon")
    return polygon


def _lookup(map_api: AbstractMap, layer: SemanticMapLayer, object_id: str) -> Any:
    """Unpickling helper: the object with this id in the (unpickled) map."""
    return map_api.get_map_object(object_id, layer)


class _MapMember:
    """Pickles as (map, layer, id) so an object and its map stay one graph after unpickling."""

    id: str
    _map: AbstractMap
    _layer: SemanticMapLayer

    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...]]:
        return _lookup, (self._map, self._layer, self.id)


class _LaneEdge(_MapMember):
    """What lanes and lane connectors share; `Lane`/`LaneConnector` subclasses add the rest."""

    def _init_edge(self, lane: schema.Lane, map_api: AbstractMap, layer: SemanticMapLayer) -> None:
        self._lane = lane
        self._map = map_api
        self._layer = layer

    @cached_property
    def incoming_edges(self) -> List[LaneGraphEdgeMapObject]:
        return [self._map.lane_edge(other) for other in self._lane.predecessors]

    @cached_property
    def outgoing_edges(self) -> List[LaneGraphEdgeMapObject]:
        return [self._map.lane_edge(other) for other in self._lane.successors]

    @cached_property
    def parallel_edges(self) -> List[LaneGraphEdgeMapObject]:
        """The edges of the same roadblock, this one included."""
        return list(self._map.block(self._lane.roadblock_id).interior_edges)

    @cached_property
    def baseline_path(self) -> PolylineMapObject:
        return PolarisPolyline(f"{self.id}_baseline", self._lane.centerline)

    @cached_property
    def left_boundary(self) -> PolylineMapObject:
        return PolarisPolyline(self._map.boundary_id(self.id, "left"), self._lane.left_boundary)

    @cached_property
    def right_boundary(self) -> PolylineMapObject:
        return PolarisPolyline(self._map.boundary_id(self.id, "right"), self._lane.right_boundary)

    @property
    def speed_limit_mps(self) -> Optional[float]:
        return None if self._lane.speed_limit is None else float(self._lane.speed_limit)

    def get_roadblock_id(self) -> str:
        return self._lane.roadblock_id

    def parent(self) -> RoadBlockGraphEdgeMapObject:
        return self._map.block(self._lane.roadblock_id)

    def has_traffic_lights(self) -> bool:
        return bool(self._lane.traffic_light_controlled)

    @cached_property
    def stop_lines(self) -> List[StopLine]:
        """The stop lines governing this edge: those crossing its baseline, else the one nearest its start
        (the devkit's rule for lane connectors)."""
        candidates = self._map.stop_lines_of(self.id)
        if not candidates:
            return []
        baseline = self.baseline_path.linestring
        crossing = [line for line in candidates if line.polygon.intersects(baseline)]
        if crossing:
            return crossing
        start = Point(baseline.coords[0])
        return [min(candidates, key=lambda line: start.distance(line.polygon))]

    @cached_property
    def polygon(self) -> Polygon:
        outline = np.concatenate([self._lane.left_boundary, self._lane.right_boundary[::-1]])
        return ring_polygon(outline, self.id)

    def _position_in_roadblock(self, other: LaneGraphEdgeMapObject) -> Tuple[int, int]:
        if self.get_roadblock_id() != other.get_roadblock_id():
            raise AssertionError(f"lanes {self.id} and {other.id} are not in the same roadblock")
        order = self._map.block(self._lane.roadblock_id).lane_order
        return order.index(self.id), order.index(other.id)

    def is_left_of(self, other: LaneGraphEdgeMapObject) -> bool:
        mine, theirs = self._position_in_roadblock(other)
        return mine < theirs

    def is_right_of(self, other: LaneGraphEdgeMapObject) -> bool:
        mine, theirs = self._position_in_roadblock(other)
        return mine > theirs

    def get_width_left_right(self, point: Point2D, include_outside: bool = False) -> Tuple[float, float]:
        """Distances from the baseline pose nearest `point` to the left and right boundaries."""
        baseline = self.baseline_path
        arc_length = baseline.get_nearest_arc_length_from_position(point)
        at_an_end = arc_length <= 0.0 or arc_length >= baseline.length
        if at_an_end and not include_outside and not self.contains_point(point):
            raise ValueError(f"point ({point.x:.2f}, {point.y:.2f}) cannot be projected onto lane {self.id}")
        anchor = baseline.linestring.interpolate(arc_length)
        return (
            float(anchor.distance(self.left_boundary.linestring)),
            float(anchor.distance(self.right_boundary.linestring)),
        )

    def oriented_distance(self, point: Point2D) -> float:
        """Distance to the baseline, positive when `point` is left of the driving direction."""
        pose = self.baseline_path.get_nearest_pose_from_position(point)
        dx, dy = point.x - pose.x, point.y - pose.y
        side = math.cos(pose.heading) * dy - math.sin(pose.heading) * dx
        return math.copysign(math.hypot(dx, dy), side)


class PolarisLane(_LaneEdge, Lane):
    """A lane (not inside an intersection)."""

    def __init__(self, lane: schema.Lane, map_api: AbstractMap):
        Lane.__init__(self, lane.id)
        self._init_edge(lane, map_api, SemanticMapLayer.LANE)

    @cached_property
    def adjacent_edges(self) -> Tuple[Optional[LaneGraphEdgeMapObject], Optional[LaneGraphEdgeMapObject]]:
        """(left, right) neighbours within the same roadblock, None where there is none."""
        order = self._map.block(self._lane.roadblock_id).lane_order
        position = order.index(self.id)
        left = self._map.lane_edge(order[position - 1]) if position > 0 else None
        right = self._map.lane_edge(order[position + 1]) if position + 1 < len(order) else None
        return left, right

    def index(self) -> int:
        """1-based position in the roadblock, counted from the left."""
        return self._map.block(self._lane.roadblock_id).lane_order.index(self.id) + 1


class PolarisLaneConnector(_LaneEdge, LaneConnector):
    """A lane connector through an intersection."""

    def __init__(self, lane: schema.Lane, map_api: AbstractMap, turns: TurnSettings = DEFAULT_TURN_SETTINGS):
        LaneConnector.__init__(self, lane.id)
        self._init_edge(lane, map_api, SemanticMapLayer.LANE_CONNECTOR)
        self._turns = turns

    @property
    def turn_type(self) -> LaneConnectorType:
        """From the heading change between the first and last baseline segment."""
        points = self.baseline_path.discrete_path
        change = math.remainder(points[-1].heading - points[0].heading, math.tau)
        if abs(change) <= self._turns.straight_max_rad:
            return LaneConnectorType.STRAIGHT
        if abs(change) >= self._turns.uturn_min_rad:
            return LaneConnectorType.UTURN
        return LaneConnectorType.LEFT if change > 0 else LaneConnectorType.RIGHT


class PolarisRoadBlock(_MapMember, RoadBlockGraphEdgeMapObject):
    """A roadblock: side-by-side lanes driven in one direction."""

    def __init__(self, block: schema.RoadBlock, map_api: AbstractMap):
        super().__init__(block.id)
        self._block = block
        self._map = map_api
        self._layer = SemanticMapLayer.ROADBLOCK_CONNECTOR if block.is_connector else SemanticMapLayer.ROADBLOCK

    @property
    def lane_order(self) -> List[str]:
        """Interior lane ids, left to right."""
        return self._block.lane_ids

    @cached_property
    def incoming_edges(self) -> List[RoadBlockGraphEdgeMapObject]:
        return [self._map.block(other) for other in self._block.predecessors]

    @cached_property
    def outgoing_edges(self) -> List[RoadBlockGraphEdgeMapObject]:
        return [self._map.block(other) for other in self._block.successors]

    @cached_property
    def parallel_edges(self) -> List[RoadBlockGraphEdgeMapObject]:
        """Roadblocks joining the same incoming and outgoing roadblocks (alternatives), this one included."""
        mine = (set(self._block.predecessors), set(self._block.successors))
        return [
            other
            for other in self._map.blocks()
            if other.is_connector == self.is_connector
            and (set(other._block.predecessors), set(other._block.successors)) == mine
        ]

    @property
    def is_connector(self) -> bool:
        return bool(self._block.is_connector)

    @cached_property
    def interior_edges(self) -> List[LaneGraphEdgeMapObject]:
        return [self._map.lane_edge(lane_id) for lane_id in self._block.lane_ids]

    @cached_property
    def polygon(self) -> Polygon:
        return ring_polygon(self._block.polygon, self.id)

    @cached_property
    def children_stop_lines(self) -> List[StopLine]:
        seen: dict = {}
        for lane_id in self._block.lane_ids:
            for line in self._map.stop_lines_of(lane_id):
                seen.setdefault(line.id, line)
        return list(seen.values())

    def intersection(self) -> Optional[Intersection]:
        """The intersection a roadblock connector lies in (None for roadblocks)."""
        if not self.is_connector:
            return None
        return self._map.intersection_containing(self.polygon.representative_point())


class PolarisRoadBlockConnector(PolarisRoadBlock):
    """A roadblock connector: the connectors through an intersection between two roadblocks."""


class PolarisPolygon(_MapMember, PolygonMapObject):
    """A plain polygon layer object: crosswalk, car park, walkway, pick-up/drop-off, drivable area."""

    def __init__(self, area: schema.PolygonArea, map_api: AbstractMap, layer: SemanticMapLayer):
        super().__init__(area.id)
        self._area = area
        self._map = map_api
        self._layer = layer

    @cached_property
    def polygon(self) -> Polygon:
        return ring_polygon(self._area.polygon, self.id)

    @property
    def lane_ids(self) -> List[str]:
        """Lanes or connectors this area is linked to (e.g. the lanes a crosswalk crosses)."""
        return list(self._area.lane_ids)


class PolarisStopLine(_MapMember, StopLine):
    """A stop line; TRAFFIC_LIGHT when a governed lane is light-controlled, else UNKNOWN."""

    def __init__(self, area: schema.PolygonArea, map_api: AbstractMap, line_type: StopLineType):
        StopLine.__init__(self, area.id, line_type)
        self._area = area
        self._map = map_api
        self._layer = SemanticMapLayer.STOP_LINE

    @cached_property
    def polygon(self) -> Polygon:
        return ring_polygon(self._area.polygon, self.id)

    @property
    def lane_ids(self) -> List[str]:
        return list(self._area.lane_ids)

    @property
    def intersection_from(self) -> Optional[Intersection]:
        """The intersection nearest this stop line (None when the map has none)."""
        return self._map.nearest_intersection(self.polygon.centroid)

    @property
    def layer_type(self) -> StopLineType:
        return self.stop_line_type

    @property
    def parent(self) -> Optional[RoadBlockGraphEdgeMapObject]:
        """The roadblock (connector) of the first lane this stop line governs."""
        if not self._area.lane_ids:
            return None
        return self._map.lane_edge(self._area.lane_ids[0]).parent()


class PolarisIntersection(_MapMember, Intersection):
    """An intersection polygon with the roadblock connectors inside it (TRAFFIC_LIGHT when signaled)."""

    def __init__(self, area: schema.PolygonArea, map_api: AbstractMap, signaled: bool):
        Intersection.__init__(self, area.id, IntersectionType.TRAFFIC_LIGHT if signaled else IntersectionType.DEFAULT)
        self._area = area
        self._map = map_api
        self._layer = SemanticMapLayer.INTERSECTION
        self._signaled = signaled

    @cached_property
    def polygon(self) -> Polygon:
        return ring_polygon(self._area.polygon, self.id)

    @cached_property
    def interior_edges(self) -> List[RoadBlockGraphEdgeMapObject]:
        return [
            block
            for block in self._map.blocks()
            if block.is_connector and self.polygon.contains(block.polygon.representative_point())
        ]

    @cached_property
    def incoming_edges(self) -> List[Lane]:
        """Lanes (outside the intersection) that lead into one of its connectors."""
        found: dict = {}
        for block in self.interior_edges:
            for connector in block.interior_edges:
                for lane in connector.incoming_edges:
                    if isinstance(lane, Lane):
                        found.setdefault(lane.id, lane)
        return list(found.values())

    @property
    def is_signaled(self) -> bool:
        return self._signaled
