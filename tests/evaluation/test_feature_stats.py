"""Feature statistics (evaluation/feature_stats.py, scripts/feature_stats.py): exact numbers on a
hand-built sample and map, the script on one procedural scenario, and on the real Argoverse 2 scenario
in ../shared when it is there."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from polaris_planner.contract import AgentType, MapElementType, TrafficLightState, empty_sample
from polaris_planner.evaluation.feature_stats import map_source_stats, sample_stats
from polaris_planner.scene.schema import Lane, MapData

REPO_ROOT = Path(__file__).resolve().parents[2]
AV2_ROOT = REPO_ROOT.parent / "shared" / "data" / "av2_forecasting"


def _script():
    spec = importlib.util.spec_from_file_location("feature_stats", REPO_ROOT / "scripts" / "feature_stats.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sample():
    """Two lane tokens (10 m on route with a 12 m/s limit, 19 m connector at red) and a crosswalk;
    a standing vehicle and a pedestrian whose track vanished for two steps and jitters by 1 cm."""
    sample = empty_sample(num_agents=3, num_map=3, history=5, future=1, points=20)
    sample.map_valid[:] = True
    sample.map_points_valid[:] = True
    sample.map_type[:] = [MapElementType.LANE, MapElementType.LANE_CONNECTOR, MapElementType.CROSSWALK]
    sample.map_points_xy[0, :, 0] = np.linspace(0.0, 10.0, 20)
    sample.map_points_xy[1, :, 1] = np.linspace(0.0, 19.0, 20)
    sample.map_on_route[:] = [True, False, False]
    sample.map_has_speed_limit[:] = [True, False, False]
    sample.map_speed_limit[:] = [12.0, 0.0, 0.0]
    sample.map_traffic_light[:] = [TrafficLightState.UNKNOWN, TrafficLightState.RED, TrafficLightState.UNKNOWN]
    sample.agent_valid[:] = True
    sample.agent_type[:] = [AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN]
    sample.agent_history_valid[:] = True
    sample.agent_history_valid[2, 1:3] = False
    sample.agent_history_xy[2, :, 0] = [0.0, 0.0, 0.0, 0.13, 0.27]  # observed at 0, 3, 4: no triple
    sample.agent_history_xy[1, :, 0] = [0.0, 0.0, 0.01, 0.0, 0.0]  # standing, 1 cm of jitter
    sample.agent_history_velocity[2, -1] = (1.4, 0.0)
    return sample


def test_sample_stats_counts_what_the_network_sees():
    stats = sample_stats([_sample()], max_segment_length=20.0)
    assert stats["frames"] == 1 and stats["map_tokens_per_frame"] == 3
    assert stats["map_tokens_by_type_per_frame"] == {"lane": 1, "lane_connector": 1, "crosswalk": 1}
    np.testing.assert_allclose(stats["lane_token_length_m"], [10.9, 14.5, 18.1], atol=1e-5)
    np.testing.assert_allclose(stats["lane_token_point_spacing_m"][1], 14.5 / 19, atol=1e-6)
    assert stats["lane_tokens_at_max_length"] == 0.0  # 19 m < 0.98 * 20 m
    assert stats["lane_tokens_on_route"] == 0.5 and stats["on_route_tokens_per_frame"] == 1
    assert stats["lane_tokens_with_speed_limit"] == 0.5 and stats["speed_limit_mps"] == [12.0] * 3
    assert stats["connector_tokens_with_light_state"] == 1.0
    assert stats["agents_per_frame"] == {"vehicle": 1, "pedestrian": 1, "cyclist": 0, "other": 0}
    assert stats["agents_standing_now"] == 0.5
    assert stats["agent_history_steps_observed"] == 0.8
    assert stats["agents_with_history_gap"] == 0.5 and stats["agents_unobserved_now"] == 0.0
    # second differences of the vehicle: 0.01, 0.02, 0.01 m
    np.testing.assert_allclose(stats["agent_jitter_m"], [0.01, 0.01, 0.018], atol=1e-6)


def test_sample_stats_needs_samples():
    with pytest.raises(ValueError, match="at least one sample"):
        sample_stats([], 20.0)


def test_map_source_stats_measure_stored_polylines():
    def lane(lane_id, xs, limit):
        centerline = np.column_stack([xs, np.zeros(len(xs))])
        return Lane(lane_id, centerline, centerline + (0, 1.75), centerline - (0, 1.75), "1", limit)

    stats = map_source_stats(MapData("m", [lane("1", np.arange(0.0, 51.0, 1.0), 10.0), lane("2", np.array([0.0, 2.0, 4.0]), None)], []))
    assert stats["lanes"] == 2 and stats["speed_limit_known"] == 0.5 and stats["light_controlled"] == 0.0
    np.testing.assert_allclose(stats["lane_length_m"], [8.6, 27.0, 45.4])
    assert stats["point_spacing_m"][1] == 1.0 and stats["point_spacing_m"][2] == pytest.approx(1.0)


def test_script_on_one_procedural_scenario(tmp_path, capsys):
    script = _script()
    assert script.main(["--av2", str(tmp_path / "none"), "--num", "1", "--json"]) == 0
    columns = json.loads(capsys.readouterr().out)
    assert list(columns) == ["procedural:default"]
    stats = columns["procedural:default"]
    assert stats["scenarios"] == 1 and stats["frames"] == 16  # steps 20 .. 170 every second
    assert stats["lane_tokens_with_speed_limit"] == 1.0
    assert stats["source_map"]["point_spacing_m_median_of_maps"][1] == pytest.approx(1.0, abs=0.02)


@pytest.mark.skipif(not AV2_ROOT.is_dir(), reason=f"no Argoverse 2 data under {AV2_ROOT} (the shared data is absent)")
def test_script_on_the_real_argoverse2_scenario(capsys):
    script = _script()
    assert script.main(["--av2", str(AV2_ROOT), "--presets", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)["av2"]
    assert stats["frames"] == 9  # steps 20 .. 109 of the 11 s log, every second
    assert stats["lane_tokens_with_speed_limit"] == 0.0 and stats["connector_tokens_with_light_state"] == 0.0
    assert stats["agents_per_frame"]["other"] > 1 and stats["agents_unobserved_now"] > 0.1
    assert 1.5 < stats["source_map"]["point_spacing_m_median_of_maps"][1] < 2.5
