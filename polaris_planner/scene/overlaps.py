"""Ordinary lanes that overlap: recorded maps have them at merges and splits, nuPlan's maps never do
(there, merges and splits are lane connectors). The devkit's metrics ask for THE lane under the ego
(`get_one_map_object`), so the nuPlan bridge gives each point of an overlap to one lane. The writer
(`ScenarioBuilder.build`) and the bridge's map name the pairs in a warning, so that a converter sees
where its map differs from nuPlan's model; loading does not pay for the check."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import List, Optional, Sequence, Set, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import Lane, MapData

logger = logging.getLogger(__name__)

NAMED_OVERLAPS = 5  # overlapping pairs named in the warning
# [m^2] overlaps smaller than this are boundary noise between neighbours, not two lanes in one place.
MIN_OVERLAP_AREA = 1.0
# [m] a vertex this close to another lane's outline only touches it (shared boundaries of neighbours).
TOUCH_TOLERANCE = 0.05


@dataclass(frozen=True)
class LaneOverlap:
    first: str
    second: str
    area: float  # [m^2]


def lane_outlines(lanes: Sequence[Lane]) -> np.ndarray:
    """Each lane's area: left boundary then right boundary reversed (self-touching rings repaired)."""
    outlines = np.array([Polygon(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]])) for lane in lanes])
    invalid = ~shapely.is_valid(outlines)
    if invalid.any():
        outlines[invalid] = shapely.buffer(outlines[invalid], 0.0)
    return outlines


def overlapping_lanes(map_data: MapData, min_area: float = MIN_OVERLAP_AREA) -> List[LaneOverlap]:
    """Pairs of ordinary lanes (not connectors) whose areas share more than `min_area`, by id.

    Neighbours and successors share a boundary or an end by construction and are not compared.
    Candidates are the other pairs where a vertex of one lane (centerline or boundary) lies inside the
    other, farther than `TOUCH_TOLERANCE` from its outline, so the costly polygon intersections are
    computed for the few pairs that really overlap."""
    lanes = [lane for lane in map_data.lanes if not lane.is_connector]
    if len(lanes) < 2:
        return []
    outlines = lane_outlines(lanes)
    shapely.prepare(outlines)
    vertices = [np.concatenate([lane.centerline, lane.left_boundary, lane.right_boundary]) for lane in lanes]
    linked = _linked_pairs(lanes)
    candidates = set()
    for inner, outer in zip(*shapely.STRtree(outlines).query(outlines, predicate="intersects")):
        if inner != outer and (lanes[inner].id, lanes[outer].id) not in linked and _reaches_into(vertices[inner], outlines[outer]):
            candidates.add((min(inner, outer), max(inner, outer)))
    overlaps = []
    for i, j in candidates:
        area = float(outlines[i].intersection(outlines[j]).area)
        if area > min_area:
            overlaps.append(LaneOverlap(lanes[i].id, lanes[j].id, area))
    return sorted(overlaps, key=lambda overlap: (overlap.first, overlap.second))


def _reaches_into(points: np.ndarray, outline: Polygon) -> bool:
    """Whether a point lies inside the outline by more than the touch tolerance."""
    inside = points[shapely.contains_xy(outline, points[:, 0], points[:, 1])]
    if not len(inside):
        return False
    return bool(np.any(shapely.distance(outline.exterior, shapely.points(inside)) > TOUCH_TOLERANCE))


def _linked_pairs(lanes: Sequence[Lane]) -> Set[Tuple[str, str]]:
    """(a, b) and (b, a) for every lane and its neighbours, predecessors and successors."""
    pairs = set()
    for lane in lanes:
        for other in (lane.left_neighbor, lane.right_neighbor, *lane.predecessors, *lane.successors):
            if other is not None:
                pairs.update({(lane.id, other), (other, lane.id)})
    return pairs


def warn_overlapping_lanes(map_data: MapData, source: Optional[str] = None) -> List[LaneOverlap]:
    """Log one warning naming the overlapping ordinary lanes (valid: recorded merges); returns them."""
    overlaps = overlapping_lanes(map_data)
    if overlaps:
        named = ", ".join(f"{o.first!r}/{o.second!r} ({o.area:.1f} m^2)" for o in overlaps[:NAMED_OVERLAPS])
        more = f" and {len(overlaps) - NAMED_OVERLAPS} more" if len(overlaps) > NAMED_OVERLAPS else ""
        logger.warning(
            "%smap %r: %d pairs of ordinary lanes overlap: %s%s; the nuPlan bridge gives each point of an overlap "
            "to the lane whose centerline is nearest (nuPlan models merges and splits as lane connectors)",
            f"{source}: " if source else "", map_data.name, len(overlaps), named, more,
        )
    return overlaps
