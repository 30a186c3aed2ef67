"""Scenario types around vulnerable road users and kerbside activity: waiting at a zebra crossing,
driving through a pick-up/drop-off zone."""

from __future__ import annotations

import numpy as np

from polaris_planner.scene.schema import VehicleParameters
from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.lanegraph import LaneGraph
from polaris_planner.worlds.scenarios.base import (
    SPEED_LIMITS,
    PlanError,
    ScenarioPlan,
    choose,
    crossing_pedestrian,
    position_ahead,
    register,
    route_through,
    sidewalk_walkers,
)
from polaris_planner.worlds.topologies import RoadParams, road_world
from polaris_planner.worlds.traffic import CAR, VAN, Placer





CROSSING_SPEED = (0.85, 1.15)  # m/s of the pedestrians the ego waits for
EGO_FRONT = VehicleParameters().front_length


@register("waiting_for_pedestrian_to_cross")
def waiting_for_pedestrian(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """Pedestrians step onto a zebra crossing while the ego can still stop comfortably; the ego (and
    everyone else) waits before the crosswalk until it is clear."""
    zebra_at = float(rng.uniform(130.0, 170.0))
    topo = road_world(
        RoadParams(
            length=600.0,
            forward_lanes=int(rng.integers(1, 3)),
            backward_lanes=int(rng.integers(1, 3)),
            lane_width=float(rng.uniform(3.2, 3.6)),
            speed_limit=choose(rng, SPEED_LIMITS[0:2]),
            zebra_at=zebra_at,
        ),
        name="zebra",
    )
    graph = LaneGraph(topo.world)
    placer = Placer(topo, graph, rng, config)
    lane_id = choose(rng, topo.roads["main"].forward.lanes[0])
    limit = graph.lanes[lane_id].speed_limit
    cruise = config.expert.driver.speed_factor * limit
    ego_speed = float(rng.uniform(0.85, 1.0)) * cruise
    # The first pedestrian is due 2.5-4.5 s into the log, a little before the ego would be within the
    # distance that pedestrians leave vehicles to stop (see the simulation): the ego has to wait for it.
    due = float(rng.uniform(2.5, 4.5))
    stopping = config.traffic.pedestrian_stopping_distance(cruise)
    ego_s = zebra_at - EGO_FRONT - stopping - float(rng.uniform(0.5, 6.0)) - 0.5 * (ego_speed + cruise) * due
    route = route_through(graph, lane_id)
    placer.add_ego(lane_id, ego_s, ego_speed, route)
    for _ in range(int(rng.integers(1, 3))):
        ped = crossing_pedestrian(topo, 0, rng, due, bool(rng.random() < 0.4), float(rng.uniform(*CROSSING_SPEED)))
        placer.add_pedestrian(ped)
        due += float(rng.uniform(0.5, 1.5))
    # Other traffic is past the crossing, or reaches it only after the pedestrians (the road runs along x).
    ego_x = placer.lane_pose(lane_id, ego_s)[0][0]
    late = zebra_at + limit * (due + 12.0)

    def clear_forward(xy: np.ndarray) -> bool:
        return bool(xy[0] < ego_x - 10.0 or xy[0] > zebra_at + 10.0)

    def clear_backward(xy: np.ndarray) -> bool:
        return bool(xy[0] < zebra_at - 10.0 or xy[0] > late)

    road = topo.roads["main"]
    for lanes, keep in ((road.forward.lanes, clear_forward), (road.backward.lanes, clear_backward)):
        for lane in [lane for block in lanes for lane in block if lane != lane_id]:
            placer.fill_lane(lane, (25.0, 70.0), lambda s: float(rng.uniform(0.6, 0.9)) * limit, keep=keep)
    behind = position_ahead(graph, lane_id, ego_s, -float(rng.uniform(25.0, 45.0)))
    if behind is not None:
        placer.add_vehicle(behind[0], behind[1], ego_speed * 0.9)
    sidewalk_walkers(placer, topo, rng, int(rng.integers(0, 4)))
    return ScenarioPlan(topo, placer.cast, route)


@register("traversing_pickup_dropoff")
def traversing_pickup_dropoff(rng: np.random.Generator, config: WorldConfig) -> ScenarioPlan:
    """The ego drives through a kerbside pick-up/drop-off zone with cars standing in its bay."""
    start = float(rng.uniform(90.0, 140.0))
    topo = road_world(
        RoadParams(
            length=600.0,
            forward_lanes=int(rng.integers(1, 3)),
            backward_lanes=int(rng.integers(0, 3)),
            lane_width=float(rng.uniform(3.3, 3.7)),
            speed_limit=choose(rng, SPEED_LIMITS[0:3]),
            pickup_dropoff=(start, float(rng.uniform(45.0, 70.0))),
        ),
        name="pickup_dropoff",
    )
    graph = LaneGraph(topo.world)
    placer = Placer(topo, graph, rng, config)
    lane_id = topo.roads["main"].forward.lanes[0][-1]  # the kerbside lane
    limit = graph.lanes[lane_id].speed_limit
    ego_speed = float(rng.uniform(0.5, 0.8)) * limit
    ego_s = float(rng.uniform(20.0, 60.0))
    route = route_through(graph, lane_id)
    placer.add_ego(lane_id, ego_s, ego_speed, route)
    if placer.parked(int(rng.integers(1, len(topo.slots) + 1)), kind=choose(rng, (CAR, VAN))) == 0:
        raise PlanError("no vehicle stands in the bay")
    road = topo.roads["main"]
    for block in road.forward.lanes + road.backward.lanes:
        for lane in block:
            if lane != lane_id:
                placer.fill_lane(lane, (20.0, 60.0), lambda s: float(rng.uniform(0.6, 0.9)) * limit)
    ahead = position_ahead(graph, lane_id, ego_s, float(rng.uniform(60.0, 110.0)))
    if ahead is not None:
        placer.add_vehicle(ahead[0], ahead[1], 0.8 * limit)
    sidewalk_walkers(placer, topo, rng, int(rng.integers(1, 5)))
    return ScenarioPlan(topo, placer.cast, route)
