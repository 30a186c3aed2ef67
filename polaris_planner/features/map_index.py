"""Map segments and the radius query: built once per map, queried once per snapshot.

Lanes and lane connectors are cut into equal pieces no longer than `max_segment_length`, so that a
segment's mid point (its token keypoint) describes where the segment actually is; crosswalks stay
whole. Every segment is resampled to `points_per_element` points evenly spaced in arc length. An
R-tree (shapely STRtree) over the segments' bounding boxes finds the candidates near the ego, and an
exact point-to-polyline distance on the resampled geometry (what the network sees) decides the radius
and the nearest-first order.
"""

from __future__ import annotations

import logging
import math
from typing import Dict, List, Mapping, Sequence, Tuple

import numpy as np
import shapely

from polaris_planner.contract import MapElementType, TrafficLightState
from polaris_planner.features.map_element import MapElement
from polaris_planner.features.polylines import PackedPolylines

logger = logging.getLogger(__name__)

# Elements shorter than this (m) carry no direction and are skipped.
MIN_ELEMENT_LENGTH = 1e-3
# Distances are compared at this resolution (m) when ordering, so that float round-off from a global
# rigid motion never swaps two equally distant elements; ties go to map order.
DISTANCE_RESOLUTION = 1e-3
# Crosswalk edges within this (m) of the longest one count as equally long (first one wins).
EDGE_LENGTH_TOLERANCE = 1e-3


class MapIndex:
    """Resampled map segments in GLOBAL coordinates (float64) with an R-tree over them.

    Segment arrays (S = segment count, P = points per element): `points` (S, P, 2), `keypoint_xy`
    (S, 2), `keypoint_heading` (S,), `segment_type` (S,), `segment_element` (S,) index into
    `element_ids`. Element arrays (E): `element_roadblock` (code, -1 = none), `element_speed_limit`,
    `element_has_speed_limit`.
    """

    def __init__(self, elements: Sequence[MapElement], max_segment_length: float, points_per_element: int) -> None:
        if not max_segment_length > 0:
            raise ValueError(f"max_segment_length must be > 0, got {max_segment_length}")
        if points_per_element < 2:
            raise ValueError(f"points_per_element must be >= 2, got {points_per_element}")
        self.max_segment_length = float(max_segment_length)
        self.points_per_element = int(points_per_element)
        closed = np.array([e.element_type == MapElementType.CROSSWALK for e in elements], dtype=bool)
        packed = PackedPolylines(
            [np.vstack([e.points, e.points[:1]]) if c else e.points for e, c in zip(elements, closed)])
        usable = (packed.lengths >= MIN_ELEMENT_LENGTH) & (packed.point_counts() >= 2)
        if not usable.all():
            skipped = [elements[i].id for i in np.flatnonzero(~usable)]
            logger.warning("skipping %d degenerate map elements (length < %g m): %s",
                           len(skipped), MIN_ELEMENT_LENGTH, skipped[:10])
        self._build_elements(elements)
        self._build_segments(packed, closed, usable, [e.element_type for e in elements])
        self._build_tree()

    def _build_elements(self, elements: Sequence[MapElement]) -> None:
        self.element_ids: List[str] = [e.id for e in elements]
        self.element_code: Dict[str, int] = {eid: i for i, eid in enumerate(self.element_ids)}
        self.roadblock_code: Dict[str, int] = {}
        for e in elements:
            if e.roadblock_id is not None:
                self.roadblock_code.setdefault(str(e.roadblock_id), len(self.roadblock_code))
        self.element_roadblock = np.array(
            [-1 if e.roadblock_id is None else self.roadblock_code[str(e.roadblock_id)] for e in elements], dtype=np.int64)
        self.element_has_speed_limit = np.array([e.speed_limit is not None for e in elements], dtype=bool)
        self.element_speed_limit = np.array(
            [0.0 if e.speed_limit is None else float(e.speed_limit) for e in elements], dtype=np.float64)

    def _build_segments(self, packed: PackedPolylines, closed: np.ndarray, usable: np.ndarray,
                        types: Sequence[MapElementType]) -> None:
        """Cut, resample and locate every segment in one vectorised pass."""
        points = self.points_per_element
        lengths = packed.lengths
        pieces = np.where(closed, 1, np.maximum(1, np.ceil(lengths / self.max_segment_length - 1e-9))).astype(np.int64)
        pieces[~usable] = 0
        element = np.repeat(np.arange(len(lengths)), pieces)
        first_segment = np.concatenate([[0], np.cumsum(pieces)[:-1]])
        order = np.arange(element.shape[0]) - first_segment[element]  # segment number within its element
        step = lengths[element] / np.maximum(pieces[element], 1)
        start = order * step
        # Open polylines keep both end points; a closed ring must not repeat its first point.
        divisor = np.where(closed[element], points, points - 1)
        fractions = np.arange(points)[None, :] / divisor[:, None]
        self.points, _ = packed.interpolate(element[:, None], start[:, None] + fractions * step[:, None])
        self.keypoint_xy, self.keypoint_heading = packed.interpolate(element, start + 0.5 * step)
        self.segment_element = element
        self.segment_type = np.array([int(t) for t in types], dtype=np.int64)[element] if len(types) else np.zeros(0, np.int64)
        self._closed = closed[element]
        for s in np.flatnonzero(self._closed):
            self.keypoint_xy[s], self.keypoint_heading[s] = _ring_keypoint(
                packed.points[packed.offsets[element[s]]:packed.offsets[element[s] + 1] - 1])

    def _build_tree(self) -> None:
        # The distance geometry closes rings and repeats the last point of open polylines, so every
        # segment has P pieces (the repeated one has length 0).
        closing = np.where(self._closed[:, None], self.points[:, 0], self.points[:, -1])
        geometry = np.concatenate([self.points, closing[:, None]], axis=1)
        self._piece_start = geometry[:, :-1]
        self._piece_delta = geometry[:, 1:] - geometry[:, :-1]
        self._piece_length2 = np.einsum("spi,spi->sp", self._piece_delta, self._piece_delta)
        low, high = geometry.min(axis=1), geometry.max(axis=1)
        boxes = shapely.box(low[:, 0], low[:, 1], high[:, 0], high[:, 1]) if len(geometry) else np.zeros(0, object)
        self._tree = shapely.STRtree(boxes)

    @property
    def segment_count(self) -> int:
        return int(self.segment_element.shape[0])

    def distances(self, segments: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Exact distance from point `xy` (2,) to each segment's resampled polyline."""
        offset = np.asarray(xy, dtype=np.float64) - self._piece_start[segments]
        delta = self._piece_delta[segments]
        length2 = self._piece_length2[segments]
        along = np.einsum("spi,spi->sp", offset, delta)
        t = np.clip(np.divide(along, length2, out=np.zeros_like(along), where=length2 > 0), 0.0, 1.0)
        gap = offset - t[..., None] * delta
        return np.sqrt(np.einsum("spi,spi->sp", gap, gap).min(axis=1))

    def query(self, xy: np.ndarray, radius: float, max_count: int) -> Tuple[np.ndarray, np.ndarray]:
        """Segments within `radius` of `xy`, nearest first, at most `max_count`: (indices, distances)."""
        x, y = float(xy[0]), float(xy[1])
        candidates = np.sort(self._tree.query(shapely.box(x - radius, y - radius, x + radius, y + radius)))
        if candidates.size == 0 or max_count <= 0:
            return np.zeros(0, np.int64), np.zeros(0)
        distance = self.distances(candidates, np.array([x, y]))
        inside = distance <= radius
        candidates, distance = candidates[inside], distance[inside]
        order = np.lexsort((candidates, np.round(distance / DISTANCE_RESOLUTION)))[:max_count]
        return candidates[order].astype(np.int64), distance[order]

    def on_route(self, segments: np.ndarray, route_roadblock_ids: Sequence[str]) -> np.ndarray:
        """Whether each segment's roadblock is on the route; ids unknown to this map are ignored."""
        codes = [self.roadblock_code[r] for r in map(str, route_roadblock_ids) if r in self.roadblock_code]
        roadblock = self.element_roadblock[self.segment_element[segments]]
        return np.isin(roadblock, np.array(codes, dtype=np.int64)) & (roadblock >= 0)

    def traffic_lights(self, segments: np.ndarray, states: Mapping[str, TrafficLightState]) -> np.ndarray:
        """Light state per segment (UNKNOWN where none is reported); ids not on this map are ignored."""
        per_element = np.full(len(self.element_ids), int(TrafficLightState.UNKNOWN), dtype=np.int64)
        for element_id, state in states.items():
            code = self.element_code.get(element_id)
            if code is not None:
                per_element[code] = int(state)
        return per_element[self.segment_element[segments]]

    def speed_limits(self, segments: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(speed limit m/s, 0 where unknown; known flag) per segment."""
        element = self.segment_element[segments]
        return self.element_speed_limit[element], self.element_has_speed_limit[element]


def _ring_keypoint(ring: np.ndarray) -> Tuple[np.ndarray, float]:
    """Area centroid and long-axis direction of a polygon outline (K, 2), not closed.

    The centroid is taken relative to the first vertex: at global coordinates (~1e5 m) the shoelace
    products would otherwise lose the centimetres. The direction is that of the longest edge.
    """
    local = ring - ring[0]
    following = np.roll(local, -1, axis=0)
    cross = local[:, 0] * following[:, 1] - following[:, 0] * local[:, 1]
    area = 0.5 * cross.sum()
    if abs(area) > 1e-9:
        centroid = ((local + following) * cross[:, None]).sum(axis=0) / (6.0 * area)
    else:
        centroid = local.mean(axis=0)
    edges = following - local
    edge_length = np.hypot(edges[:, 0], edges[:, 1])
    longest = int(np.flatnonzero(edge_length >= edge_length.max() - EDGE_LENGTH_TOLERANCE)[0])
    return ring[0] + centroid, math.atan2(edges[longest, 1], edges[longest, 0])
