"""`PolarisMap`: the devkit's AbstractMap over a scenario's vector map (`polaris_planner.scene.schema.MapData`).

Every layer has an STRtree, so point, radius and nearest queries cost O(log n) however large the map,
like the devkit's geopandas-backed NuPlanMap. Semantics follow NuPlanMap: polygon containment is
strict (a point on an edge is in neither object), `get_one_map_object` raises AssertionError when
several objects contain the point, unknown ids give None, unsupported layers raise ValueError, and
`get_proximal_map_objects` returns every requested layer as a key even when it is empty.
The DRIVABLE_AREA layer is the union of the file's drivable areas, intersections, car parks and all
roadblock outlines (a lane is always drivable), as the devkit joins road segments, intersections,
generic drivable areas and car parks. The map is vector-only: it has no raster layers.
On nuPlan's maps ordinary lanes never overlap (merges and splits are lane connectors) and the metrics
ask for THE lane or roadblock under the ego; recorded maps overlap at merges, so a point inside several
lanes belongs to the lane whose centerline is nearest (inside several roadblocks: the roadblock with the
nearest lane centerline), and LANE and ROADBLOCK point queries return at most one object, as on nuPlan's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Dict, Iterable, List, Optional, Protocol, Sequence, Tuple

import numpy as np
import numpy.typing as npt
import shapely
from nuplan.common.actor_state.state_representation import Point2D
from nuplan.common.maps.abstract_map import AbstractMap, MapObject
from nuplan.common.maps.abstract_map_objects import Intersection, LaneGraphEdgeMapObject
from nuplan.common.maps.maps_datatypes import RasterLayer, RasterMap, SemanticMapLayer, StopLineType
from shapely.geometry import LineString, Point, box
from shapely.geometry.base import BaseGeometry
from shapely.strtree import STRtree

from polaris_planner.nuplan.map.objects import (
    PolarisIntersection,
    PolarisLane,
    PolarisLaneConnector,
    PolarisPolygon,
    PolarisRoadBlock,
    PolarisRoadBlockConnector,
    PolarisStopLine,
    ring_polygon,
)
from polaris_planner.scene.overlaps import warn_overlapping_lanes
from polaris_planner.scene.schema import MapData

# Layers whose objects can be fetched (get_map_object / get_all_map_objects / get_proximal_map_objects).
OBJECT_LAYERS: Tuple[SemanticMapLayer, ...] = (
    SemanticMapLayer.LANE,
    SemanticMapLayer.LANE_CONNECTOR,
    SemanticMapLayer.ROADBLOCK,
    SemanticMapLayer.ROADBLOCK_CONNECTOR,
    SemanticMapLayer.STOP_LINE,
    SemanticMapLayer.CROSSWALK,
    SemanticMapLayer.INTERSECTION,
    SemanticMapLayer.WALKWAYS,
    SemanticMapLayer.CARPARK_AREA,
    SemanticMapLayer.PUDO,
)
# Layers whose objects never overlap on nuPlan's maps: a point query returns at most one of them.
EXCLUSIVE_LAYERS: Tuple[SemanticMapLayer, ...] = (SemanticMapLayer.LANE, SemanticMapLayer.ROADBLOCK)


class MapSource(Protocol):
    """Something hashable and picklable that can (re)load a map: lets a map pickle as a few bytes."""

    def load_map_data(self) -> MapData:
        """The vector map."""

    def map_key(self) -> str:
        """The name the map is served under (unique per geometry)."""


@dataclass
class LayerIndex:
    """Geometries of one layer with their ids, behind an STRtree (None when the layer is empty)."""

    ids: List[str]
    geometries: List[BaseGeometry]
    tree: Optional[STRtree] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.tree = STRtree(self.geometries) if self.geometries else None

    def _ids(self, indices: Iterable[int]) -> List[str]:
        return [self.ids[int(index)] for index in sorted(indices)]

    def containing(self, point: Point) -> List[str]:
        """Ids whose geometry strictly contains the point."""
        return [] if self.tree is None else self._ids(self.tree.query(point, predicate="within"))

    def intersecting(self, geometry: BaseGeometry) -> List[str]:
        return [] if self.tree is None else self._ids(self.tree.query(geometry, predicate="intersects"))

    def nearest(self, point: Point) -> Tuple[Optional[str], Optional[float]]:
        """(id, Euclidean distance) of the nearest geometry, (None, None) for an empty layer."""
        if self.tree is None:
            return None, None
        indices, distances = self.tree.query_nearest(point, return_distance=True)
        return self.ids[int(indices[0])], float(distances[0])

    def distances(self, points: Sequence[Point]) -> Optional[npt.NDArray[np.float64]]:
        """Distance of each point to its nearest geometry, None for an empty layer."""
        if self.tree is None:
            return None
        (point_index, _), distances = self.tree.query_nearest(list(points), return_distance=True)
        result = np.full(len(points), np.inf)
        np.minimum.at(result, point_index, distances)
        return result


def _lit_connector_points(data: MapData) -> List[Point]:
    """Midpoints of light-controlled connectors: an intersection containing one is signaled."""
    points = []
    for lane in data.lanes:
        if lane.is_connector and lane.traffic_light_controlled:
            line = LineString(lane.centerline)
            points.append(line.interpolate(0.5, normalized=True))
    return points


class PolarisMap(AbstractMap):
    """AbstractMap of one synthetic scenario map."""

    def __init__(self, map_data: MapData, source: Optional[MapSource] = None, name: Optional[str] = None):
        """`name` is the served map name (a source's key); the file's map name by default."""
        self._data = map_data
        self._source = source
        self._name = name if name is not None else map_data.name
        self._objects: Dict[SemanticMapLayer, Dict[str, MapObject]] = {layer: {} for layer in OBJECT_LAYERS}
        self._lane_edges: Dict[str, LaneGraphEdgeMapObject] = {}
        self._blocks: Dict[str, PolarisRoadBlock] = {}
        self._stop_lines_by_lane: Dict[str, List[PolarisStopLine]] = {}
        self._build_objects()
        self._indexes = self._build_indexes()

    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...]]:
        if self._source is not None:
            return map_from_source, (self._source,)
        return PolarisMap, (self._data,)

    # ---- construction -------------------------------------------------------------------------------
    def _build_objects(self) -> None:
        data = self._data
        for lane in data.lanes:
            edge = PolarisLaneConnector(lane, self) if lane.is_connector else PolarisLane(lane, self)
            self._lane_edges[lane.id] = edge
            layer = SemanticMapLayer.LANE_CONNECTOR if lane.is_connector else SemanticMapLayer.LANE
            self._objects[layer][lane.id] = edge
        for block in data.roadblocks:
            cls = PolarisRoadBlockConnector if block.is_connector else PolarisRoadBlock
            roadblock = cls(block, self)
            self._blocks[block.id] = roadblock
            layer = SemanticMapLayer.ROADBLOCK_CONNECTOR if block.is_connector else SemanticMapLayer.ROADBLOCK
            self._objects[layer][block.id] = roadblock
        lit = {lane.id for lane in data.lanes if lane.traffic_light_controlled}
        for area in data.stop_lines:
            line_type = StopLineType.TRAFFIC_LIGHT if lit.intersection(area.lane_ids) else StopLineType.UNKNOWN
            stop_line = PolarisStopLine(area, self, line_type)
            self._objects[SemanticMapLayer.STOP_LINE][area.id] = stop_line
            for lane_id in area.lane_ids:
                self._stop_lines_by_lane.setdefault(lane_id, []).append(stop_line)
        lit_points = _lit_connector_points(data)
        for area in data.intersections:
            outline = shapely.Polygon(area.polygon)
            signaled = any(outline.contains(point) for point in lit_points)
            self._objects[SemanticMapLayer.INTERSECTION][area.id] = PolarisIntersection(area, self, signaled)
        plain = (
            (SemanticMapLayer.CROSSWALK, data.crosswalks),
            (SemanticMapLayer.CARPARK_AREA, data.carparks),
            (SemanticMapLayer.PUDO, data.pickup_dropoffs),
        )
        for layer, areas in plain:
            for area in areas:
                self._objects[layer][area.id] = PolarisPolygon(area, self, layer)

    def _build_indexes(self) -> Dict[SemanticMapLayer, LayerIndex]:
        indexes = {
            layer: LayerIndex(list(objects), [obj.polygon for obj in objects.values()])
            for layer, objects in self._objects.items()
        }
        components = (
            [(area.id, ring_polygon(area.polygon, area.id)) for area in self._data.drivable_areas]
            + [(key, obj.polygon) for key, obj in self._objects[SemanticMapLayer.INTERSECTION].items()]
            + [(key, obj.polygon) for key, obj in self._objects[SemanticMapLayer.CARPARK_AREA].items()]
            + [(key, block.polygon) for key, block in self._blocks.items()]
        )
        indexes[SemanticMapLayer.DRIVABLE_AREA] = LayerIndex([c[0] for c in components], [c[1] for c in components])
        indexes[SemanticMapLayer.TURN_STOP] = LayerIndex([], [])  # no stop line is typed TURN_STOP
        return indexes

    # ---- helpers used by the map objects ------------------------------------------------------------
    def lane_edge(self, lane_id: str) -> LaneGraphEdgeMapObject:
        """The lane or lane connector with this id (KeyError names it when absent)."""
        try:
            return self._lane_edges[lane_id]
        except KeyError:
            raise KeyError(f"map {self.map_name}: no lane or lane connector {lane_id!r}") from None

    def block(self, roadblock_id: str) -> PolarisRoadBlock:
        """The roadblock or roadblock connector with this id."""
        try:
            return self._blocks[roadblock_id]
        except KeyError:
            raise KeyError(f"map {self.map_name}: no roadblock or roadblock connector {roadblock_id!r}") from None

    def blocks(self) -> List[PolarisRoadBlock]:
        return list(self._blocks.values())

    def stop_lines_of(self, lane_id: str) -> List[PolarisStopLine]:
        return list(self._stop_lines_by_lane.get(lane_id, []))

    def boundary_id(self, lane_id: str, side: str) -> str:
        """Neighbouring lanes of one roadblock share the id of their common boundary
        (the devkit's `is_adjacent_to` compares boundary ids)."""
        lane = self._lane_edges[lane_id]
        order = self._blocks[lane.get_roadblock_id()].lane_order
        position = order.index(lane_id)
        if side == "left":
            return f"{order[position - 1]}|{lane_id}" if position > 0 else f"{lane_id}|left"
        return f"{lane_id}|{order[position + 1]}" if position + 1 < len(order) else f"{lane_id}|right"

    def _get_roadblock(self, roadblock_id: str) -> Optional[PolarisRoadBlock]:
        """NuPlanMap's private getter, called by tuplan_garage's route repair: None unless a roadblock."""
        return self._objects[SemanticMapLayer.ROADBLOCK].get(str(roadblock_id))

    def _get_roadblock_connector(self, roadblock_connector_id: str) -> Optional[PolarisRoadBlock]:
        """NuPlanMap's private getter for roadblock connectors (None unless one)."""
        return self._objects[SemanticMapLayer.ROADBLOCK_CONNECTOR].get(str(roadblock_connector_id))

    def intersection_containing(self, point: Point) -> Optional[Intersection]:
        ids = self._indexes[SemanticMapLayer.INTERSECTION].containing(point)
        return self._objects[SemanticMapLayer.INTERSECTION][ids[0]] if ids else None

    def nearest_intersection(self, point: Point) -> Optional[Intersection]:
        nearest_id, _ = self._indexes[SemanticMapLayer.INTERSECTION].nearest(point)
        return None if nearest_id is None else self._objects[SemanticMapLayer.INTERSECTION][nearest_id]

    @property
    def data(self) -> MapData:
        """The underlying vector map (global coordinates)."""
        return self._data

    # ---- AbstractMap --------------------------------------------------------------------------------
    @property
    def map_name(self) -> str:
        return self._name

    def get_available_map_objects(self) -> List[SemanticMapLayer]:
        return list(OBJECT_LAYERS)

    def get_available_raster_layers(self) -> List[SemanticMapLayer]:
        return []

    def get_raster_map_layer(self, layer: SemanticMapLayer) -> RasterLayer:
        raise ValueError(f"map {self.map_name} is vector-only: it has no raster layer {layer.name}")

    def get_raster_map(self, layers: List[SemanticMapLayer]) -> RasterMap:
        return RasterMap(layers={layer: self.get_raster_map_layer(layer) for layer in layers})

    def _index(self, layer: SemanticMapLayer) -> LayerIndex:
        if layer not in self._indexes:
            raise ValueError(f"Unknown layer: {layer.name} (map {self.map_name})")
        return self._indexes[layer]

    def _object_layer(self, layer: SemanticMapLayer) -> Dict[str, MapObject]:
        if layer not in self._objects:
            raise ValueError(f"Object representation for layer: {layer.name} is unavailable")
        return self._objects[layer]

    def is_in_layer(self, point: Point2D, layer: SemanticMapLayer) -> bool:
        return bool(self._index(layer).containing(Point(point.x, point.y)))

    def get_all_map_objects(self, point: Point2D, layer: SemanticMapLayer) -> List[MapObject]:
        objects = self._object_layer(layer)
        query = Point(point.x, point.y)
        found = [objects[key] for key in self._indexes[layer].containing(query)]
        if len(found) > 1 and layer in EXCLUSIVE_LAYERS:
            return [min(found, key=lambda obj: self._centerline_distance(obj, query))]
        return found

    @staticmethod
    def _centerline_distance(obj: MapObject, point: Point) -> float:
        """Distance to a lane's centerline, or to the nearest centerline of a roadblock's lanes."""
        edges = obj.interior_edges if isinstance(obj, PolarisRoadBlock) else [obj]
        return min(edge.baseline_path.linestring.distance(point) for edge in edges)

    def get_one_map_object(self, point: Point2D, layer: SemanticMapLayer) -> Optional[MapObject]:
        found = self.get_all_map_objects(point, layer)
        if len(found) > 1:
            raise AssertionError(f"{len(found)} map objects found. Expected only one. Try using get_all_map_objects()")
        return found[0] if found else None

    def get_proximal_map_objects(
        self, point: Point2D, radius: float, layers: List[SemanticMapLayer]
    ) -> Dict[SemanticMapLayer, List[MapObject]]:
        unsupported = [layer.name for layer in layers if layer not in self._objects]
        if unsupported:
            raise ValueError(f"Object representation for layer(s): {unsupported} is unavailable")
        patch = box(point.x - radius, point.y - radius, point.x + radius, point.y + radius)
        return {
            layer: [self._objects[layer][key] for key in self._indexes[layer].intersecting(patch)] for layer in layers
        }

    def get_map_object(self, object_id: str, layer: SemanticMapLayer) -> Optional[MapObject]:
        return self._object_layer(layer).get(str(object_id)) if object_id is not None else None

    def get_distance_to_nearest_map_object(
        self, point: Point2D, layer: SemanticMapLayer
    ) -> Tuple[Optional[str], Optional[float]]:
        return self._index(layer).nearest(Point(point.x, point.y))

    def get_distance_to_nearest_raster_layer(self, point: Point2D, layer: SemanticMapLayer) -> float:
        raise ValueError(f"map {self.map_name} is vector-only: it has no raster layer {layer.name}")

    def get_distances_matrix_to_nearest_map_object(
        self, points: List[Point2D], layer: SemanticMapLayer
    ) -> Optional[npt.NDArray[np.float64]]:
        return self._index(layer).distances([Point(p.x, p.y) for p in points])

    def initialize_all_layers(self) -> None:
        """Everything is built in the constructor; nothing is loaded lazily."""


@lru_cache(maxsize=32)
def map_from_source(source: MapSource) -> PolarisMap:
    """One map per source and process: unpickled planners, scenarios and nuBoard share it."""
    map_data = source.load_map_data()
    warn_overlapping_lanes(map_data, source.map_key())
    return PolarisMap(map_data, source, source.map_key())
