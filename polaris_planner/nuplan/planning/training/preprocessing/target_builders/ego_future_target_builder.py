"""The ego's expert future as the devkit's `Trajectory` target: 80 rear-axle poses over 8 s, ego frame.

The devkit's own ego-trajectory target builder raises when a log ends before the horizon, which
aborts a whole caching job; here the missing poses are NaN (the devkit `Trajectory` has no mask) and
the training adapter turns non-finite poses into `target_valid = False`.
"""

from __future__ import annotations

from typing import Type

import numpy as np
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.training.preprocessing.features.abstract_model_feature import AbstractModelFeature
from nuplan.planning.training.preprocessing.features.trajectory import Trajectory
from nuplan.planning.training.preprocessing.target_builders.abstract_target_builder import AbstractTargetBuilder

from polaris_planner.geometry.polar import pose_to_local
from polaris_planner.time_sampling import FUTURE

TARGET_NAME = "trajectory"  # the key the devkit's ML planner and callbacks read


class EgoFutureTargetBuilder(AbstractTargetBuilder):
    """`scenario` -> Trajectory (num_poses, 3) of x, y, heading relative to the current rear axle."""

    def __init__(self, num_poses: int = FUTURE.num_steps, time_horizon: float = FUTURE.horizon_s) -> None:
        if num_poses < 1 or not time_horizon > 0:
            raise ValueError(f"need num_poses >= 1 and time_horizon > 0, got {num_poses}, {time_horizon}")
        self.num_poses = int(num_poses)
        self.time_horizon = float(time_horizon)

    @classmethod
    def get_feature_unique_name(cls) -> str:
        return TARGET_NAME

    @classmethod
    def get_feature_type(cls) -> Type[AbstractModelFeature]:
        return Trajectory  # type: ignore[return-value]

    def get_targets(self, scenario: AbstractScenario) -> Trajectory:
        current = scenario.initial_ego_state.rear_axle
        future = list(scenario.get_ego_future_trajectory(iteration=0, time_horizon=self.time_horizon,
                                                         num_samples=self.num_poses))[: self.num_poses]
        poses = np.full((self.num_poses, 3), np.nan, dtype=np.float64)
        if future:
            global_poses = np.array([[s.rear_axle.x, s.rear_axle.y, s.rear_axle.heading] for s in future])
            poses[: len(future)] = pose_to_local(global_poses, np.array([current.x, current.y, current.heading]))
        return Trajectory(data=poses.astype(np.float32))
