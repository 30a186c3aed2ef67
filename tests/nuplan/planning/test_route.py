"""Route repair on small roadblock graphs (no devkit needed)."""

from __future__ import annotations

from typing import Dict, List

import numpy as np

from polaris_planner.contract import MapElementType
from polaris_planner.features.map_element import MapElement
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.route import (
    RouteRepairConfig,
    current_roadblock,
    repair_route,
    shortest_path,
)


class DictGraph:
    def __init__(self, edges: Dict[str, List[str]]) -> None:
        self.edges = edges

    def exists(self, roadblock_id: str) -> bool:
        return roadblock_id in self.edges

    def successors(self, roadblock_id: str) -> List[str]:
        return self.edges.get(roadblock_id, [])


# a -> b -> c -> d -> e, plus a side branch b -> x -> y, and s -> a (a block before the route's start)
CHAIN = DictGraph({"s": ["a"], "a": ["b"], "b": ["c", "x"], "c": ["d"], "d": ["e"], "e": [], "x": ["y"], "y": [],
                   "far": []})


def test_connected_route_is_kept():
    repaired = repair_route(["a", "b", "c"], CHAIN, "a")
    assert repaired.roadblock_ids == ("a", "b", "c")
    assert not repaired.changed and not repaired.unbridged


def test_gaps_are_bridged_through_the_graph():
    repaired = repair_route(["a", "d", "e"], CHAIN, "a")
    assert repaired.roadblock_ids == ("a", "b", "c", "d", "e")
    assert repaired.bridged == ["b", "c"]


def test_unknown_and_duplicate_ids_are_dropped():
    repaired = repair_route(["a", "a", "nope", "b"], CHAIN, "a")
    assert repaired.roadblock_ids == ("a", "b")
    assert repaired.dropped == ["a", "nope"]


def test_unbridgeable_gap_is_reported_and_both_sides_kept():
    repaired = repair_route(["a", "far"], CHAIN, "a")
    assert repaired.roadblock_ids == ("a", "far")
    assert repaired.unbridged == [("a", "far")]


def test_ego_before_the_route_gets_the_connecting_blocks_prepended():
    repaired = repair_route(["b", "c"], CHAIN, "s")
    assert repaired.roadblock_ids == ("s", "a", "b", "c")
    assert repaired.start == ["s", "a"]


def test_ego_joining_later_drops_the_blocks_behind_it():
    repaired = repair_route(["a", "b", "c", "d"], CHAIN, "x", RouteRepairConfig(start_search_blocks=3))
    # x only leads to y: no path to the route, so x is simply put in front
    assert repaired.roadblock_ids == ("x", "a", "b", "c", "d")
    joined = repair_route(["z0", "c", "d"], DictGraph({**CHAIN.edges, "z0": []}), "b")
    assert joined.roadblock_ids == ("b", "c", "d")  # b -> c joins at the route's second block; z0 is behind


def test_empty_or_unknown_route_becomes_the_current_block():
    assert repair_route([], CHAIN, "c").roadblock_ids == ("c",)
    assert repair_route(["nope"], CHAIN, "c").roadblock_ids == ("c",)
    assert repair_route([], CHAIN, None).roadblock_ids == ()


def test_search_depth_bounds_the_bridge():
    assert shortest_path(CHAIN, "a", {"e"}, max_depth=4) == ["a", "b", "c", "d", "e"]
    assert shortest_path(CHAIN, "a", {"e"}, max_depth=3) is None
    repaired = repair_route(["a", "e"], CHAIN, "a", RouteRepairConfig(max_search_depth=2))
    assert repaired.unbridged == [("a", "e")]


def _lane(lane_id, points, block):
    return MapElement(lane_id, MapElementType.LANE, np.asarray(points, float), roadblock_id=block)


def test_current_roadblock_matches_position_and_direction():
    elements = [
        _lane("east", [[0, 0], [50, 0]], "rb_east"),
        _lane("west", [[50, 3.5], [0, 3.5]], "rb_west"),  # the opposite carriageway, 3.5 m away
        MapElement("cw", MapElementType.CROSSWALK, np.array([[10, -5], [12, -5], [12, 5], [10, 5]], float)),
    ]
    assert current_roadblock(elements, np.array([10.0, 2.0, 0.0]), []) == "rb_east"
    assert current_roadblock(elements, np.array([10.0, 2.0, np.pi]), []) == "rb_west"
    assert current_roadblock(elements, np.array([10.0, 30.0, 0.0]), []) is None  # too far from every lane
    assert current_roadblock(elements, np.array([10.0, 0.0, np.pi / 2]), []) is None  # crossing the road


def test_current_roadblock_prefers_the_route_where_lanes_overlap():
    elements = [_lane("a", [[0, 0], [50, 0]], "rb_a"), _lane("b", [[0, 0.5], [50, 0.5]], "rb_b")]
    pose = np.array([10.0, 0.1, 0.0])
    assert current_roadblock(elements, pose, []) == "rb_a"
    assert current_roadblock(elements, pose, ["rb_b"]) == "rb_b"
