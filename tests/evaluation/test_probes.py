"""Counterfactual probes: the changed inputs, the distances they report, and that a light the network
cannot tell apart gives the same plan while one it can gives another."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from polaris_planner.contract import MapElementType, TrafficLightState
from polaris_planner.evaluation.probes import (
    ProbeConfig,
    distance_from_start,
    drift_response,
    light_response,
    sideways_error,
    stands_at_red,
    with_lights,
)
from polaris_planner.model.polaris import Polaris
from tests.synthetic import FEATURES, straight_sample, tiny_checkpoint, tiny_model_config, write_scenarios

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "probe_behaviour.py"


def _at_red(speed: float = 0.0):
    """The ego 5 m before a red-lit connector on its route; the other lane, off the route, is green."""
    sample = straight_sample(speed)
    points = sample.map_points_xy.shape[1]
    sample.map_points_xy[0, :, 0] = np.linspace(5.0, 80.0, points)
    sample.map_keypoint_xy[0] = sample.map_points_xy[0, points // 2]
    sample.map_type[0] = int(MapElementType.LANE_CONNECTOR)
    sample.map_traffic_light[:] = [int(TrafficLightState.RED), int(TrafficLightState.GREEN)]
    return sample


def _tiny_model(light_rows_equal: bool) -> Polaris:
    torch.manual_seed(0)
    model = Polaris(tiny_model_config()).eval()
    with torch.no_grad():
        embed = model.map_encoder.traffic_light_embed.weight
        if light_rows_equal:
            embed[:] = embed[0]
        else:
            embed[int(TrafficLightState.GREEN)] += 3.0
    return model


def test_with_lights_changes_only_the_given_state_and_leaves_the_input():
    sample = _at_red()
    green = with_lights(sample, TrafficLightState.RED, TrafficLightState.GREEN)
    assert green.map_traffic_light.tolist() == [int(TrafficLightState.GREEN)] * 2
    assert sample.map_traffic_light.tolist() == [int(TrafficLightState.RED), int(TrafficLightState.GREEN)]
    sample.map_valid[0] = False  # padding keeps its value
    assert with_lights(sample, TrafficLightState.RED, TrafficLightState.GREEN).map_traffic_light[0] == int(TrafficLightState.RED)


def test_stands_at_red_needs_a_standing_ego_and_a_red_on_its_route_ahead():
    assert stands_at_red(_at_red(0.0), stopped_speed=0.3)
    assert not stands_at_red(_at_red(2.0), stopped_speed=0.3)
    off_route = _at_red()
    off_route.map_on_route[:] = [False, True]
    assert not stands_at_red(off_route, stopped_speed=0.3)
    behind = _at_red()
    behind.map_points_xy[:, :, 0] -= 90.0  # the red connector now starts 85 m behind the ego
    assert not stands_at_red(behind, stopped_speed=0.3)


def test_distance_from_start_and_sideways_error_measure_what_they_say():
    t = np.arange(1, 81) * 0.1
    straight = np.stack([5.0 * t, np.zeros_like(t)], axis=-1)
    np.testing.assert_allclose(distance_from_start(straight), 5.0 * t)
    np.testing.assert_allclose(distance_from_start(np.array([[3.0, 4.0], [3.0, -4.0]])), [5.0, 5.0])
    heading = np.zeros_like(t)
    np.testing.assert_allclose(sideways_error(straight + [0.0, 1.0], straight, heading), 1.0)
    np.testing.assert_allclose(sideways_error(straight + [2.0, 0.0], straight, heading), 0.0, atol=1e-12)
    # across a turned expert heading the "sideways" axis turns with it
    np.testing.assert_allclose(sideways_error(straight + [1.0, 0.0], straight, np.full_like(t, np.pi / 2)), 1.0)


def test_light_response_is_blind_where_the_network_cannot_tell_lights_apart():
    samples = [_at_red(), straight_sample(3.0)]  # the moving one is not probed
    blind = light_response(_tiny_model(light_rows_equal=True), samples)
    assert blind["frames"] == 1
    np.testing.assert_allclose(blind["expert"], [0.0] * 4, atol=1e-9)  # straight_sample(0) stays put
    for stage in ("proposal", "refined"):
        assert blind["red"][stage] == blind["red_to_green"][stage]
    seeing = light_response(_tiny_model(light_rows_equal=False), samples)
    for stage in ("proposal", "refined"):
        assert not np.allclose(seeing["red"][stage], seeing["red_to_green"][stage])


def test_light_response_without_a_standing_frame_reports_none():
    assert light_response(_tiny_model(True), [straight_sample(3.0)]) == {"frames": 0, "horizons_s": [1.0, 2.0, 4.0, 8.0]}


def test_drift_response_without_an_offset_equals_the_frames_as_they_are():
    samples = [straight_sample(4.0), straight_sample(8.0, lateral=0.5)]
    config = ProbeConfig(offset_m=0.0, offset_rad=0.0)
    result = drift_response(_tiny_model(True), samples, config)
    assert result["frames"] == 2
    for condition in ("turned", "shifted_rigid", "shifted_drift"):
        for stage in ("proposal", "refined"):
            np.testing.assert_allclose(result[condition][stage], result["as_is"][stage], atol=1e-5)
    moved = drift_response(_tiny_model(True), samples, ProbeConfig(offset_m=1.0, offset_rad=0.1))
    assert not np.allclose(moved["shifted_drift"]["refined"], moved["as_is"]["refined"])


def test_the_network_sees_only_the_configured_ego_history():
    sample = straight_sample(4.0)
    sample.agent_history_xy[0, :-1, 1] += np.linspace(-3.0, 0.0, FEATURES.history_length - 1)  # a bent past
    model = _tiny_model(True)
    bent = drift_response(model, [sample], ProbeConfig(ego_history_steps=0))
    straight = drift_response(model, [straight_sample(4.0)], ProbeConfig(ego_history_steps=0))
    assert bent["as_is"] == straight["as_is"]  # without its past the bend is invisible
    assert drift_response(model, [sample])["as_is"] != straight["as_is"]


def test_probe_config_refuses_what_it_cannot_measure():
    with pytest.raises(ValueError, match="beyond"):
        ProbeConfig(horizons_s=(9.0,)).horizon_steps(80)
    with pytest.raises(ValueError, match="ego_history_steps"):
        ProbeConfig(ego_history_steps=-1)
    with pytest.raises(ValueError, match="horizons_s"):
        ProbeConfig(horizons_s=())


def test_script_prints_one_json_object_per_checkpoint(tmp_path, monkeypatch, capsys):
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt")
    write_scenarios(tmp_path / "data", 2)
    monkeypatch.setattr(sys, "argv", ["probe_behaviour.py", "--data", str(tmp_path / "data"), "--checkpoint",
                                      str(checkpoint), "--drift-frames", "4", "--threads", "1", "--json"])
    runpy.run_path(str(SCRIPT), run_name="__main__")
    result = json.loads(capsys.readouterr().out)[str(checkpoint)]
    assert result["drift"]["frames"] == 4
    assert set(result["drift"]) >= {"as_is", "turned", "shifted_rigid", "shifted_drift"}
    assert result["light"]["frames"] == 0  # a straight road without lights


def test_script_names_a_missing_checkpoint(tmp_path, monkeypatch, capsys):
    write_scenarios(tmp_path / "data", 1)
    monkeypatch.setattr(sys, "argv", ["probe_behaviour.py", "--data", str(tmp_path / "data"), "--checkpoint",
                                      str(tmp_path / "missing.pt")])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    assert exit_info.value.code == 2
    assert "missing.pt" in capsys.readouterr().err
