"""A planner that brakes to a standstill along its current heading: a floor for benchmark scores.

A builder and metric engine that are faithful must score it clearly below the expert (it makes no
progress); the devkit tests and the benchmark runner use it as that lower reference. Its states are
the trajectory conversion's safe stop (`stopping_states`), the project's one braking profile.
"""

from __future__ import annotations

from typing import Type

from nuplan.planning.simulation.observation.observation_type import DetectionsTracks, Observation
from nuplan.planning.simulation.planner.abstract_planner import AbstractPlanner, PlannerInitialization, PlannerInput
from nuplan.planning.simulation.trajectory.abstract_trajectory import AbstractTrajectory
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory

from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import ConversionConfig, stopping_states
from polaris_planner.time_sampling import DT, FUTURE


class BrakingPlanner(AbstractPlanner):
    """Brakes at a constant rate from the current speed, straight ahead, then stands still."""

    requires_scenario: bool = False

    def __init__(self, deceleration: float = 3.0, horizon_s: float = FUTURE.horizon_s, step_s: float = DT):
        if deceleration <= 0 or horizon_s <= 0 or step_s <= 0:
            raise ValueError("deceleration, horizon_s and step_s must be positive")
        self._conversion = ConversionConfig(step_s=step_s, stop_deceleration=deceleration)
        self._steps = int(round(horizon_s / step_s))

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self, initialization: PlannerInitialization) -> None:
        """Nothing to prepare: the plan depends only on the current ego state."""

    def observation_type(self) -> Type[Observation]:
        return DetectionsTracks  # type: ignore

    def compute_planner_trajectory(self, current_input: PlannerInput) -> AbstractTrajectory:
        ego = current_input.history.current_state[0]
        return InterpolatedTrajectory(stopping_states(ego, self._steps, self._conversion))
