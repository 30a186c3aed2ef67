"""The shipped checkpoint is alive and turns with the road.

The shipped checkpoint (run L) fails these checks, a known defect: its last refinement stage's theta
head has died, so its refined modes point straight ahead (|theta| <= 0.033 rad) in every turn while
the proposals turn, and the held-out averages hide it because most frames drive straight. Run N, which
reseeded that stage and passes these checks, drove worse in closed loop and is not shipped
(docs/training.md). The tests are strict expected failures: they turn red the day a shipped checkpoint
passes them, so that this note is removed with the defect.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, load_model
from polaris_planner.contract import collate
from polaris_planner.evaluation.frames import scenario_frames
from polaris_planner.training.head_health import HiddenUnitRecorder, output_head_layers
from polaris_planner.worlds import generate_scenario

KNOWN_DEFECT = "run L's last refinement stage has a dead theta head and does not turn (docs/training.md)"
pytestmark = [
    pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="the shipped checkpoint is not installed"),
    pytest.mark.xfail(strict=True, reason=KNOWN_DEFECT),
]

# The demo's two turns from a standstill (its default seeds); both turn by more than 60 degrees.
TURNS = {"starting_left_turn": 2, "starting_right_turn": 3}
MIN_TURN_DEGREES = 30.0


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
