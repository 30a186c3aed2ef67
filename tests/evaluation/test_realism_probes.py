"""Recorded-log behaviour probes (evaluation/realism_probes.py, scripts/probe_realism.py): which frames
they pick, what passes, and the script on a tiny checkpoint."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from polaris_planner.contract import AgentType, TrafficLightState
from polaris_planner.evaluation import realism_probes
from polaris_planner.evaluation.realism_probes import (
    RealismProbeConfig,
    clutter_probe,
    hidden_lights,
    queue_lead,
    path_offset,
    queue_probe,
    speed_probe,
    unknown_speed_limits,
)
from tests.synthetic import straight_sample, tiny_checkpoint

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "probe_realism.py"


def _queued(lead_x: float = 10.0, lateral: float = 0.0):
    """The ego standing 10 m behind a standing car in its lane (both stay for the whole future)."""
    sample = straight_sample(0.0, lateral=lateral)
    sample.agent_history_xy[1, :, 0] = lead_x
    sample.target_xy[1, :, 0] = lead_x
    sample.map_traffic_light[:] = int(TrafficLightState.RED)
    return sample


def _fake_top(plan_of):
    """Stand-in for the network: `plan_of(sample)` is each sample's top mode, in every stage."""
    def top(model, samples, config):
        plans = np.stack([plan_of(s) for s in samples]).astype(np.float64)
        return {"proposal": plans, "refined": plans}
    return top


def test_queue_lead_is_a_standing_vehicle_ahead_in_the_lane_while_the_ego_stands():
    config = RealismProbeConfig()
    assert queue_lead(_queued(), config) == 1
    assert queue_lead(_queued(lead_x=25.0), config) is None  # beyond queue_distance
    assert queue_lead(_queued(lateral=3.5), config) is None  # the other lane
    moving = _queued()
    moving.agent_history_velocity[0, -1, 0] = 3.0
    assert queue_lead(moving, config) is None
    pedestrian = _queued()
    pedestrian.agent_type[1] = int(AgentType.PEDESTRIAN)
    assert queue_lead(pedestrian, config) is None


def test_changed_inputs_leave_the_original_alone():
    sample = _queued()
    sample.map_has_speed_limit[:] = True
    sample.map_speed_limit[:] = 13.4
    assert (hidden_lights(sample).map_traffic_light == int(TrafficLightState.UNKNOWN)).all()
    assert not unknown_speed_limits(sample).map_has_speed_limit.any() and not unknown_speed_limits(sample).map_speed_limit.any()
    assert (sample.map_traffic_light == int(TrafficLightState.RED)).all() and sample.map_has_speed_limit.all()


def test_queue_probe_passes_standing_plans_and_fails_plans_into_the_queue(monkeypatch):
    samples = [_queued(), _queued(12.0), straight_sample(5.0)]  # the last one moves: not a queue frame
    t = np.arange(1, 81)[:, None] * 0.1
    # behind the queue as logged; driving on at 5 m/s once the lights are hidden (10 m - 2.25 - 4.05 + 0.5 is passed at 0.9 s)
    monkeypatch.setattr(realism_probes, "_top", _fake_top(
        lambda s: np.zeros((80, 2)) if (s.map_traffic_light == int(TrafficLightState.RED)).any() else np.hstack([5.0 * t, 0 * t])))
    result = queue_probe(None, samples)
    assert result["frames"] == 2 and result["expert"] == 1.0
    assert result["lights_as_logged"] == {"proposal": 1.0, "refined": 1.0}
    assert result["lights_hidden"] == {"proposal": 0.0, "refined": 0.0}


def test_speed_probe_compares_with_the_expert_over_the_horizon(monkeypatch):
    samples = [straight_sample(v) for v in (4.0, 8.0, 12.0)]
    for sample in samples:
        sample.map_has_speed_limit[:] = True
        sample.map_speed_limit[:] = 13.4
    # the expert's path with limits known, half its speed without
    monkeypatch.setattr(realism_probes, "_top", _fake_top(
        lambda s: s.target_xy[0] * (1.0 if s.map_has_speed_limit.any() else 0.5)))
    result = speed_probe(None, samples + [straight_sample(1.0)])  # 1 m/s: not moving enough
    assert result["frames"] == 3 and result["expert_speed_mps"] == pytest.approx(8.0)
    assert result["limits_known"]["refined"] == {"pass": 1.0, "median_speed_ratio": pytest.approx(1.0)}
    assert result["limits_unknown"]["refined"] == {"pass": 0.0, "median_speed_ratio": pytest.approx(0.5)}
    assert result["mean_abs_speed_change_mps"]["refined"] == pytest.approx(4.0)


def test_clutter_probe_measures_the_sideways_error_on_paired_frames(monkeypatch):
    clean = [straight_sample(6.0), straight_sample(9.0)]
    cluttered = [straight_sample(6.0), straight_sample(9.0)]
    # a cone one agent slot more, and a plan that swerves 1.5 m where the cone is
    monkeypatch.setattr(realism_probes, "_top", _fake_top(
        lambda s: s.target_xy[0] + ([0.0, 1.5] if s.agent_type[1] == int(AgentType.OTHER) else [0.0, 0.0])))
    for sample in cluttered:
        sample.agent_type[1] = int(AgentType.OTHER)
    result = clutter_probe(None, list(zip(clean, cluttered)))
    assert result["frames"] == 2 and result["agents_added_in_view"] == 0.0
    assert result["without_clutter"]["refined"] == {"pass": 1.0, "mean_max_offset_m": 0.0}
    assert result["with_clutter"]["refined"]["pass"] == 0.0
    assert result["with_clutter"]["refined"]["mean_max_offset_m"] == pytest.approx(1.5)


def test_path_offset_ignores_speed_along_the_path():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    points = np.array([[5.0, 0.5], [12.0, 4.0], [9.0, 30.0], [-3.0, 4.0]])
    np.testing.assert_allclose(path_offset(points, path), [0.5, 2.0, 1.0, 5.0])  # the last segment goes on


def test_the_network_sees_the_ego_past_as_the_planner_option_says(monkeypatch):
    seen = []
    monkeypatch.setattr(realism_probes, "predict_modes", lambda model, samples, batch_size: seen.extend(samples) or [])
    with pytest.raises(ValueError):  # no modes came back: np.stack of nothing
        realism_probes._top(None, [straight_sample(5.0)], RealismProbeConfig(ego_history_steps=2))
    assert seen[0].agent_history_valid[0].tolist() == [False] * 18 + [True] * 3


def test_script_runs_on_a_tiny_checkpoint(tmp_path, monkeypatch, capsys):
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt")
    monkeypatch.setattr(sys, "argv", ["probe_realism.py", "--checkpoint", str(checkpoint), "--num", "1", "--threads", "1", "--json"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    assert exit_info.value.code == 0
    result = json.loads(capsys.readouterr().out)[str(checkpoint)]
    assert result["queue"]["frames"] > 0 and result["speed"]["frames"] > 0 and result["clutter"]["frames"] > 0
    assert result["clutter"]["agents_added_in_view"] > 0
    for share in (result["queue"]["lights_hidden"]["refined"], result["speed"]["limits_unknown"]["refined"]["pass"]):
        assert 0.0 <= share <= 1.0
