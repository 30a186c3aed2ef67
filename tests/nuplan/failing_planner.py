"""A test planner that raises on chosen scenario types and brakes elsewhere: a simulation that fails on
purpose, so the reports of failed simulations can be checked without a real planner bug."""

from __future__ import annotations

from typing import Sequence

from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.simulation.planner.abstract_planner import PlannerInitialization

from polaris_planner.nuplan.braking_planner import BrakingPlanner


class FailingPlanner(BrakingPlanner):
    """Raises in `initialize` on the scenario types in `fail_types`, so the devkit reports those
    simulations as failed; on every other scenario it brakes to a stop."""

    requires_scenario: bool = True

    def __init__(self, scenario: AbstractScenario, fail_types: Sequence[str]):
        super().__init__()
        self._scenario_type = scenario.scenario_type
        self._fail_types = frozenset(fail_types)

    def initialize(self, initialization: PlannerInitialization) -> None:
        if self._scenario_type in self._fail_types:
            raise RuntimeError(f"FailingPlanner fails on {self._scenario_type} by design")
