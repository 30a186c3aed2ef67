"""Histories on the 10 Hz grid from timestamps and per-frame arrays (no devkit needed)."""

from __future__ import annotations

import numpy as np
import pytest

from polaris_planner.contract import AgentType
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.history_grid import (
    FrameArrays,
    TimeGrid,
    agent_histories,
    history_slots,
)


def test_history_slots_follow_timestamps_at_any_rate():
    ten_hz = np.arange(22) * 100_000
    assert history_slots(ten_hz, 21).tolist() == list(range(1, 22))
    twenty_hz = np.arange(43) * 50_000
    assert history_slots(twenty_hz, 21).tolist() == list(range(2, 43, 2))
    short = np.arange(5) * 100_000
    assert history_slots(short, 7).tolist() == [-1, -1, 0, 1, 2, 3, 4]
    gap = np.array([0, 100_000, 400_000, 500_000])
    assert history_slots(gap, 6, TimeGrid()).tolist() == [0, 1, -1, -1, 2, 3]
    jittered = np.array([0, 130_000, 200_000])  # 30 ms off the grid is beyond the 25 ms tolerance
    assert history_slots(jittered, 3).tolist() == [0, -1, 2]
    with pytest.raises(ValueError, match="increase"):
        history_slots([0, 0], 2)
    with pytest.raises(ValueError, match="non-empty"):
        history_slots([], 2)


def _frame(tokens, x, kind=AgentType.VEHICLE, length=4.5):
    count = len(tokens)
    pose = np.stack([np.asarray(x, float), np.zeros(count), np.full(count, 0.1)], axis=1)
    return FrameArrays(list(tokens), np.full(count, int(kind)), np.tile([length, 2.0], (count, 1)), pose,
                       np.tile([5.0, 0.0], (count, 1)))


def test_frames_stack_into_per_track_histories_in_order_of_first_sight():
    frames = [_frame(["a"], [1.0]), None, _frame(["b", "a"], [7.0, 2.0]),
              _frame(["b"], [8.0], kind=AgentType.CYCLIST, length=1.8)]
    histories = agent_histories(frames)
    assert histories.ids == ["a", "b"]
    assert histories.valid.tolist() == [[True, False, True, False], [False, False, True, True]]
    np.testing.assert_array_equal(histories.pose[0, :, 0], [1.0, 0.0, 2.0, 0.0])  # unobserved slots stay zero
    np.testing.assert_array_equal(histories.pose[1, :, 0], [0.0, 0.0, 7.0, 8.0])
    np.testing.assert_array_equal(histories.velocity[0, 2], [5.0, 0.0])
    assert histories.types.tolist() == [int(AgentType.VEHICLE), int(AgentType.CYCLIST)]  # the latest wins
    np.testing.assert_array_equal(histories.size[1], [1.8, 2.0])


def test_no_tracks_anywhere_give_empty_histories_of_the_grid_length():
    histories = agent_histories([None, _frame([], []), None])
    assert histories.ids == [] and histories.valid.shape == (0, 3) and histories.pose.shape == (0, 3, 3)
