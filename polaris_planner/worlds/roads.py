"""Roads: reference curves and the multi-lane, two-way roadblock chains laid along them.

A road follows a reference line (its centre divider). Forward lanes lie to the right of it, in its
direction; backward lanes lie to its left, driven the other way. Lane 0 is the one nearest the
divider (the leftmost in its driving direction), so left/right neighbours follow the index.
Curvature profiles are smooth (raised-cosine transitions), which keeps every lane's curvature
continuous: a kinematic bicycle can track it with bounded steering rate.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np

from polaris_planner.worlds.geometry import arc_length, integrate_curvature, offset_polyline, unit
from polaris_planner.worlds.mapbuild import MapBuildError, MapBuilder

FINE_SPACING = 0.25  # m, spacing of the geometry the simulation's paths are cut from
BLOCK_COUNT_TOLERANCE = 1e-6  # share of a roadblock a road may exceed `block_length` by without an extra block


@dataclass(frozen=True)
class Bend:
    """One bend of a curvature profile: constant `curvature` over `length` metres, entered and left
    through raised-cosine transitions of `transition` metres each, starting at `start` metres."""

    start: float
    length: float
    curvature: float
    transition: float


def curvature_profile(total_length: float, bends: Sequence[Bend], spacing: float = FINE_SPACING) -> np.ndarray:
    """Curvature per fine step along a reference line with the given bends (straight elsewhere)."""
    s = np.arange(0.0, total_length + spacing / 2, spacing)
    kappa = np.zeros_like(s)
    for bend in bends:
        rise = np.clip((s - bend.start) / bend.transition, 0.0, 1.0)
        fall = np.clip((s - bend.start - bend.transition - bend.length) / bend.transition, 0.0, 1.0)
        kappa += bend.curvature * 0.5 * ((1 - np.cos(np.pi * rise)) - (1 - np.cos(np.pi * fall)))
    return kappa


def reference_line(start: np.ndarray, heading: float, length: float, bends: Sequence[Bend] = ()) -> np.ndarray:
    """A fine (FINE_SPACING) reference polyline from `start` with the given bends."""
    kappa = curvature_profile(length, bends)
    return integrate_curvature(np.asarray(start, dtype=np.float64), heading, kappa, FINE_SPACING)


def straight_line(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """A fine straight polyline between two points."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    count = max(2, int(np.ceil(np.hypot(*(end - start)) / FINE_SPACING)) + 1)
    return start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)


@dataclass
class RoadDirection:
    """The roadblocks of one driving direction, in driving order; lanes per block left to right."""

    block_ids: List[str] = field(default_factory=list)
    lanes: List[List[str]] = field(default_factory=list)

    @property
    def first_lanes(self) -> List[str]:
        return self.lanes[0] if self.lanes else []

    @property
    def last_lanes(self) -> List[str]:
        return self.lanes[-1] if self.lanes else []


@dataclass
class Road:
    reference: np.ndarray
    forward: RoadDirection
    backward: RoadDirection
    lane_width: float


def split_points(length: float, block_length: float) -> np.ndarray:
    """Arc lengths that cut a road into roughly equal roadblocks no longer than `block_length`.

    A traced reference line's length carries float noise (720 m may come out as 720 + 1e-12 m); that
    noise must not add a roadblock, or per-block lane counts sized for the requested length mismatch.
    """
    count = max(1, int(np.ceil(length / block_length - BLOCK_COUNT_TOLERANCE)))
    return np.linspace(0.0, length, count + 1)


def add_direction(
    builder: MapBuilder,
    reference: np.ndarray,
    lane_counts: Sequence[int],
    cuts: np.ndarray,
    lane_width: float,
    speed_limits: Sequence[float],
) -> RoadDirection:
    """Lanes to the right of `reference`, one roadblock per interval of `cuts`, `lane_counts[k]` lanes in
    block k. Where the count drops, the rightmost lanes end without successor (a lane drop); where it
    grows, the new rightmost lanes begin without predecessor (fed by a ramp, if any)."""
    s = arc_length(reference)
    widest = max(lane_counts)
    # Offsets of the whole reference once, then cut: adjacent blocks share their boundary points exactly.
    offsets = {k: offset_polyline(reference, -k * lane_width / 2.0) for k in range(2 * widest + 1)}
    direction = RoadDirection()
    for k in range(len(cuts) - 1):
        # Cut at the nearest reference points, shared by both neighbouring blocks.
        first, last = (int(np.argmin(np.abs(s - cut))) for cut in (cuts[k], cuts[k + 1]))
        mask = slice(first, last + 1)
        if last - first < 2:
            raise MapBuildError("roadblock too short for its reference resolution")
        lane_ids = []
        for i in range(lane_counts[k]):
            left, center, right = (offsets[2 * i][mask], offsets[2 * i + 1][mask], offsets[2 * i + 2][mask])
            lane_ids.append(builder.add_lane(center, lane_width, speed_limits[k], left_boundary=left, right_boundary=right))
        builder.set_neighbors(lane_ids)
        direction.block_ids.append(builder.add_block(lane_ids, is_connector=False))
        if direction.lanes:
            for prev, nxt in zip(direction.lanes[-1], lane_ids):
                builder.link(prev, nxt)
        direction.lanes.append(lane_ids)
    return direction


def add_road(
    builder: MapBuilder,
    reference: np.ndarray,
    forward_lanes: Sequence[int] | int,
    backward_lanes: Sequence[int] | int,
    lane_width: float,
    speed_limit: float,
    block_length: float = 80.0,
    cuts: Optional[np.ndarray] = None,
) -> Road:
    """A two-way (or one-way, with 0 backward lanes) road along `reference`.

    Lane counts may be given per roadblock (forward order for both directions) to make lane drops.
    """
    length = arc_length(reference)[-1]
    cuts = split_points(length, block_length) if cuts is None else np.asarray(cuts, dtype=np.float64)
    blocks = len(cuts) - 1
    fwd = [forward_lanes] * blocks if isinstance(forward_lanes, int) else list(forward_lanes)
    bwd = [backward_lanes] * blocks if isinstance(backward_lanes, int) else list(backward_lanes)
    if len(fwd) != blocks or len(bwd) != blocks:
        raise ValueError(f"lane counts must have one entry per roadblock ({blocks})")
    limits = [speed_limit] * blocks
    forward = add_direction(builder, reference, fwd, cuts, lane_width, limits)
    backward = RoadDirection()
    if max(bwd) > 0:
        reversed_cuts = length - cuts[::-1]
        backward = add_direction(builder, reference[::-1].copy(), bwd[::-1], reversed_cuts, lane_width, limits)
    return Road(reference=reference, forward=forward, backward=backward, lane_width=lane_width)


def lane_drop_taper(builder: MapBuilder, ended_lane: str, next_lane: str, taper_length: float) -> None:
    """Drivable wedge from the end of a dropped lane to the boundary of the lane it merges into, so the
    paved area narrows gradually as on real roads."""
    ended = builder.lanes[ended_lane]
    boundary = builder.lanes[next_lane].right_boundary
    tip = min(len(boundary) - 1, int(np.searchsorted(arc_length(boundary), taper_length)))
    # Along the (possibly curved) boundary it tapers into, then straight back to the dropped lane's corner.
    builder.extra_drivable.append(np.concatenate([boundary[: tip + 1], ended.right_boundary[-1:]]))


def point_along(reference: np.ndarray, distance: float, lateral: float = 0.0) -> np.ndarray:
    """The point `distance` metres along a polyline, shifted `lateral` metres to its left."""
    s = arc_length(reference)
    i = int(np.clip(np.searchsorted(s, distance), 1, len(s) - 1))
    direction = reference[i] - reference[i - 1]
    heading = math.atan2(direction[1], direction[0])
    base = reference[i - 1] + (distance - s[i - 1]) * unit(heading)
    return base + lateral * np.array([-np.sin(heading), np.cos(heading)])


def offset_piece(reference: np.ndarray, start: float, end: float, lateral: float) -> np.ndarray:
    """The part of a fine polyline between two arc lengths, shifted `lateral` metres to its left."""
    s = arc_length(reference)
    piece = reference[(s >= start) & (s <= end)]
    return offset_polyline(piece, lateral)
