"""Seeded perturbations of the ego's start state, to measure how planners recover from off the log.

`StartPerturbation` moves the ego sideways, turns it and scales its speed at iteration 0, by amounts
drawn uniformly within the given bounds from a generator seeded by (seed, scenario token): the same
arguments always give the same starts, whatever the scenario order or the worker; the side offset is
kept where the ego's box stays on the drivable area (see `apply`). Only the devkit's
*initial* ego state changes (`initial_ego_state`, where its controllers start); the logged expert
trajectory that the metrics compare with, and the history before the start, stay the log's.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any, Callable, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D

from polaris_planner.nuplan.scenario_builder.scenario import PolarisScenario


@dataclass(frozen=True)
class StartPerturbation:
    """Bounds of the start perturbation; each draw is uniform in [-bound, bound]."""

    lateral: float = 1.5  # m, to the ego's left (negative: right), at the rear axle
    heading: float = 0.2  # rad
    speed: float = 0.3  # fraction of the logged speed
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.lateral, self.heading, self.speed) < 0 or self.speed > 1:
            raise ValueError(f"perturbation bounds must be >= 0 (speed <= 1), got {self}")

    def draw(self, token: str) -> Tuple[float, float, float]:
        """(lateral offset m, heading change rad, speed factor) for the scenario `token`."""
        key = int.from_bytes(hashlib.sha256(f"{self.seed}:{token}".encode()).digest()[:8], "little")
        u = np.random.default_rng(key).uniform(-1.0, 1.0, 3)
        return float(u[0] * self.lateral), float(u[1] * self.heading), float(1.0 + u[2] * self.speed)

    def apply(self, state: EgoState, token: str, fits: Callable[[EgoState], bool] = lambda _: True) -> EgoState:
        """The perturbed state. Where the drawn side offset would put the ego's box where `fits` says it
        does not fit (off the drivable area: no planner can recover from that), the other side is
        tried, then half the offset each side, then none."""
        lateral, turn, factor = self.draw(token)
        candidates = [self._moved(state, side, turn, factor) for side in (lateral, -lateral, lateral / 2, -lateral / 2)]
        return next((c for c in candidates if fits(c)), self._moved(state, 0.0, turn, factor))

    @staticmethod
    def _moved(state: EgoState, lateral: float, turn: float, factor: float) -> EgoState:
        axle = state.rear_axle
        x = axle.x - lateral * math.sin(axle.heading)
        y = axle.y + lateral * math.cos(axle.heading)
        dynamics = state.dynamic_car_state
        velocity = dynamics.rear_axle_velocity_2d
        return EgoState.build_from_rear_axle(
            rear_axle_pose=StateSE2(x, y, axle.heading + turn),
            rear_axle_velocity_2d=StateVector2D(velocity.x * factor, velocity.y * factor),
            rear_axle_acceleration_2d=dynamics.rear_axle_acceleration_2d,
            tire_steering_angle=state.tire_steering_angle,
            time_point=state.time_point,
            vehicle_parameters=state.car_footprint.vehicle_parameters,
            angular_vel=dynamics.angular_velocity,
            angular_accel=dynamics.angular_acceleration,
        )


class PerturbedStartScenario(PolarisScenario):
    """A `PolarisScenario` whose simulation starts from a perturbed ego state."""

    def __init__(self, *args: Any, perturbation: StartPerturbation, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._perturbation = perturbation

    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...]]:
        return _rebuild, (super().__reduce__()[1], self._perturbation)

    @property
    def perturbation(self) -> StartPerturbation:
        return self._perturbation

    @property
    def initial_ego_state(self) -> EgoState:
        drivable = shapely.union_all([Polygon(a.polygon) for a in self.scenario_data.map.drivable_areas])

        def fits(state: EgoState) -> bool:
            corners = np.array([[c.x, c.y] for c in state.car_footprint.all_corners()])
            return bool(shapely.contains_xy(drivable, corners[:, 0], corners[:, 1]).all())

        return self._perturbation.apply(self.get_ego_state_at_iteration(0), self.token, fits)


def _rebuild(arguments: Tuple[Any, ...], perturbation: StartPerturbation) -> PerturbedStartScenario:
    return PerturbedStartScenario(*arguments, perturbation=perturbation)
