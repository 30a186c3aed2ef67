"""Ordinary lanes that overlap: recorded maps have them at merges and splits, nuPlan's maps never do
(there, merges and splits are lane connectors). The devkit's metrics ask for THE lane under the ego
(`get_one_map_object`), so the nuPlan bridge gives each point of an overlap to one lane; validation
names the pairs so that a converter sees where its map differs from nuPlan's model."""

from __future__ import annotations

from dataclasses import dataclass
from typing import List

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.scene.schema import Lane, MapData

# [m^2] overlaps smaller than this are boundary noise between neighbours, not two lanes in one place.
MIN_OVERLAP_AREA = 1.0


@dataclass(frozen=True)
class LaneOverlap:
    first: str
    second: str
    area: float  # [m^2]


def lane_outline(lane: Lane) -> Polygon:
    """A lane's area: left boundary then right boundary reversed (a self-touching ring is repaired)."""
    outline = Polygon(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]]))
    return outline if outline.is_valid else outline.buffer(0)


def overlapping_lanes(map_data: MapData, min_area: float = MIN_OVERLAP_AREA) -> List[LaneOverlap]:
    """Pairs of ordinary lanes (not connectors) whose areas share more than `min_area`, in file order."""
    lanes = [lane for lane in map_data.lanes if not lane.is_connector]
    if len(lanes) < 2:
        return []
    outlines = [lane_outline(lane) for lane in lanes]
    tree = shapely.STRtree(outlines)
    first, second = tree.query(outlines, predicate="intersects")
    overlaps = []
    for i, j in zip(first.tolist(), second.tolist()):
        if i < j:
            area = float(outlines[i].intersection(outlines[j]).area)
            if area > min_area:
                overlaps.append(LaneOverlap(lanes[i].id, lanes[j].id, area))
    return sorted(overlaps, key=lambda overlap: (overlap.first, overlap.second))
