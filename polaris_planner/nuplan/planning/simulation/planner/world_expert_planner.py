"""`WorldExpertPlanner`: the procedural worlds' expert as a privileged devkit planner.

It reads the scenario (`requires_scenario = True`: map, signal states and every logged road user,
future included) and at each step asks `polaris_planner.worlds.expert.WorldExpert` for the plan the
generator's driver would follow from the simulated ego state, wherever that is. It is the label
source of closed-loop training, and closed loop it shows that those labels are worth imitating.
Only scenarios of our own scenario builder carry the log it needs (`PolarisScenario.scenario_data`).
"""

from __future__ import annotations

import dataclasses
import logging
from typing import List, Optional, Type

import numpy as np
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks, Observation
from nuplan.planning.simulation.planner.abstract_planner import AbstractPlanner, PlannerInitialization, PlannerInput
from nuplan.planning.simulation.trajectory.abstract_trajectory import AbstractTrajectory
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory

from polaris_planner.geometry.polar import pose_to_local
from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import (
    ConversionConfig,
    plan_to_states,
    stopping_states,
)
from polaris_planner.time_sampling import FUTURE_STEPS
from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.expert import WorldExpert

logger = logging.getLogger(__name__)

# The expert's plan is smooth already (a kinematically consistent path, IDM+ speeds): no smoothing.
EXPERT_CONVERSION = ConversionConfig(smoothing_window=0)
# s: the LQR tracker follows a change of the plan's curvature about a second late (it fits one
# steering rate over its 1 s horizon), so the plan turns as the lane does 1.5 s ahead: tracked, the ego
# stays on the lane through tight turns (starting_right_turn leaves the drivable area without).
TRACKING_LEAD_S = 1.5


def tracked_expert_config(tracking_lead_s: float) -> WorldConfig:
    """The worlds' configuration with the expert's plans turning `tracking_lead_s` ahead of its lanes."""
    config = WorldConfig()
    lane_return = dataclasses.replace(config.expert.lane_return, tracking_lead=tracking_lead_s)
    return dataclasses.replace(config, expert=dataclasses.replace(config.expert, lane_return=lane_return))


def expert_states(expert: WorldExpert, row: int, current: EgoState) -> List[EgoState]:
    """The expert's plan from `current` at log row `row` as the devkit's trajectory states."""
    axle = current.rear_axle
    dynamics = current.dynamic_car_state
    plan = expert.plan(row, (axle.x, axle.y, axle.heading), dynamics.rear_axle_velocity_2d.x, dynamics.rear_axle_acceleration_2d.x)
    local = pose_to_local(plan.pose[1:], np.array([axle.x, axle.y, axle.heading]))
    return plan_to_states(local[:, :2], current, EXPERT_CONVERSION)


class WorldExpertPlanner(AbstractPlanner):
    """Privileged: replans with the worlds' expert from the current ego state every step."""

    requires_scenario: bool = True

    def __init__(self, scenario: AbstractScenario, horizon_steps: int = FUTURE_STEPS, tracking_lead_s: float = TRACKING_LEAD_S):
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        if not tracking_lead_s >= 0.0:
            raise ValueError(f"tracking_lead_s must be >= 0, got {tracking_lead_s}")
        self._scenario = scenario
        self._horizon_steps = int(horizon_steps)
        self._tracking_lead_s = float(tracking_lead_s)
        self._expert: Optional[WorldExpert] = None
        self.fallback_count = 0

    def name(self) -> str:
        return self.__class__.__name__

    def observation_type(self) -> Type[Observation]:
        return DetectionsTracks  # type: ignore[return-value]

    def initialize(self, initialization: PlannerInitialization) -> None:
        data = getattr(self._scenario, "scenario_data", None)
        if data is None:
            raise TypeError(
                f"WorldExpertPlanner needs a scenario of polaris_planner's scenario builder (it reads the log); "
                f"got {type(self._scenario).__name__}"
            )
        self._expert = WorldExpert(data, tracked_expert_config(self._tracking_lead_s), horizon_steps=self._horizon_steps)

    def compute_planner_trajectory(self, current_input: PlannerInput) -> AbstractTrajectory:
        if self._expert is None:
            raise RuntimeError("WorldExpertPlanner.compute_planner_trajectory called before initialize()")
        current: EgoState = current_input.history.current_state[0]
        iteration = current_input.iteration.index
        try:
            return InterpolatedTrajectory(expert_states(self._expert, self._scenario.log_index(iteration), current))
        except Exception as error:  # never crash a simulation: brake, and say why (in full the first time)
            logger.warning("WorldExpertPlanner: the expert failed at iteration %d (%s: %s); braking to a stop",
                           iteration, type(error).__name__, error, exc_info=self.fallback_count == 0)
            self.fallback_count += 1
            return InterpolatedTrajectory(stopping_states(current, self._horizon_steps, EXPERT_CONVERSION))
