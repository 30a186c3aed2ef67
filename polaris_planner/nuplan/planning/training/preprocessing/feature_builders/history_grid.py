"""Histories on the network's 10 Hz grid, from plain timestamps and per-frame arrays (devkit-free).

Histories are put on a fixed 10 Hz grid ending at the current step by timestamp, whatever the
source's sampling (nuPlan logs are 20 Hz, simulation buffers follow the scenario's database
interval); grid slots with no state close enough are unobserved. `observations` turns devkit objects
into these arrays; nothing here imports nuplan, so the assembly is tested without the devkit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from polaris_planner.contract import AgentType
from polaris_planner.features.snapshot import AgentHistories
from polaris_planner.time_sampling import DT, US_PER_S


@dataclass(frozen=True)
class TimeGrid:
    """The 10 Hz grid histories are placed on."""

    interval_s: float = DT  # the network's step (nuPlan's planning rate)
    tolerance_fraction: float = 0.25  # a state counts for a slot within this fraction of a step (ours)


@dataclass
class FrameArrays:
    """One frame of tracked objects (ego excluded): N tokens, types, sizes, box-centre poses, global velocities."""

    tokens: List[str]
    types: np.ndarray  # (N,) int64 AgentType
    size: np.ndarray  # (N, 2) length, width
    pose: np.ndarray  # (N, 3)
    velocity: np.ndarray  # (N, 2)


def history_slots(times_us: Sequence[int], steps: int, grid: TimeGrid = TimeGrid()) -> np.ndarray:
    """For each of `steps` grid slots (oldest first, the last one = the last time), the index of the
    source state at that time, or -1 when none lies within the tolerance."""
    times = np.asarray(times_us, dtype=np.int64)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"need a non-empty sequence of timestamps, got shape {times.shape}")
    if np.any(np.diff(times) <= 0):
        raise ValueError("history timestamps must increase strictly")
    step_us = int(round(grid.interval_s * US_PER_S))
    wanted = times[-1] - step_us * np.arange(steps - 1, -1, -1, dtype=np.int64)
    right = np.clip(np.searchsorted(times, wanted), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    nearest = np.where(np.abs(times[left] - wanted) < np.abs(times[right] - wanted), left, right)
    close = np.abs(times[nearest] - wanted) <= grid.tolerance_fraction * step_us
    return np.where(close, nearest, -1)


def agent_histories(frames: Sequence[Optional[FrameArrays]]) -> AgentHistories:
    """Stack frames (one per grid slot, None = no observation) into per-track histories."""
    steps = len(frames)
    rows: Dict[str, int] = {}
    for frame in frames:
        for token in frame.tokens if frame is not None else ():
            rows.setdefault(token, len(rows))
    count = len(rows)
    if count == 0:
        return AgentHistories.empty(steps)
    types = np.full(count, int(AgentType.OTHER), np.int64)
    size = np.zeros((count, 2))
    pose, velocity = np.zeros((count, steps, 3)), np.zeros((count, steps, 2))
    valid = np.zeros((count, steps), bool)
    for step, frame in enumerate(frames):
        if frame is None or not frame.tokens:
            continue
        index = np.fromiter((rows[t] for t in frame.tokens), np.int64, len(frame.tokens))
        pose[index, step], velocity[index, step], valid[index, step] = frame.pose, frame.velocity, True
        types[index], size[index] = frame.types, frame.size  # the latest observation wins
    return AgentHistories(list(rows), types, size, pose, velocity, valid)
