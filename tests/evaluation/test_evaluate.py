"""`evaluate` and `demo` end to end on two tiny scenarios with a tiny random checkpoint."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from polaris_planner.checkpoints import CheckpointError
from polaris_planner.evaluation.cli import add_demo_parser, add_evaluate_parser
from polaris_planner.evaluation.demo import DemoConfig, run
from polaris_planner.evaluation.evaluate import EvaluationConfig, evaluate_files
from polaris_planner.evaluation.frames import FrameConfig, frame_indices, scenario_files, split_by_scenario
from tests.synthetic import FEATURES, tiny_checkpoint, tiny_scenario, write_scenarios

METHODS = {"polaris", "polaris_proposal", "constant_velocity", "lane_following"}
KEYS = {"minFDE1", "minFDE6", "minADE1", "minADE6", "MR", "brier_minFDE", "OLS", "OLS_scenario"}


def _cli(argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_evaluate_parser(sub)
    add_demo_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_evaluate_cli_json_is_keyed_by_method(tmp_path, capsys):
    write_scenarios(tmp_path / "data", 2)
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    assert _cli(["evaluate", "--data", str(tmp_path / "data"), "--checkpoint", str(ckpt), "--max-frames", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == METHODS
    for method, values in result.items():
        assert set(values) == KEYS, method
        assert all(np.isfinite(v) for v in values.values())
        assert 0.0 <= values["OLS"] <= 1.0
    # the straight road at constant speed: both baselines are nearly exact, the random network is not
    assert result["constant_velocity"]["minFDE1"] < 0.5
    assert result["lane_following"]["minFDE1"] < 0.5
    assert result["constant_velocity"]["minFDE6"] == result["constant_velocity"]["minFDE1"]  # one mode
    assert result["polaris"]["minFDE6"] <= result["polaris"]["minFDE1"]
    assert result["polaris"]["minFDE1"] > 1.0
    # the proposal row scores the first stage, not a copy of the last
    assert result["polaris_proposal"]["minADE6"] != result["polaris"]["minADE6"]


def test_evaluate_table_and_baselines_only(tmp_path, capsys):
    write_scenarios(tmp_path / "data", 2)
    assert _cli(["evaluate", "--data", str(tmp_path / "data"), "--baselines-only", "--max-frames", "1"]) == 0
    out = capsys.readouterr().out
    assert "2 frames of 2 scenarios" in out
    assert "lane_following" in out and "polaris" not in out


def test_evaluate_reports_a_missing_checkpoint_and_folder(tmp_path, capsys):
    write_scenarios(tmp_path / "data", 1)
    assert _cli(["evaluate", "--data", str(tmp_path / "data"), "--checkpoint", str(tmp_path / "absent.pt")]) == 2
    assert "evaluate: error: checkpoint not found: " in capsys.readouterr().err
    assert _cli(["evaluate", "--data", str(tmp_path / "nowhere"), "--baselines-only"]) == 2
    assert "scenario folder not found" in capsys.readouterr().err


def test_evaluate_reports_an_empty_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no scenario files"):
        evaluate_files(scenario_files(tmp_path), FEATURES)


def test_frames_are_one_second_apart_with_a_full_future():
    scenario = tiny_scenario(0)
    indices = frame_indices(scenario, FEATURES.future_steps, FrameConfig())
    assert indices[0] == scenario.start_index
    assert np.all(np.diff(indices) == 10)
    assert indices[-1] + FEATURES.future_steps <= scenario.num_steps - 1
    assert frame_indices(scenario, FEATURES.future_steps, FrameConfig(max_frames_per_scenario=2)) == indices[:2]


def test_split_is_by_scenario_name_and_stable(tmp_path):
    files = [tmp_path / f"s{i}.polaris.npz" for i in range(50)]
    train, val = split_by_scenario(files, 0.2, seed=3)
    assert sorted(train + val) == sorted(files) and not set(train) & set(val)
    assert 3 <= len(val) <= 20
    more_train, more_val = split_by_scenario(files + [tmp_path / "new.polaris.npz"], 0.2, seed=3)
    assert set(val) <= set(more_val)  # adding a file moves no old one across the split
    assert split_by_scenario(files[:2], 0.1)[1]  # tiny folders still hold one scenario out


def test_demo_on_generated_worlds_writes_one_figure_per_scenario(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    config = DemoConfig(out_dir=tmp_path / "demo", num_scenarios=2, seed=5, checkpoint=ckpt,
                        evaluation=EvaluationConfig(FrameConfig(max_frames_per_scenario=2)))
    result = run(config)
    assert [p.name for p in result.figures] == ["00_following_lane_with_lead_seed5.png", "01_stopping_with_lead_seed6.png"]
    for path in result.figures:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    assert result.report.num_frames == 4
    assert set(result.report.metrics) == METHODS
    assert result.trained_on.startswith("nothing")
    assert len(scenario_files(tmp_path / "demo" / "scenarios")) == 2


def test_demo_cli_accepts_a_checkpoint_and_prints_json(tmp_path, capsys):
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    assert _cli(["demo", "--out", str(tmp_path / "demo"), "--num", "1", "--checkpoint", str(ckpt), "--json"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == METHODS


def test_demo_names_the_missing_shipped_checkpoint(tmp_path, monkeypatch):
    import polaris_planner.evaluation.demo as demo

    missing = tmp_path / "weights" / "polaris_procedural.pt"
    monkeypatch.setattr(demo, "DEFAULT_CHECKPOINT", missing)
    with pytest.raises(CheckpointError, match="shipped checkpoint is missing: .*polaris_procedural.pt"):
        run(DemoConfig(out_dir=tmp_path / "demo", checkpoint=missing))
