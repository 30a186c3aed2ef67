"""Devkit map objects -> `MapElement`s, and the devkit roadblock graph for route repair.

Lanes and lane connectors keep their own ids (traffic lights name lane connectors by id); crosswalk
ids get a prefix so that they can never collide with a lane's. Broken objects (too few or non-finite
points) are skipped with a warning rather than failing the whole map: one bad polygon in a city map
must not stop a planner.
"""

from __future__ import annotations

import logging
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from nuplan.common.actor_state.state_representation import Point2D
from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.common.maps.maps_datatypes import SemanticMapLayer

from polaris_planner.contract import MapElementType
from polaris_planner.features.map_element import MapElement, SnapshotError

logger = logging.getLogger(__name__)

LANE_LAYERS = {
    SemanticMapLayer.LANE: MapElementType.LANE,
    SemanticMapLayer.LANE_CONNECTOR: MapElementType.LANE_CONNECTOR,
}
MAP_LAYERS = [SemanticMapLayer.LANE, SemanticMapLayer.LANE_CONNECTOR, SemanticMapLayer.CROSSWALK]
ROADBLOCK_LAYERS = (SemanticMapLayer.ROADBLOCK, SemanticMapLayer.ROADBLOCK_CONNECTOR)
CROSSWALK_PREFIX = "crosswalk:"


def map_elements_near(map_api: AbstractMap, xy: np.ndarray, radius: float) -> List[MapElement]:
    """Every lane, lane connector and crosswalk the map reports within `radius` of `xy` (global)."""
    found = map_api.get_proximal_map_objects(Point2D(float(xy[0]), float(xy[1])), float(radius), MAP_LAYERS)
    elements: List[MapElement] = []
    seen = set()
    skipped = []
    for layer in MAP_LAYERS:
        for obj in found.get(layer, ()):
            try:
                element = crosswalk_element(obj) if layer == SemanticMapLayer.CROSSWALK else lane_element(obj, layer)
            except (SnapshotError, ValueError, TypeError, AttributeError) as error:
                skipped.append(f"{layer.name} {getattr(obj, 'id', '?')}: {error}")
                continue
            if element.id in seen:
                skipped.append(f"{layer.name} {element.id}: duplicate id")
                continue
            seen.add(element.id)
            elements.append(element)
    if skipped:
        logger.warning("skipped %d map objects near (%.1f, %.1f): %s", len(skipped), xy[0], xy[1], skipped[:5])
    return elements


def lane_element(obj: Any, layer: SemanticMapLayer) -> MapElement:
    """A lane or lane connector: centerline in driving direction, its roadblock (connector), limit, lights."""
    points = np.asarray(obj.baseline_path.linestring.coords, dtype=np.float64)[:, :2]
    limit = obj.speed_limit_mps
    if limit is not None and not np.isfinite(limit):
        limit = None
    return MapElement(
        id=str(obj.id),
        element_type=LANE_LAYERS[layer],
        points=points,
        roadblock_id=obj.get_roadblock_id(),
        speed_limit=None if limit is None else float(limit),
        traffic_light_controlled=bool(obj.has_traffic_lights()),
    )


def crosswalk_element(obj: Any) -> MapElement:
    """A crosswalk: its outline ring, not closed."""
    ring = np.asarray(obj.polygon.exterior.coords, dtype=np.float64)[:, :2]
    if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    return MapElement(id=f"{CROSSWALK_PREFIX}{obj.id}", element_type=MapElementType.CROSSWALK, points=ring)


class DevkitRoadblockGraph:
    """`route.RoadblockGraph` over a devkit map: roadblocks and roadblock connectors, successors cached."""

    def __init__(self, map_api: AbstractMap) -> None:
        self.map_api = map_api
        self._successors: Dict[str, Optional[List[str]]] = {}

    def _lookup(self, roadblock_id: str) -> Optional[List[str]]:
        if roadblock_id not in self._successors:
            found = None
            for layer in ROADBLOCK_LAYERS:
                try:
                    block = self.map_api.get_map_object(roadblock_id, layer)
                except ValueError:  # maps that lack a layer say so with ValueError
                    block = None
                if block is not None:
                    found = [str(edge.id) for edge in block.outgoing_edges]
                    break
            self._successors[roadblock_id] = found
        return self._successors[roadblock_id]

    def exists(self, roadblock_id: str) -> bool:
        return self._lookup(str(roadblock_id)) is not None

    def successors(self, roadblock_id: str) -> Sequence[str]:
        return self._lookup(str(roadblock_id)) or ()
