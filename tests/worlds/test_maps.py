"""Every road layout yields a consistent lane graph and a drivable area that covers it."""

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from polaris_planner.worlds.mapbuild import open_exterior_ring
from polaris_planner.worlds.roads import Bend, split_points
from polaris_planner.worlds.topologies import (
    IntersectionParams,
    MergeParams,
    RoadParams,
    intersection_world,
    merge_world,
    road_world,
)

LAYOUTS = {
    "curved_two_way": lambda: road_world(RoadParams(length=400, bends=(Bend(80, 60, 1 / 60, 30), Bend(250, 40, -1 / 80, 30)))),
    "lane_drop": lambda: road_world(RoadParams(length=400, forward_lanes=(3, 3, 2, 2, 2), backward_lanes=1)),
    "zebra_and_bays": lambda: road_world(
        RoadParams(length=420, forward_lanes=2, zebra_at=60.0, pickup_dropoff=(110.0, 60.0), carpark=(200.0, 100.0))
    ),
    "merge": lambda: merge_world(MergeParams()),
    "four_way": lambda: intersection_world(IntersectionParams(lanes_in=(2, 1, 3, 2), lanes_out=(2, 2, 1, 1))),
    "t_junction": lambda: intersection_world(
        IntersectionParams(angles=(0.1, math.pi / 2, math.pi), lanes_in=(2, 1, 2), lanes_out=(1, 2, 2), leg_length=(150, 150, 150))
    ),
}


@pytest.fixture(params=sorted(LAYOUTS), scope="module")
def topo(request):
    return LAYOUTS[request.param]()


def test_lane_graph_links_are_symmetric(topo):
    lanes = topo.world.lanes
    for lane in lanes.values():
        for nxt in lane.successors:
            assert lane.id in lanes[nxt].predecessors
        for prev in lane.predecessors:
            assert lane.id in lanes[prev].successors
        if lane.left_neighbor:
            assert lanes[lane.left_neighbor].right_neighbor == lane.id
        if lane.right_neighbor:
            assert lanes[lane.right_neighbor].left_neighbor == lane.id


def test_lanes_join_without_gaps(topo):
    lanes = topo.world.lanes
    for lane in lanes.values():
        for nxt in lane.successors:
            assert np.linalg.norm(lane.centerline[-1] - lanes[nxt].centerline[0]) < 1e-6


def test_roadblocks_group_their_lanes(topo):
    world = topo.world
    for block in world.roadblocks.values():
        assert block.lane_ids
        for lane_id in block.lane_ids:
            lane = world.lanes[lane_id]
            assert lane.roadblock_id == block.id
            assert lane.is_connector == block.is_connector  # connectors sit in connector roadblocks
        for nxt in block.successors:
            assert block.id in world.roadblocks[nxt].predecessors


def test_drivable_area_covers_every_lane(topo):
    area = shapely.union_all([Polygon(a.polygon) for a in topo.world.drivable_areas]).buffer(0.05)
    for lane in topo.world.lanes.values():
        for boundary in (lane.centerline, lane.left_boundary, lane.right_boundary):
            assert shapely.contains_xy(area, boundary[:, 0], boundary[:, 1]).all(), lane.id


def test_ids_are_unique_numeric_strings(topo):
    world = topo.world
    ids = list(world.lanes) + list(world.roadblocks)
    for layer in (world.drivable_areas, world.crosswalks, world.stop_lines, world.carparks, world.pickup_dropoffs, world.intersections):
        ids += [a.id for a in layer]
    assert len(ids) == len(set(ids))
    assert all(i.isdigit() for i in ids)


def test_intersections_have_turns_lights_stop_lines_and_crosswalks():
    topo = LAYOUTS["four_way"]()
    junction = topo.intersection
    assert set(junction.turns.values()) == {"left", "straight", "right"}
    controlled = [lane for lane in topo.world.lanes.values() if lane.traffic_light_controlled]
    assert controlled and all(lane.is_connector for lane in controlled)
    assert set(topo.world.signal_group) == {lane.id for lane in controlled}
    assert len(topo.world.stop_lines) == 4 and len(topo.world.crosswalks) == 4
    governed = {c for line in topo.world.stop_lines for c in line.lane_ids}
    assert governed == {lane.id for lane in controlled}
    # Turning connectors stay drivable for a kinematic bicycle (radius above ~5 m).
    for connector in controlled:
        xy = connector.centerline
        heading = np.unwrap(np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0])))
        assert np.abs(np.diff(heading) / np.linalg.norm(np.diff(xy, axis=0), axis=1)[1:]).max() < 0.2


def test_lane_drop_ends_the_outer_lane():
    topo = LAYOUTS["lane_drop"]()
    blocks = topo.roads["main"].forward.lanes
    dropped = blocks[1][-1]
    assert topo.world.lanes[dropped].successors == []
    assert all(topo.world.lanes[lane].successors for lane in blocks[1][:-1])


def test_float_noise_in_a_road_length_adds_no_roadblock():
    # A traced 720 m reference line can measure 720 + 1e-12 m; per-block lane counts sized for 9 blocks
    # of 80 m must still fit (seed 1919402247 of changing_lane failed this way).
    assert len(split_points(720.0 + 1e-9, 80.0)) - 1 == 9
    assert len(split_points(720.5, 80.0)) - 1 == 10
    assert np.diff(split_points(720.5, 80.0)).max() <= 80.0


def test_exterior_rings_are_stored_open_even_when_a_union_repeats_the_first_vertex():
    square = Polygon([(0, 0), (1, 0), (1, 0), (1, 1), (0, 1), (0, 0), (0, 0)])
    assert open_exterior_ring(square).tolist() == [[0, 0], [1, 0], [1, 1], [0, 1]]
    # A rounding error apart in the local frame, equal once moved to global coordinates (~75 km).
    nearly = Polygon([(0, 0), (1, 0), (1, 1), (0, 1), (1e-12, 0)])
    ring = open_exterior_ring(nearly) + np.array([74887.94988432, 63073.4583137])
    assert len(ring) == 4 and not np.array_equal(ring[0], ring[-1])
