"""The devkit reads worlds with recorded-log properties: split lanes form a route it can follow,
unknown speed limits come through as None."""

from __future__ import annotations

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.common.actor_state.state_representation import Point2D  # noqa: E402
from nuplan.common.maps.maps_datatypes import SemanticMapLayer as Layer  # noqa: E402

from polaris_planner.nuplan.map.map_api import PolarisMap  # noqa: E402
from polaris_planner.worlds import WorldConfig, generate_scenario  # noqa: E402
from polaris_planner.worlds.config import RealismConfig  # noqa: E402


def test_split_lanes_without_limits_give_a_connected_devkit_route():
    config = WorldConfig(realism=RealismConfig(split_share=1.0, unknown_speed_limit_share=1.0))
    scenario = generate_scenario("starting_left_turn", 0, config)
    map_api = PolarisMap(scenario.map)
    route = scenario.route_roadblock_ids
    assert len(route) > 8  # the split chain, not the 6 roadblocks of the default world
    for here, following in zip(route[:-1], route[1:]):
        block = map_api.get_map_object(here, Layer.ROADBLOCK) or map_api.get_map_object(here, Layer.ROADBLOCK_CONNECTOR)
        assert following in [edge.id for edge in block.outgoing_edges]
    x, y = scenario.ego.pose[scenario.start_index, :2]
    lane = map_api.get_one_map_object(Point2D(x, y), Layer.LANE)
    assert lane is not None and lane.speed_limit_mps is None
    assert lane.get_roadblock_id() in route
