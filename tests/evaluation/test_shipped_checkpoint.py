"""The shipped checkpoint beats the rule baselines, is alive, turns with the road, and starts when its
light turns green.

Held-out averages hide all three failures, because most frames drive straight and few stand at a light:
run L, shipped before run V, had a dead theta head in its last refinement stage (its refined modes
pointed straight ahead in every turn) and planned no further at a red light turned green
(docs/training.md, docs/planner.md). These checks keep a checkpoint with such a defect from being shipped.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, load_model
from polaris_planner.contract import collate
from polaris_planner.evaluation.evaluate import (
    CONSTANT_VELOCITY,
    LANE_FOLLOWING,
    POLARIS,
    EvaluationConfig,
    MetricAccumulator,
    predict_frames,
)
from polaris_planner.evaluation.frames import scenario_frames
from polaris_planner.evaluation.probes import ProbeConfig, light_response
from polaris_planner.training.head_health import HiddenUnitRecorder, output_head_layers
from polaris_planner.worlds import generate_scenario, supported_types

pytestmark = pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="the shipped checkpoint is not installed")

# The demo's two turns from a standstill (its default seeds); both turn by more than 60 degrees.
TURNS = {"starting_left_turn": 2, "starting_right_turn": 3}
MIN_TURN_DEGREES = 30.0

# Frames where the ego stands at a red light, just before it turns green (the probe's frames), from
# these seeds of the light scenario; from there the expert covers about 5.5 m in 4 s.
LIGHT_SCENARIO, LIGHT_SEEDS = "starting_straight_traffic_light_intersection_traversal", range(4)
LIGHT_HORIZON_S = 4.0
MIN_GREEN_OVER_RED = 1.2  # the top refined mode must plan at least 20 % further on green


# The demo's four scenarios (`polaris-planner demo`: seeds 0-3 of the first four types, 64 frames) and the
# project's bar for the planned mode's minFDE1: 30 % below constant velocity, 15 % below lane following.
DEMO_SCENARIOS = 4
MAX_FDE_OVER_CONSTANT_VELOCITY = 0.70
MAX_FDE_OVER_LANE_FOLLOWING = 0.85
README_MIN_FDE1 = {POLARIS: 6.3, LANE_FOLLOWING: 16.0, CONSTANT_VELOCITY: 21.3}  # README, "main job"


@pytest.fixture(scope="module")
def demo_metrics():
    """Open-loop metrics of the shipped network and the baselines on the demo's frames, one thread."""
    model, checkpoint = load_model(DEFAULT_CHECKPOINT)
    model.float()
    config = EvaluationConfig()
    accumulator = MetricAccumulator(config)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            for seed, scenario_type in enumerate(supported_types()[:DEMO_SCENARIOS]):
                frames = scenario_frames(generate_scenario(scenario_type, seed), checkpoint.feature_config, config.frames)
                accumulator.add(frames, predict_frames(frames, model, config.batch_size)[0])
    finally:
        torch.set_num_threads(threads)
    return accumulator.report(DEMO_SCENARIOS)


def test_the_planned_mode_beats_both_baselines_by_the_projects_margin(demo_metrics):
    fde = {method: values["minFDE1"] for method, values in demo_metrics.metrics.items()}
    assert demo_metrics.num_frames == 64
    assert fde[POLARIS] <= MAX_FDE_OVER_CONSTANT_VELOCITY * fde[CONSTANT_VELOCITY], fde
    assert fde[POLARIS] <= MAX_FDE_OVER_LANE_FOLLOWING * fde[LANE_FOLLOWING], fde


def test_the_readmes_demo_numbers_are_what_the_demo_measures(demo_metrics):
    measured = {method: round(demo_metrics.metrics[method]["minFDE1"], 1) for method in README_MIN_FDE1}
    assert measured == README_MIN_FDE1


@pytest.fixture(scope="module")
def turning_run():
    """The shipped network's output on every frame of both turns, with its head activity recorded."""
    model, checkpoint = load_model(DEFAULT_CHECKPOINT)
    model.float()
    recorder = HiddenUnitRecorder(output_head_layers(model))
    outputs = {}
    with torch.no_grad():
        for scenario_type, seed in TURNS.items():
            frames = scenario_frames(generate_scenario(scenario_type, seed), checkpoint.feature_config)
            outputs[scenario_type] = model(collate([frame.sample for frame in frames]))
    recorder.close()
    return outputs, recorder.live_fractions()


def test_no_output_head_of_the_shipped_checkpoint_is_dead(turning_run):
    _, live = turning_run
    dead = [name for name, fraction in live.items() if fraction == 0.0]
    assert not dead, f"heads without a live hidden unit: {dead}"


@pytest.mark.parametrize("scenario_type, sign", [("starting_left_turn", 1.0), ("starting_right_turn", -1.0)])
def test_the_planned_mode_of_the_last_stage_turns(turning_run, scenario_type, sign):
    outputs, _ = turning_run
    last = outputs[scenario_type].stages[-1]
    top = last.logits.argmax(dim=-1)
    endpoints = last.cartesian[torch.arange(len(top)), top, -1].numpy()
    angles = np.degrees(np.arctan2(endpoints[:, 1], endpoints[:, 0]))
    assert (sign * angles).max() >= MIN_TURN_DEGREES


def test_standing_at_red_the_planned_mode_goes_further_when_the_light_turns_green():
    model, checkpoint = load_model(DEFAULT_CHECKPOINT)
    model.float()
    samples = [frame.sample for seed in LIGHT_SEEDS
               for frame in scenario_frames(generate_scenario(LIGHT_SCENARIO, seed), checkpoint.feature_config)]
    response = light_response(model, samples, ProbeConfig(horizons_s=(LIGHT_HORIZON_S,)))
    assert response["frames"] >= len(LIGHT_SEEDS)
    red, green = response["red"]["refined"][0], response["red_to_green"]["refined"][0]
    assert green >= MIN_GREEN_OVER_RED * red, f"{green:.2f} m on green against {red:.2f} m on red"
