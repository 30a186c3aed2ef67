"""Junctions: signalised 4-way and T intersections with turning connectors, stop lines and crosswalks;
connectors in general (quintic Beziers with zero end curvature, so lanes join without curvature jumps).

Each inbound approach ("leg") is one signal group and gets a protected phase of its own (split
phasing): movements that cross or merge are never green together, so traffic needs no gap-acceptance
inside the box; pedestrians get an exclusive phase (see `signals.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from shapely.geometry import LineString, MultiPoint, Polygon

from polaris_planner.worlds.geometry import arc_length, left_normal, quintic_bezier, unit, wrap_angle
from polaris_planner.worlds.mapbuild import MapBuildError, MapBuilder, open_exterior_ring
from polaris_planner.worlds.roads import FINE_SPACING, Road, add_road, straight_line

TURN_HANDLE = 0.3  # Bezier handle per metre of tangent-to-corner distance: lowest peak curvature rate
STRAIGHT_HANDLE = 0.2  # handle per metre of chord for nearly straight connectors (uniform parameter speed)
STOP_LINE_DEPTH = 0.6  # m
KERB_OFFSET = 0.6  # m beyond a crosswalk's end where pedestrians wait


@dataclass(frozen=True)
class Crossing:
    """A pedestrian crossing: the crosswalk polygon id and the kerb points pedestrians walk between."""

    area_id: str
    start: np.ndarray
    end: np.ndarray
    signalised: bool


def end_heading(xy: np.ndarray, at_end: bool) -> float:
    delta = xy[-1] - xy[-2] if at_end else xy[1] - xy[0]
    return float(math.atan2(delta[1], delta[0]))


def connector_curve(start: np.ndarray, start_heading: float, end: np.ndarray, end_heading_: float) -> np.ndarray:
    """Fine centerline of a connector between two lane ends, curvature-continuous with both lanes."""
    chord = float(np.hypot(*(end - start)))
    turn = float(wrap_angle(end_heading_ - start_heading))
    if abs(turn) < math.radians(30.0):
        handle_start = handle_end = STRAIGHT_HANDLE * chord
    else:
        # Distances from each end to the intersection of the two tangent lines.
        t0, t1 = unit(start_heading), unit(end_heading_)
        # start + d0 t0 = corner = end - d1 t1, solved by Cramer's rule (no LAPACK: bit-stable results).
        rhs = end - start
        det = t0[0] * t1[1] - t0[1] * t1[0]
        d0 = (rhs[0] * t1[1] - rhs[1] * t1[0]) / det
        d1 = (t0[0] * rhs[1] - t0[1] * rhs[0]) / det
        if d0 <= 0.0 or d1 <= 0.0:
            raise MapBuildError("connector ends do not face each other")
        handle_start, handle_end = TURN_HANDLE * d0, TURN_HANDLE * d1
    rough = quintic_bezier(start, start_heading, end, end_heading_, handle_start, handle_end, 400)
    count = max(8, int(math.ceil(arc_length(rough)[-1] / FINE_SPACING)) + 1)
    dense = quintic_bezier(start, start_heading, end, end_heading_, handle_start, handle_end, 4 * count)
    s = arc_length(dense)
    targets = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(targets, s, dense[:, 0]), np.interp(targets, s, dense[:, 1])], axis=1)


def add_connector(builder: MapBuilder, from_lane: str, to_lane: str, speed_limit: Optional[float] = None) -> str:
    """A lane connector from the end of `from_lane` to the start of `to_lane` (roadblock set by caller)."""
    a, b = builder.lanes[from_lane], builder.lanes[to_lane]
    curve = connector_curve(a.centerline[-1], end_heading(a.centerline, True), b.centerline[0], end_heading(b.centerline, False))
    limit = min(a.speed_limit, b.speed_limit) if speed_limit is None else speed_limit
    width = 0.5 * (builder.lane_width[from_lane] + builder.lane_width[to_lane])
    connector = builder.add_lane(curve, width, limit, is_connector=True)
    builder.link(from_lane, connector)
    builder.link(connector, to_lane)
    return connector


@dataclass(frozen=True)
class LegSpec:
    """One arm of an intersection: outward direction (rad), lane counts, length, speed limit."""

    angle: float
    lanes_in: int
    lanes_out: int
    length: float
    speed_limit: float


@dataclass
class Leg:
    spec: LegSpec
    road: Road  # forward = outbound (away from the centre), backward = inbound

    @property
    def inbound(self) -> List[str]:
        return self.road.backward.last_lanes

    @property
    def outbound(self) -> List[str]:
        return self.road.forward.first_lanes


@dataclass
class Intersection:
    center: np.ndarray
    legs: List[Leg]
    signalised: bool
    connectors: Dict[Tuple[int, int], List[str]] = field(default_factory=dict)  # (in leg, out leg) -> ids
    turns: Dict[str, str] = field(default_factory=dict)  # connector id -> "left" / "straight" / "right"
    crossings: List[Crossing] = field(default_factory=list)
    stop_line_of_leg: Dict[int, str] = field(default_factory=dict)

    def movement(self, in_leg: int, turn: str) -> Optional[int]:
        """The outbound leg reached from `in_leg` by `turn`, if that movement exists."""
        for (k, m), ids in self.connectors.items():
            if k == in_leg and self.turns[ids[0]] == turn:
                return m
        return None


def classify_turn(in_heading: float, out_heading: float) -> str:
    relative = float(wrap_angle(out_heading - in_heading))
    if abs(relative) < math.radians(45.0):
        return "straight"
    return "left" if relative > 0 else "right"


def movement_lane_pairs(turn: str, lanes_in: int, lanes_out: int) -> List[Tuple[int, int]]:
    """Which inbound lane feeds which outbound lane: left turns from the innermost lane, right turns
    from the outermost, straight lane-by-lane (no two connectors of a movement end on the same lane)."""
    if turn == "left":
        return [(0, 0)]
    if turn == "right":
        return [(lanes_in - 1, lanes_out - 1)]
    return [(i, i) for i in range(min(lanes_in, lanes_out))]


def add_intersection(
    builder: MapBuilder,
    center: np.ndarray,
    legs: Sequence[LegSpec],
    lane_width: float,
    box_radius: float,
    crosswalk_width: float,
    signalised: bool = True,
    crosswalks: bool = True,
) -> Intersection:
    """Legs as two-way roads starting `box_radius` (+ crosswalk) from `center`, fully connected by
    left/straight/right connectors, one connector roadblock per (inbound, outbound) leg pair."""
    center = np.asarray(center, dtype=np.float64)
    stop_radius = box_radius + (crosswalk_width + 1.0 if crosswalks else 0.5)
    built: List[Leg] = []
    for spec in legs:
        direction = unit(spec.angle)
        start = center + stop_radius * direction
        reference = straight_line(start, start + spec.length * direction)
        road = add_road(builder, reference, spec.lanes_out, spec.lanes_in, lane_width, spec.speed_limit)
        built.append(Leg(spec, road))
    junction = Intersection(center=center, legs=built, signalised=signalised)
    for k, leg_in in enumerate(built):
        in_heading = leg_in.spec.angle + math.pi
        for m, leg_out in enumerate(built):
            if m == k:
                continue
            turn = classify_turn(in_heading, leg_out.spec.angle)
            pairs = movement_lane_pairs(turn, len(leg_in.inbound), len(leg_out.outbound))
            ids = []
            for i, j in pairs:
                connector = add_connector(builder, leg_in.inbound[i], leg_out.outbound[j])
                junction.turns[connector] = turn
                if signalised:
                    builder.control(connector, k)
                ids.append(connector)
            builder.add_block(ids, is_connector=True)
            junction.connectors[(k, m)] = ids
    _add_stop_lines(builder, junction)
    if crosswalks:
        _add_crosswalks(builder, junction, box_radius, crosswalk_width, lane_width, signalised)
    hull = _connector_hull(builder, junction)
    builder.add_area("intersection", hull)
    builder.junction_connectors.update(junction.turns)
    return junction


def _add_stop_lines(builder: MapBuilder, junction: Intersection) -> None:
    for k, leg in enumerate(junction.legs):
        lanes = [builder.lanes[i] for i in leg.inbound]
        left, right = lanes[0].left_boundary, lanes[-1].right_boundary
        depth = int(math.ceil(STOP_LINE_DEPTH / FINE_SPACING))
        ring = np.concatenate([left[-depth - 1 :], right[-depth - 1 :][::-1]])
        governed = [c for (i, _), ids in junction.connectors.items() if i == k for c in ids]
        junction.stop_line_of_leg[k] = builder.add_area("stop_line", ring, governed)


def _add_crosswalks(
    builder: MapBuilder, junction: Intersection, box_radius: float, width: float, lane_width: float, signalised: bool
) -> None:
    for k, leg in enumerate(junction.legs):
        u, n = unit(leg.spec.angle), left_normal(leg.spec.angle)
        half = lane_width * max(leg.spec.lanes_in, leg.spec.lanes_out) + 0.5
        near, far = box_radius + 0.5, box_radius + 0.5 + width
        c = junction.center
        ring = np.stack([c + near * u - half * n, c + far * u - half * n, c + far * u + half * n, c + near * u + half * n])
        crossing_ids = [ids for (i, j), ids in junction.connectors.items() if i == k or j == k]
        area_id = builder.add_area("crosswalk", ring, [c_id for ids in crossing_ids for c_id in ids])
        mid = c + 0.5 * (near + far) * u
        junction.crossings.append(Crossing(area_id, mid - (half + KERB_OFFSET) * n, mid + (half + KERB_OFFSET) * n, signalised))


def _connector_hull(builder: MapBuilder, junction: Intersection) -> np.ndarray:
    points = [builder.lanes[c].left_boundary for ids in junction.connectors.values() for c in ids]
    points += [builder.lanes[c].right_boundary for ids in junction.connectors.values() for c in ids]
    return open_exterior_ring(MultiPoint(np.concatenate(points)).convex_hull)


def add_zebra_crossing(builder: MapBuilder, road: Road, distance: float, width: float, stop_gap: float) -> Crossing:
    """An unsignalised crosswalk across a straight stretch of `road`, `distance` metres along its
    reference, with a stop line `stop_gap` metres before it for each driving direction."""
    s = arc_length(road.reference)
    i = int(np.clip(np.searchsorted(s, distance), 1, len(s) - 2))
    delta = road.reference[i + 1] - road.reference[i - 1]
    heading = math.atan2(delta[1], delta[0])
    u, n = unit(heading), left_normal(heading)
    base = road.reference[i]
    right = max(len(b) for b in road.forward.lanes) * road.lane_width + 0.5
    left = max((len(b) for b in road.backward.lanes), default=0) * road.lane_width + 0.5
    ring = np.stack([base - right * n, base + width * u - right * n, base + width * u + left * n, base + left * n])
    forward = [lane for block in road.forward.lanes for lane in block]
    backward = [lane for block in road.backward.lanes for lane in block]
    area_id = builder.add_area("crosswalk", ring, _lanes_crossing(builder, forward + backward, ring))
    # Forward traffic (right of the reference) stops before the near edge, backward traffic before the far one.
    near = base - stop_gap * u
    strip = np.stack([near, near - right * n, near - right * n - STOP_LINE_DEPTH * u, near - STOP_LINE_DEPTH * u])
    builder.add_area("stop_line", strip, _lanes_crossing(builder, forward, strip))
    if backward:
        far = base + (width + stop_gap) * u
        strip = np.stack([far, far + left * n, far + left * n + STOP_LINE_DEPTH * u, far + STOP_LINE_DEPTH * u])
        builder.add_area("stop_line", strip, _lanes_crossing(builder, backward, strip))
    mid = base + 0.5 * width * u
    return Crossing(area_id, mid - (right + KERB_OFFSET) * n, mid + (left + KERB_OFFSET) * n, signalised=False)


def _lanes_crossing(builder: MapBuilder, lane_ids: Sequence[str], ring: np.ndarray) -> List[str]:
    """The lanes whose centerline passes through a polygon (the ones a stop line or crosswalk governs)."""
    area = Polygon(ring)
    return [i for i in lane_ids if LineString(builder.lanes[i].centerline).intersects(area)]
