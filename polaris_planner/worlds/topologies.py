"""Road layouts: multi-lane roads (straight, curved, with lane drops, zebra crossings, pick-up/drop-off
bays, car parks), on-ramp merges, and signalised 4-way / T intersections.

Each builder returns a `Topology`: the finished map plus the handles scenario types need (roads,
the intersection, crossings, parking slots). All layouts are built around the origin of a local
frame; the generator moves and rotates the whole world afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from polaris_planner.worlds.geometry import arc_length, resample, unit
from polaris_planner.worlds.junctions import (
    Crossing,
    Intersection,
    LegSpec,
    add_connector,
    add_intersection,
    add_zebra_crossing,
)
from polaris_planner.worlds.mapbuild import OUTLINE_SPACING, MapBuilder, WorldMap
from polaris_planner.worlds.roads import (
    Bend,
    Road,
    add_road,
    lane_drop_taper,
    offset_piece,
    point_along,
    reference_line,
    split_points,
    straight_line,
)


BAY_DEPTH = 3.0  # m of a kerbside pick-up/drop-off bay


@dataclass
class Slot:
    """A place where a parked vehicle fits (bay or stall): centre and heading."""

    center: np.ndarray
    heading: float


@dataclass
class Topology:
    name: str
    world: WorldMap
    roads: Dict[str, Road]
    crossings: List[Crossing] = field(default_factory=list)
    intersection: Optional[Intersection] = None
    slots: List[Slot] = field(default_factory=list)
    aisle_lanes: List[str] = field(default_factory=list)
    kerb_setback: float = 0.0  # m the right-hand kerb lies beyond the outer lane (a kerbside bay)


@dataclass(frozen=True)
class RoadParams:
    """A road along a reference line from the origin heading east. Lane counts per roadblock make drops."""

    length: float = 600.0
    bends: Tuple[Bend, ...] = ()
    forward_lanes: Tuple[int, ...] | int = 2
    backward_lanes: int = 1
    lane_width: float = 3.5
    speed_limit: float = 13.41
    block_length: float = 80.0
    zebra_at: Optional[float] = None  # m along the reference
    crosswalk_width: float = 4.0
    pickup_dropoff: Optional[Tuple[float, float]] = None  # (start, length) of a kerbside bay on the right
    carpark: Optional[Tuple[float, float]] = None  # (start, length) of a car park beside the road, on the right
    carpark_speed_limit: float = 3.5


def road_world(params: RoadParams, name: str = "road") -> Topology:
    builder = MapBuilder()
    reference = reference_line(np.zeros(2), 0.0, params.length, params.bends)
    road = add_road(
        builder,
        reference,
        params.forward_lanes,
        params.backward_lanes,
        params.lane_width,
        params.speed_limit,
        params.block_length,
    )
    _add_lane_drop_tapers(builder, road)
    topo_slots: List[Slot] = []
    crossings: List[Crossing] = []
    aisles: List[str] = []
    if params.zebra_at is not None:
        crossings.append(add_zebra_crossing(builder, road, params.zebra_at, params.crosswalk_width, stop_gap=1.0))
    if params.pickup_dropoff is not None:
        topo_slots += _add_pickup_dropoff(builder, road, *params.pickup_dropoff)
    if params.carpark is not None:
        slots, aisles = _add_carpark(builder, road, *params.carpark, params.carpark_speed_limit)
        topo_slots += slots
    world = builder.finish()
    setback = BAY_DEPTH if params.pickup_dropoff is not None else 0.0
    return Topology(name, world, {"main": road}, crossings=crossings, slots=topo_slots, aisle_lanes=aisles, kerb_setback=setback)


def _add_lane_drop_tapers(builder: MapBuilder, road: Road) -> None:
    for direction in (road.forward, road.backward):
        for before, after in zip(direction.lanes[:-1], direction.lanes[1:]):
            for lane_id in before[len(after) :]:
                lane_drop_taper(builder, lane_id, after[-1], taper_length=30.0)


def _right_edge_offset(road: Road) -> float:
    return -max(len(b) for b in road.forward.lanes) * road.lane_width


def _add_pickup_dropoff(builder: MapBuilder, road: Road, start: float, length: float) -> List[Slot]:
    """A kerbside bay (3 m deep, tapered ends) on the right of the forward lanes; the pick-up/drop-off
    area covers the bay and the lane beside it. Returns slots for vehicles standing in the bay."""
    edge = _right_edge_offset(road)
    depth, taper = BAY_DEPTH, 8.0
    outer = [point_along(road.reference, start, edge), point_along(road.reference, start + taper, edge - depth)]
    outer += [point_along(road.reference, start + length - taper, edge - depth), point_along(road.reference, start + length, edge)]
    samples = np.linspace(start, start + length, 12)
    inner_edge = [point_along(road.reference, d, edge) for d in samples]
    builder.extra_drivable.append(np.stack(outer + inner_edge[::-1][1:-1]))
    lane_edge = [point_along(road.reference, d, edge + road.lane_width) for d in samples]
    area = np.stack([point_along(road.reference, start, edge), *outer[1:3], point_along(road.reference, start + length, edge)] + lane_edge[::-1])
    covered = [lane for block in road.forward.lanes for lane in block]
    builder.add_area("pickup_dropoff", area, covered)
    slots = []
    for d in np.arange(start + taper + 4.0, start + length - taper - 3.0, 7.5):
        center = point_along(road.reference, d, edge - depth / 2)
        heading = _heading_at(road.reference, d)
        slots.append(Slot(center, heading))
    return slots


def _add_carpark(builder: MapBuilder, road: Road, start: float, length: float, speed_limit: float) -> Tuple[List[Slot], List[str]]:
    """A car park beside the road: a one-way aisle lane parallel to the road, perpendicular stalls on both
    sides, joined to the road's rightmost lane by a connector at its far end."""
    edge = _right_edge_offset(road)
    stall_depth, aisle_width, gap = 5.5, 6.0, 3.0
    near = edge - gap
    aisle_offset = near - stall_depth - aisle_width / 2
    far = near - 2 * stall_depth - aisle_width
    aisle = offset_piece(road.reference, start, start + length, aisle_offset)
    aisle_lane = builder.add_lane(aisle, aisle_width, speed_limit)
    builder.add_block([aisle_lane], is_connector=False)
    ring = np.concatenate(
        [
            resample(offset_piece(road.reference, start, start + length, near), OUTLINE_SPACING),
            resample(offset_piece(road.reference, start, start + length, far), OUTLINE_SPACING)[::-1],
        ]
    )
    builder.add_area("carpark", ring, [aisle_lane])
    # Join the road's rightmost lane in the first roadblock that starts beyond the aisle's end.
    exit_lane = _lane_starting_after(builder, road, start + length + 20.0)
    if exit_lane is not None:
        connector = add_connector(builder, aisle_lane, exit_lane, speed_limit)
        builder.add_block([connector], is_connector=True)
    slots = []
    for d in np.arange(start + 3.0, start + length - 3.0, 2.9):
        heading = _heading_at(road.reference, d)
        for lateral, facing in ((near - stall_depth / 2, -math.pi / 2), (far + stall_depth / 2, math.pi / 2)):
            slots.append(Slot(point_along(road.reference, d, lateral), heading + facing))
    return slots, [aisle_lane]


def _lane_starting_after(builder: MapBuilder, road: Road, distance: float) -> Optional[str]:
    for lanes in road.forward.lanes:
        first = builder.lanes[lanes[-1]].centerline[0]
        direction = unit(_heading_at(road.reference, 0.0))
        s = float((first[0] - road.reference[0, 0]) * direction[0] + (first[1] - road.reference[0, 1]) * direction[1])
        if s >= distance:
            return lanes[-1]
    return None


def _heading_at(reference: np.ndarray, distance: float) -> float:
    s = arc_length(reference)
    i = int(np.clip(np.searchsorted(s, distance), 1, len(s) - 1))
    d = reference[i] - reference[i - 1]
    return float(math.atan2(d[1], d[0]))


@dataclass(frozen=True)
class MergeParams:
    """A main road whose roadblock `merge_block` gains an acceleration lane fed by a one-lane on-ramp; the
    lane ends (drops) at the end of that block."""

    main_length: float = 600.0
    main_lanes: int = 2
    backward_lanes: int = 0
    lane_width: float = 3.6
    speed_limit: float = 17.88
    block_length: float = 80.0
    merge_block: int = 3
    ramp_length: float = 200.0
    ramp_angle: float = math.radians(10.0)
    ramp_speed_limit: float = 15.65


def merge_world(params: MergeParams, name: str = "merge") -> Topology:
    builder = MapBuilder()
    reference = reference_line(np.zeros(2), 0.0, params.main_length)
    cuts = split_points(params.main_length, params.block_length)
    counts = [params.main_lanes] * (len(cuts) - 1)
    counts[params.merge_block] = params.main_lanes + 1
    road = add_road(
        builder, reference, tuple(counts), params.backward_lanes, params.lane_width, params.speed_limit, cuts=cuts
    )
    _add_lane_drop_tapers(builder, road)
    accel_lane = road.forward.lanes[params.merge_block][-1]
    start = builder.lanes[accel_lane].centerline[0]
    # The ramp ends 40 m upstream of the acceleration lane, set off to the right, angled towards the road.
    ramp_end = start + np.array([-40.0, -4.0])
    direction = unit(params.ramp_angle)
    ramp_ref = straight_line(ramp_end - params.ramp_length * direction, ramp_end)
    ramp = add_road(builder, ramp_ref, 1, 0, params.lane_width, params.ramp_speed_limit, params.block_length)
    connector = add_connector(builder, ramp.forward.last_lanes[0], accel_lane, params.ramp_speed_limit)
    builder.add_block([connector], is_connector=True)
    world = builder.finish()
    return Topology(name, world, {"main": road, "ramp": ramp})


@dataclass(frozen=True)
class IntersectionParams:
    """Legs around the origin. `angles` are outward directions; lane counts per leg."""

    angles: Tuple[float, ...] = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
    lanes_in: Tuple[int, ...] = (2, 2, 2, 2)
    lanes_out: Tuple[int, ...] = (2, 2, 2, 2)
    leg_length: Tuple[float, ...] = (260.0, 260.0, 260.0, 260.0)
    speed_limit: float = 13.41
    lane_width: float = 3.5
    box_margin: float = 5.0  # m added to the widest leg's half width to give the box radius
    crosswalk_width: float = 4.0
    crosswalks: bool = True


def intersection_world(params: IntersectionParams, name: str = "intersection") -> Topology:
    builder = MapBuilder()
    half_width = max(max(a, b) for a, b in zip(params.lanes_in, params.lanes_out)) * params.lane_width
    box_radius = half_width + params.box_margin
    legs = [
        LegSpec(angle, n_in, n_out, length, params.speed_limit)
        for angle, n_in, n_out, length in zip(params.angles, params.lanes_in, params.lanes_out, params.leg_length)
    ]
    junction = add_intersection(
        builder,
        np.zeros(2),
        legs,
        params.lane_width,
        box_radius,
        params.crosswalk_width,
        signalised=True,
        crosswalks=params.crosswalks,
    )
    world = builder.finish()
    roads = {f"leg{k}": leg.road for k, leg in enumerate(junction.legs)}
    return Topology(name, world, roads, crossings=list(junction.crossings), intersection=junction)


def lateral_point(road: Road, distance: float, lateral: float) -> np.ndarray:
    """A point `distance` along the road's reference, `lateral` metres to its left."""
    return point_along(road.reference, distance, lateral)



def sidewalk_offsets(road: Road, kerb_setback: float = 0.0) -> Tuple[float, float]:
    """Lateral offsets (right, left) of the two sidewalks, 2 m beyond the outermost lanes (and bays)."""
    right = _right_edge_offset(road) - kerb_setback - 2.0
    left = max((len(b) for b in road.backward.lanes), default=0) * road.lane_width + 2.0
    return right, left


