"""The route-light query: which light it reads, that it starts at zero, and that it lets a network
tell red from green on its route when the map tokens cannot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from polaris_planner.checkpoints import CheckpointError, load_checkpoint
from polaris_planner.contract import MapElementType, TrafficLightState, collate, empty_sample
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.inputs import route_light_ahead, route_light_features
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.train import load_growing
from tests.synthetic import straight_sample, tiny_checkpoint, tiny_model_config

RED, YELLOW, GREEN = int(TrafficLightState.RED), int(TrafficLightState.YELLOW), int(TrafficLightState.GREEN)
UNKNOWN = int(TrafficLightState.UNKNOWN)


def _elements(entries, on_route, lights, points: int = 5):
    """A sample whose map elements run along +x from the given entry points (5 m long)."""
    sample = empty_sample(1, len(entries), 3, 4, points)
    sample.agent_valid[0] = True
    sample.map_valid[:] = True
    sample.map_points_valid[:] = True
    sample.map_type[:] = int(MapElementType.LANE_CONNECTOR)
    for i, (x, y) in enumerate(entries):
        sample.map_points_xy[i, :, 0] = x + np.linspace(0.0, 5.0, points)
        sample.map_points_xy[i, :, 1] = y
    sample.map_on_route[:] = on_route
    sample.map_traffic_light[:] = lights
    return sample


def test_route_light_ahead_takes_the_nearest_lit_route_entry_ahead():
    sample = _elements(
        entries=[(-3.0, 0.0), (8.0, 3.5), (20.0, 0.0), (12.0, 0.0), (6.0, 0.0), (15.0, 0.0)],
        on_route=[True, False, True, True, True, True],
        lights=[GREEN, GREEN, RED, YELLOW, UNKNOWN, RED],
    )
    # behind (x -3), off the route (8 m), not controlled (6 m) are passed over: the yellow at 12 m governs
    state, entry = route_light_ahead(collate([sample]))
    assert state.tolist() == [YELLOW]
    np.testing.assert_allclose(entry.numpy(), [[12.0, 0.0]])
    sample.map_valid[3] = False  # a padded element is no light
    state, entry = route_light_ahead(collate([sample]))
    assert state.tolist() == [RED] and entry[0, 0].item() == pytest.approx(15.0)


def test_the_entry_is_the_first_valid_point_and_no_light_reads_unknown_at_the_origin():
    sample = _elements(entries=[(-2.0, 0.0)], on_route=[True], lights=[RED])
    assert route_light_ahead(collate([sample]))[0].tolist() == [UNKNOWN]
    sample.map_points_valid[0, :2] = False  # the element now starts at its third point, 0.5 m ahead
    state, entry = route_light_ahead(collate([sample]))
    assert state.tolist() == [RED]
    np.testing.assert_allclose(entry.numpy(), [[0.5, 0.0]])
    no_map = empty_sample(1, 0, 3, 4, 5)
    no_map.agent_valid[0] = True
    state, entry = route_light_ahead(collate([no_map]))
    assert state.tolist() == [UNKNOWN] and entry.tolist() == [[0.0, 0.0]]
    none = _elements(entries=[(10.0, 0.0)], on_route=[False], lights=[RED])
    features = route_light_features(collate([none, sample]), num_states=4, distance_scale=50.0)
    np.testing.assert_allclose(features.numpy(), [[1, 0, 0, 0, 0.0, 0.0], [0, 0, 0, 1, 0.01, 0.0]])


def test_config_needs_map_attributes_and_the_nuplan_preset_turns_it_on():
    assert PolarisConfig.nuplan().route_light_query and not PolarisConfig.argoverse2().route_light_query
    with pytest.raises(ValueError, match="needs map_attributes"):
        PolarisConfig(route_light_query=True, map_attributes=False)
    with pytest.raises(ValueError, match="route_light_distance_scale"):
        PolarisConfig.nuplan(route_light_distance_scale=0.0)


def _at_connector(light: int):
    """The ego standing 5 m before a connector on its route (entry ahead), another lane off the route."""
    sample = straight_sample(0.0)
    sample.map_points_xy[0, :, 0] = np.linspace(5.0, 40.0, sample.map_points_xy.shape[1])
    sample.map_keypoint_xy[0] = sample.map_points_xy[0, sample.map_points_xy.shape[1] // 2]
    sample.map_type[0] = int(MapElementType.LANE_CONNECTOR)
    sample.map_traffic_light[:] = [light, RED]
    return sample


def test_a_grown_network_first_plans_as_the_checkpoint_and_then_reads_the_route_light(tmp_path):
    checkpoint = load_checkpoint(tiny_checkpoint(tmp_path / "plain.pt", route_light_query=False))
    plain = checkpoint.build_model().eval()
    grown = Polaris(dataclasses.replace(checkpoint.model_config, route_light_query=True)).eval()
    assert load_growing(grown, checkpoint) == ["route_light"]
    with torch.no_grad():
        grown.map_encoder.traffic_light_embed.weight[:] = grown.map_encoder.traffic_light_embed.weight[0]
        plain.map_encoder.traffic_light_embed.weight[:] = plain.map_encoder.traffic_light_embed.weight[0]
    red, green = collate([_at_connector(RED)]), collate([_at_connector(GREEN)])
    with torch.no_grad():
        for batch in (red, green):
            torch.testing.assert_close(grown(batch).stages[-1].cartesian, plain(batch).stages[-1].cartesian)
        torch.testing.assert_close(plain(red).stages[-1].cartesian, plain(green).stages[-1].cartesian)
        torch.nn.init.normal_(grown.route_light.embed[2].weight, std=0.5)
        assert not torch.allclose(grown(red).stages[-1].cartesian, grown(green).stages[-1].cartesian, atol=1e-4)
        # the light of the lane off the route is not the route's light
        off_route = _at_connector(RED)
        off_route.map_traffic_light[1] = GREEN
        torch.testing.assert_close(grown(collate([off_route])).stages[-1].cartesian, grown(red).stages[-1].cartesian)


def test_load_growing_refuses_to_drop_a_part_or_to_load_a_misfit(tmp_path):
    grown_checkpoint = load_checkpoint(tiny_checkpoint(tmp_path / "grown.pt"))
    with pytest.raises(ValueError, match="turning it off would drop trained weights"):
        load_growing(Polaris(tiny_model_config(route_light_query=False)), grown_checkpoint)
    plain_checkpoint = load_checkpoint(tiny_checkpoint(tmp_path / "plain.pt", route_light_query=False))
    with pytest.raises(CheckpointError, match="does not fit the network"):
        load_growing(Polaris(tiny_model_config(refinement_stages=2)), plain_checkpoint)
