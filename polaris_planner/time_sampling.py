"""The project's time grid in one place: the step, the history and future lengths, microseconds.

nuPlan plans at 10 Hz and scores 8 s ahead; the network sees 2 s of history before the current step
(21 states with it). The devkit groups a step count with its spacing in `TrajectorySampling`
(num_poses, interval_length, time_horizon); `TimeSampling` is the same grouping without the devkit.
Scenario files, worlds, features, metrics, the trajectory conversion and the nuPlan adapters import
these values instead of writing 0.1, 20 or 80 themselves. Numpy-free, devkit-free.
"""

from __future__ import annotations

from dataclasses import dataclass

US_PER_S = 1_000_000  # timestamps are integer microseconds (nuPlan's convention)
DT = 0.1  # s between two steps: nuPlan's planning rate, the scenario files' rate and the network's step


@dataclass(frozen=True)
class TimeSampling:
    """`num_steps` steps `step_s` apart (the devkit's `num_poses` and `interval_length`)."""

    num_steps: int
    step_s: float = DT

    def __post_init__(self) -> None:
        if self.num_steps < 0 or not self.step_s > 0:
            raise ValueError(f"need num_steps >= 0 and step_s > 0, got {self.num_steps}, {self.step_s}")

    @property
    def horizon_s(self) -> float:
        """The time the steps span (the devkit's `time_horizon`)."""
        return self.num_steps * self.step_s

    @property
    def step_us(self) -> int:
        return round(self.step_s * US_PER_S)


HISTORY = TimeSampling(20)  # 2 s before the current step: a simulatable log's history, the network's input
FUTURE = TimeSampling(80)  # 8 s ahead: nuPlan's planning horizon, the network's output, expert futures
SIMULATION = TimeSampling(150)  # 15 s simulated per procedural scenario (a nuPlan scenario's length)

HISTORY_STEPS = HISTORY.num_steps
FUTURE_STEPS = FUTURE.num_steps
SIMULATION_STEPS = SIMULATION.num_steps
STEP_US = round(DT * US_PER_S)  # 100,000

# Argoverse 2 motion forecasting, also 10 Hz: 5 s observed (the current step last), 6 s predicted.
AV2_HISTORY = TimeSampling(50)
AV2_FUTURE = TimeSampling(60)
