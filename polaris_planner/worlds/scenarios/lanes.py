"""Scenario types on roads without intersections: following, stopping, lane changes, speed extremes,
dense traffic and long vehicles."""

from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.lanegraph import LaneGraph
from polaris_planner.worlds.scenarios.base import (
    SPEED_LIMITS,
    PlanError,
    ScenarioPlan,
    choose,
    fill_other_lanes,
    gentle_bends,
    position_ahead,
    register,
    route_through,
    sidewalk_walkers,
)
from polaris_planner.worlds.roads import Bend
from polaris_planner.worlds.topologies import MergeParams, RoadParams, Topology, merge_world, road_world
from polaris_planner.worlds.traffic import BUS, CAR, TRUCK, Placer, VehicleKind, with_speed_factor


NEAR_FILL_RADIUS = 90.0  # m around the ego filled with dense traffic


def _road(rng: np.random.Generator, **overrides) -> Topology:
    length = overrides.pop("length", 720.0)
    params = dict(
        length=length,
        bends=gentle_bends(rng, length),
        forward_lanes=int(rng.integers(1, 4)),
        backward_lanes=int(rng.integers(0, 3)),
        lane_width=float(rng.uniform(3.3, 3.8)),
        speed_limit=choose(rng, SPEED_LIMITS[1:5]),
    )
    params.update(overrides)
    return road_world(RoadParams(**params), name=overrides.get("name", "road"))


def _forward_lanes(topo: Topology, block: int = 0) -> List[str]:
    return topo.roads["main"].forward.lanes[block]


def _background(placer: Placer, topo: Topology, rng: np.random.Generator, exclude: List[str], density: float) -> None:
    """Traffic in every lane except the excluded ones; spacing shrinks with `density` (0..1)."""
    road = topo.roads["main"]
    spacing = (8.0 + 30.0 * (1 - density), 20.0 + 60.0 * (1 - density))
    limit = placer.graph.lanes[road.forward.lanes[0][0]].speed_limit
    lanes = [lane for block in road.forward.lanes + road.backward.lanes for lane in block if lane not in exclude]
    fill_other_lanes(placer, lanes, spacing, lambda s: float(rng.uniform(0.6, 0.9)) * limit)


def _place_in_lane_chain(
    placer: Placer,
    graph: LaneGraph,
    lane_id: str,
    s: float,
    distance: float,
    speed: float,
    kind: VehicleKind = CAR,
    speed_factor: Optional[float] = None,
):
    """A vehicle `distance` metres ahead of (lane, s) along successors, optionally with its own speed factor."""
    where = position_ahead(graph, lane_id, s, distance)
    if where is None:
        return None
    driver = placer.traffic_driver()
    if speed_factor is not None:
        driver = with_speed_factor(driver, speed_factor)
    return placer.add_vehicle(where[0], where[1], speed, kind=kind, driver=driver)


def _ego_lane_traffic(placer: Placer, graph: LaneGraph, ego_lane: str, ego_s: float, behind: float, ahead_from: float, rng) -> None:
    """Traffic behind the ego and beyond the defining vehicles, in the ego's own lane chain."""
    limit = graph.lanes[ego_lane].speed_limit
    for distance in (-behind, -behind - float(rng.uniform(20.0, 40.0))):
        _place_in_lane_chain(placer, graph, ego_lane, ego_s, distance, 0.7 * limit)
    _place_in_lane_chain(placer, graph, ego_lane, ego_s, ahead_from + float(rng.uniform(30.0, 60.0)), 0.8 * limit)


def _cruise(
    rng: np.random.Generator,
    config: WorldConfig,
    topo: Topology,
    speed_share: Tuple[float, float],
    lane_id: Optional[str] = None,
    s_range: Tuple[float, float] = (15.0, 35.0),
):
    """Placer with the ego cruising in a forward lane of the first roadblock (or `lane_id`)."""
    graph = LaneGraph(topo.world)
    placer = Placer(topo, graph, rng, config)
    ego_lane = lane_id or choose(rng, _forward_lanes(topo))
    limit = graph.lanes[ego_lane].speed_limit
    ego_s = float(rng.uniform(*s_range))
    ego_speed = float(rng.uniform(*speed_share)) * limit
    route = route_through(graph, ego_lane)
    placer.add_ego(ego_lane, ego_s, ego_speed, route)
    return placer, graph, ego_lane, ego_s, ego_speed, route


def _lead(placer: Placer, graph: LaneGraph, ego_lane: str, ego_s: float, ego_speed: float, rng, kind=CAR, factor=(0.6, 0.82)):
    """A slower vehicle ahead at about the ego's following distance."""
    limit = graph.lanes[ego_lane].speed_limit
    lead_factor = float(rng.uniform(*factor))
    length = 12.0 if kind in (BUS, TRUCK) else 4.8
    gap = 5.0 + 1.6 * ego_speed + float(rng.uniform(0.0, 12.0))
    lead = _place_in_lane_chain(
        placer, graph, ego_lane, ego_s, gap + 4.0 + length / 2, min(ego_speed, lead_factor * limit), kind=kind, speed_factor=lead_factor
    )
    if lead is None:
        raise PlanError("no room for the lead vehicle")
    return gap + length


def _surroundings(placer: Placer, topo: Topology, graph: LaneGraph, rng, ego_lane: str, ego_s: float, route, ahead: float, density: float) -> None:
    _ego_lane_traffic(placer, graph, ego_lane, ego_s, 25.0, ahead, rng)
    _background(placer, topo, rng, exclude=graph.follow(ego_lane, route, graph.good_lanes(route)), density=density)
    sidewalk_walkers(placer, topo, rng, int(rng.integers(0, 4)))


@register("following_lane_with_lead")
def following_lane_with_lead(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """The ego cruises behind a slower lead in its lane on a straight or gently curved road."""
    topo = _road(rng)
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.55, 0.8))
    ahead = _lead(placer, graph, ego_lane, ego_s, ego_speed, rng)
    _surroundings(placer, topo, graph, rng, ego_lane, ego_s, route, ahead + 10.0, float(rng.uniform(0.2, 0.7)))
    return ScenarioPlan(topo, placer.cast, route)


@register("behind_long_vehicle")
def behind_long_vehicle(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """The ego follows a bus or truck (10-12.5 m) in its lane."""
    topo = _road(rng)
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.5, 0.75))
    ahead = _lead(placer, graph, ego_lane, ego_s, ego_speed, rng, kind=choose(rng, (BUS, TRUCK)), factor=(0.55, 0.8))
    _surroundings(placer, topo, graph, rng, ego_lane, ego_s, route, ahead + 10.0, float(rng.uniform(0.2, 0.6)))
    return ScenarioPlan(topo, placer.cast, route)


@register("near_multiple_vehicles")
def near_multiple_vehicles(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """Dense, slow multi-lane traffic all around the ego."""
    topo = _road(rng, forward_lanes=int(rng.integers(3, 5)), backward_lanes=int(rng.integers(2, 4)), speed_limit=choose(rng, SPEED_LIMITS[1:3]), length=600.0)
    middle = _forward_lanes(topo)[1:-1]
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.4, 0.6), lane_id=choose(rng, middle), s_range=(40.0, 60.0))
    limit = graph.lanes[ego_lane].speed_limit
    spacing = (4.0, 12.0)
    ego_xy = placer.lane_pose(ego_lane, ego_s)[0]
    lanes = [lane for block in topo.roads["main"].forward.lanes + topo.roads["main"].backward.lanes for lane in block]
    for lane_id in lanes:
        speed = lambda s: float(rng.uniform(0.4, 0.65)) * limit  # noqa: E731
        near = lambda xy: bool(np.hypot(*(xy - ego_xy)) < NEAR_FILL_RADIUS)  # noqa: E731
        placer.fill_lane(lane_id, spacing, speed, long_share=0.05, keep=near)
    return ScenarioPlan(topo, placer.cast, route)


@register("high_magnitude_speed")
def high_magnitude_speed(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """Highway driving at 50-60 mph with sparse, fast traffic."""
    length = 950.0
    topo = _road(
        rng,
        length=length,
        bends=gentle_bends(rng, length, max_curvature=1 / 700),
        forward_lanes=int(rng.integers(2, 5)),
        backward_lanes=choose(rng, (0, 2, 3)),
        lane_width=float(rng.uniform(3.6, 3.9)),
        speed_limit=choose(rng, (22.35, 24.59, 26.82)),
        block_length=120.0,
    )
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.75, 0.9))
    limit = graph.lanes[ego_lane].speed_limit
    road = topo.roads["main"]
    own = set(graph.follow(ego_lane, route, graph.good_lanes(route)))
    for lane_id in [lane for block in road.forward.lanes + road.backward.lanes for lane in block]:
        if lane_id in own:
            continue
        placer.fill_lane(lane_id, (40.0, 110.0), lambda s: float(rng.uniform(0.8, 0.95)) * limit, long_share=0.1)
    _place_in_lane_chain(placer, graph, ego_lane, ego_s, float(rng.uniform(90.0, 160.0)), 0.93 * limit, speed_factor=0.96)
    return ScenarioPlan(topo, placer.cast, route)


@register("high_lateral_acceleration")
def high_lateral_acceleration(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """Tight S-bends (radius 40-70 m) taken at the speed the comfort bound allows."""
    sign = choose(rng, (-1.0, 1.0))
    first = float(rng.uniform(70.0, 120.0))
    bends = []
    cursor = first
    for k in range(3):
        radius = float(rng.uniform(40.0, 70.0))
        arc = float(rng.uniform(40.0, 70.0))
        bends.append(Bend(cursor, arc, sign * (-1) ** k / radius, transition=30.0))
        cursor += arc + 60.0 + float(rng.uniform(20.0, 60.0))
    topo = _road(
        rng,
        length=max(cursor + 150.0, 650.0),
        bends=tuple(bends),
        forward_lanes=int(rng.integers(1, 3)),
        backward_lanes=int(rng.integers(0, 2)),
        speed_limit=choose(rng, SPEED_LIMITS[3:5]),
    )
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.6, 0.75), s_range=(10.0, 30.0))
    road = topo.roads["main"]
    own = set(graph.follow(ego_lane, route, graph.good_lanes(route)))
    limit = graph.lanes[ego_lane].speed_limit
    for lane_id in [lane for block in road.forward.lanes + road.backward.lanes for lane in block]:
        if lane_id not in own:
            placer.fill_lane(lane_id, (40.0, 100.0), lambda s: float(rng.uniform(0.6, 0.8)) * limit)
    return ScenarioPlan(topo, placer.cast, route)


@register("low_magnitude_speed")
def low_magnitude_speed(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """Slow driving: along a car park aisle between parked cars, or behind a crawling lead."""
    if rng.random() < 0.6:
        topo = _road(
            rng,
            length=450.0,
            forward_lanes=int(rng.integers(1, 3)),
            backward_lanes=1,
            carpark=(40.0, float(rng.uniform(130.0, 160.0))),
            carpark_speed_limit=float(rng.uniform(2.5, 3.6)),
        )
        aisle = topo.aisle_lanes[0]
        placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.3, 0.7), lane_id=aisle, s_range=(6.0, 15.0))
        placer.parked(int(len(topo.slots) * rng.uniform(0.4, 0.8)))
        _background(placer, topo, rng, exclude=[], density=float(rng.uniform(0.2, 0.6)))
        return ScenarioPlan(topo, placer.cast, route)
    topo = _road(rng, forward_lanes=1, speed_limit=choose(rng, SPEED_LIMITS[0:3]))
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.1, 0.2))
    ahead = _lead(placer, graph, ego_lane, ego_s, ego_speed, rng, factor=(0.1, 0.2))
    _surroundings(placer, topo, graph, rng, ego_lane, ego_s, route, ahead + 10.0, float(rng.uniform(0.2, 0.5)))
    return ScenarioPlan(topo, placer.cast, route)


def _lane_drop_change(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    lanes = int(rng.integers(2, 4))
    drop_block = 4
    counts = tuple([lanes] * drop_block + [lanes - 1] * (9 - drop_block))
    topo = _road(rng, forward_lanes=counts, length=720.0)
    right = _forward_lanes(topo, 0)[-1]
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.55, 0.8), lane_id=right, s_range=(85.0, 110.0))
    _surroundings(placer, topo, graph, rng, ego_lane, ego_s, route, 60.0, float(rng.uniform(0.1, 0.4)))
    return ScenarioPlan(topo, placer.cast, route)


def _blocked_change(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    topo = _road(rng, forward_lanes=int(rng.integers(2, 4)))
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(rng, config, topo, (0.5, 0.75))
    distance = float(rng.uniform(80.0, 120.0))
    where = position_ahead(graph, ego_lane, ego_s, distance)
    if where is None:
        raise PlanError("road too short for the blocking vehicle")
    xy, heading = placer.lane_pose(*where)
    if not placer.add_static(xy, heading, kind=choose(rng, (CAR, TRUCK))):
        raise PlanError("no room for the blocking vehicle")
    _surroundings(placer, topo, graph, rng, ego_lane, ego_s, route, distance + 20.0, float(rng.uniform(0.1, 0.4)))
    return ScenarioPlan(topo, placer.cast, route)


def _merge_change(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    limit = choose(rng, SPEED_LIMITS[3:6])
    topo = merge_world(
        MergeParams(
            main_length=720.0,
            main_lanes=int(rng.integers(1, 3)),
            backward_lanes=choose(rng, (0, 2)),
            speed_limit=limit,
            ramp_speed_limit=limit,
            block_length=120.0,
            merge_block=2,
            ramp_angle=float(rng.uniform(0.12, 0.22)),
        )
    )
    lane_id = topo.roads["ramp"].forward.lanes[-1][0]
    ramp_length = float(np.linalg.norm(np.diff(topo.world.lanes[lane_id].centerline, axis=0), axis=1).sum())
    placer, graph, ego_lane, ego_s, ego_speed, route = _cruise(
        rng, config, topo, (0.6, 0.8), lane_id=lane_id, s_range=(ramp_length - 60.0, ramp_length - 30.0)
    )
    main = topo.roads["main"]
    limit = graph.lanes[main.forward.lanes[0][0]].speed_limit
    for lane_id in [lane for block in main.forward.lanes + main.backward.lanes for lane in block]:
        placer.fill_lane(lane_id, (40.0, 100.0), lambda s: float(rng.uniform(0.7, 0.9)) * limit)
    return ScenarioPlan(topo, placer.cast, route)


@register("changing_lane")
def changing_lane(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """A lane change the route or the road requires: the ego's lane drops, a stopped vehicle blocks it,
    or the ego merges from an on-ramp's acceleration lane."""
    variant = choose(rng, (_lane_drop_change, _blocked_change, _merge_change))
    return variant(rng, config)
