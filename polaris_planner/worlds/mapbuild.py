"""Incremental construction of a vector map in the generator's local frame.

Topology builders (roads, junctions, car parks) add lanes and areas through `MapBuilder`; `finish()`
derives everything that follows from the lane graph (roadblock links, roadblock polygons, the
drivable area) so no builder can leave the map inconsistent. Lane geometry stays fine (the spacing
the paths of the simulation use); `WorldMap.to_map_data` resamples it for storage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Set

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import Lane, MapData, PolygonArea, RoadBlock
from polaris_planner.worlds.geometry import offset_polyline, polygon_ring, resample


SLIVER = 0.02  # m: gaps this narrow between map polygons count as closed
OUTLINE_SPACING = 1.0  # m between the points of area outlines (the lanes' fine geometry is 4x denser)
REPEATED_VERTEX_TOLERANCE = 1e-6  # m: outline vertices closer than this are one vertex


def open_exterior_ring(polygon: Polygon) -> np.ndarray:
    """(N, 2) exterior of a polygon, stored open (the format's convention), without repeated vertices.

    A union can leave two vertices a rounding error apart, the first and the one before the closing
    point among them; once the world is moved to global coordinates they become equal, which is a
    zero-length edge and, at the seam, an open ring that looks closed.
    """
    ring = shapely.remove_repeated_points(polygon.exterior, tolerance=REPEATED_VERTEX_TOLERANCE)
    return np.asarray(ring.coords)[:-1]


class MapBuildError(ValueError):
    """The requested topology cannot be built consistently (the generator retries another seed)."""


@dataclass
class WorldMap:
    """A finished map in the local frame, plus what the simulation needs beyond the schema."""

    lanes: Dict[str, Lane]
    roadblocks: Dict[str, RoadBlock]
    drivable_areas: List[PolygonArea]
    crosswalks: List[PolygonArea]
    stop_lines: List[PolygonArea]
    carparks: List[PolygonArea]
    pickup_dropoffs: List[PolygonArea]
    intersections: List[PolygonArea]
    signal_group: Dict[str, int]  # controlled connector id -> signal group index
    lane_width: Dict[str, float]

    def to_map_data(self, name: str, transform: Callable[[np.ndarray], np.ndarray], spacing: float) -> MapData:
        """Schema map: polylines resampled at `spacing` metres and moved by `transform` (points -> points)."""

        def line(xy: np.ndarray) -> np.ndarray:
            return transform(resample(xy, spacing))

        def area(item: PolygonArea) -> PolygonArea:
            return PolygonArea(item.id, transform(item.polygon), list(item.lane_ids))

        lanes = [
            Lane(
                id=lane.id,
                centerline=line(lane.centerline),
                left_boundary=line(lane.left_boundary),
                right_boundary=line(lane.right_boundary),
                roadblock_id=lane.roadblock_id,
                speed_limit=lane.speed_limit,
                predecessors=list(lane.predecessors),
                successors=list(lane.successors),
                left_neighbor=lane.left_neighbor,
                right_neighbor=lane.right_neighbor,
                is_connector=lane.is_connector,
                traffic_light_controlled=lane.traffic_light_controlled,
            )
            for lane in self.lanes.values()
        ]
        blocks = [
            RoadBlock(b.id, transform(b.polygon), list(b.lane_ids), b.is_connector, list(b.predecessors), list(b.successors))
            for b in self.roadblocks.values()
        ]
        return MapData(
            name=name,
            lanes=lanes,
            roadblocks=blocks,
            drivable_areas=[area(a) for a in self.drivable_areas],
            crosswalks=[area(a) for a in self.crosswalks],
            stop_lines=[area(a) for a in self.stop_lines],
            carparks=[area(a) for a in self.carparks],
            pickup_dropoffs=[area(a) for a in self.pickup_dropoffs],
            intersections=[area(a) for a in self.intersections],
        )


@dataclass
class MapBuilder:
    """Collects lanes, roadblocks and areas; ids are numeric strings unique across all layers (nuPlan's
    own map ids are numeric, and some devkit feature code converts them with int())."""

    next_id: int = 10000
    lanes: Dict[str, Lane] = field(default_factory=dict)
    lane_width: Dict[str, float] = field(default_factory=dict)
    blocks: Dict[str, RoadBlock] = field(default_factory=dict)
    crosswalks: List[PolygonArea] = field(default_factory=list)
    stop_lines: List[PolygonArea] = field(default_factory=list)
    carparks: List[PolygonArea] = field(default_factory=list)
    pickup_dropoffs: List[PolygonArea] = field(default_factory=list)
    intersections: List[PolygonArea] = field(default_factory=list)
    extra_drivable: List[np.ndarray] = field(default_factory=list)
    signal_group: Dict[str, int] = field(default_factory=dict)
    junction_connectors: Set[str] = field(default_factory=set)  # connectors inside an intersection polygon

    def new_id(self) -> str:
        self.next_id += 1
        return str(self.next_id)

    def add_lane(
        self,
        centerline: np.ndarray,
        width: float,
        speed_limit: float,
        is_connector: bool = False,
        left_boundary: Optional[np.ndarray] = None,
        right_boundary: Optional[np.ndarray] = None,
    ) -> str:
        """A lane (or connector) of constant width; boundaries default to offsets of the centerline."""
        lane_id = self.new_id()
        self.lanes[lane_id] = Lane(
            id=lane_id,
            centerline=np.asarray(centerline, dtype=np.float64),
            left_boundary=offset_polyline(centerline, width / 2.0) if left_boundary is None else left_boundary,
            right_boundary=offset_polyline(centerline, -width / 2.0) if right_boundary is None else right_boundary,
            roadblock_id="",
            speed_limit=float(speed_limit),
            is_connector=is_connector,
        )
        self.lane_width[lane_id] = width
        return lane_id

    def add_block(self, lane_ids: Sequence[str], is_connector: bool) -> str:
        """Group lanes (left to right for lanes) into a roadblock; its polygon is set in `finish`."""
        block_id = self.new_id()
        for lane_id in lane_ids:
            self.lanes[lane_id].roadblock_id = block_id
        self.blocks[block_id] = RoadBlock(block_id, np.zeros((0, 2)), list(lane_ids), is_connector)
        return block_id

    def link(self, from_id: str, to_id: str) -> None:
        """Lane `to_id` follows lane `from_id`."""
        if to_id not in self.lanes[from_id].successors:
            self.lanes[from_id].successors.append(to_id)
            self.lanes[to_id].predecessors.append(from_id)

    def set_neighbors(self, lane_ids_left_to_right: Sequence[str]) -> None:
        """Parallel lanes of one direction, listed from the leftmost."""
        for left, right in zip(lane_ids_left_to_right[:-1], lane_ids_left_to_right[1:]):
            self.lanes[left].right_neighbor = right
            self.lanes[right].left_neighbor = left

    def control(self, connector_id: str, group: int) -> None:
        """Put a connector under traffic-light signal group `group`."""
        self.lanes[connector_id].traffic_light_controlled = True
        self.signal_group[connector_id] = group

    def add_area(self, layer: str, polygon: np.ndarray, lane_ids: Sequence[str] = ()) -> str:
        """Add a crosswalk / stop line / car park / pick-up-drop-off / intersection polygon."""
        area = PolygonArea(self.new_id(), np.asarray(polygon, dtype=np.float64), list(lane_ids))
        layers = {
            "crosswalk": self.crosswalks,
            "stop_line": self.stop_lines,
            "carpark": self.carparks,
            "pickup_dropoff": self.pickup_dropoffs,
            "intersection": self.intersections,
        }
        if layer not in layers:
            raise ValueError(f"unknown map layer {layer!r}; expected one of {sorted(layers)}")
        layers[layer].append(area)
        return area.id

    def lane_polygon(self, lane_id: str) -> Polygon:
        """The lane's area from its boundaries resampled at OUTLINE_SPACING (as stored), so that unions
        stay fast and outlines small; neighbours resample shared boundaries to the very same points."""
        lane = self.lanes[lane_id]
        ring = polygon_ring(resample(lane.left_boundary, OUTLINE_SPACING), resample(lane.right_boundary, OUTLINE_SPACING))
        polygon = Polygon(ring)
        return polygon if polygon.is_valid else polygon.buffer(0)

    def finish(self) -> WorldMap:
        """Derive roadblock links and polygons and the drivable area; fail loudly on a broken graph."""
        for lane in self.lanes.values():
            if not lane.roadblock_id:
                raise MapBuildError(f"lane {lane.id} belongs to no roadblock")
        for block in self.blocks.values():
            successors: List[str] = []
            predecessors: List[str] = []
            for lane_id in block.lane_ids:
                for nxt in self.lanes[lane_id].successors:
                    rb = self.lanes[nxt].roadblock_id
                    if rb not in successors:
                        successors.append(rb)
                for prev in self.lanes[lane_id].predecessors:
                    rb = self.lanes[prev].roadblock_id
                    if rb not in predecessors:
                        predecessors.append(rb)
            block.successors, block.predecessors = successors, predecessors
            block.polygon = self._block_polygon(block)
        # Roadblocks of parallel lanes tile the roads (one outline each); connectors inside an
        # intersection are covered by its polygon (their hull), the others are added one by one.
        pieces = [Polygon(b.polygon) for b in self.blocks.values() if not b.is_connector]
        pieces += [self.lane_polygon(i) for i, lane in self.lanes.items() if lane.is_connector and i not in self.junction_connectors]
        extras = [Polygon(ring).buffer(0) for ring in self.extra_drivable]
        extras += [Polygon(a.polygon).buffer(0) for a in self.intersections + self.carparks + self.pickup_dropoffs]
        # Closing (grow, then shrink) removes the micro slivers that float rounding leaves between
        # polygons that share an edge, so that the union has no spurious holes.
        union = shapely.union_all(pieces + extras).buffer(SLIVER, join_style="mitre").buffer(-SLIVER, join_style="mitre")
        parts = list(union.geoms) if union.geom_type == "MultiPolygon" else [union]
        drivable = []
        for part in parts:
            if len(part.interiors) > 0:
                raise MapBuildError("drivable area has a hole, which the schema's exterior rings cannot hold")
            drivable.append(PolygonArea(self.new_id(), open_exterior_ring(part)))
        return WorldMap(
            lanes=self.lanes,
            roadblocks=self.blocks,
            drivable_areas=drivable,
            crosswalks=self.crosswalks,
            stop_lines=self.stop_lines,
            carparks=self.carparks,
            pickup_dropoffs=self.pickup_dropoffs,
            intersections=self.intersections,
            signal_group=self.signal_group,
            lane_width=self.lane_width,
        )

    def _block_polygon(self, block: RoadBlock) -> np.ndarray:
        lanes = [self.lanes[i] for i in block.lane_ids]
        if not block.is_connector:
            # Lanes are listed left to right and share boundaries: the outer boundaries enclose the block.
            return polygon_ring(resample(lanes[0].left_boundary, OUTLINE_SPACING), resample(lanes[-1].right_boundary, OUTLINE_SPACING))
        union = shapely.union_all([self.lane_polygon(i) for i in block.lane_ids])
        return open_exterior_ring(union if union.geom_type == "Polygon" else union.convex_hull)
