"""`PolarisCopycatAugmentor` (`data_augmentation=[polaris_copycat]`): the project's copycat
counter-measures inside the devkit's data pipeline.

The same `features.augment_sample` as the devkit-free trainer (ego pose/speed perturbation, ego history
dropout), drawn afresh for every sample read from the cache. In the devkit pipeline the ego's future
lives in the target builder's `Trajectory`, so it is moved into the sample for the perturbation (it is
world data and must be re-expressed in the perturbed ego frame) and back out again.
"""

from __future__ import annotations

import os
from typing import List, Optional, Tuple

import numpy as np
import torch
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.training.data_augmentation.abstract_data_augmentation import AbstractAugmentor
from nuplan.planning.training.data_augmentation.data_augmentation_util import ParameterToScale, ScalingDirection
from nuplan.planning.training.modeling.types import FeaturesType, TargetsType
from nuplan.planning.training.preprocessing.features.trajectory import Trajectory

from polaris_planner.contract import PolarisSample
from polaris_planner.features.augment import augment_sample
from polaris_planner.features.config import AugmentationConfig
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.polaris_feature_builder import (
    FEATURE_NAME,
)
from polaris_planner.nuplan.planning.training.preprocessing.features.polaris_feature import PolarisFeature
from polaris_planner.nuplan.planning.training.preprocessing.target_builders.ego_future_target_builder import (
    TARGET_NAME,
)


def with_ego_future(sample: PolarisSample, trajectory: np.ndarray) -> PolarisSample:
    """A copy of `sample` whose agent-0 target is `trajectory` (F, 3); non-finite rows are unobserved."""
    out = sample.copy()
    valid = np.isfinite(trajectory).all(axis=-1)
    out.target_xy[0] = np.where(valid[:, None], trajectory[:, :2], 0.0)
    out.target_heading[0] = np.where(valid, trajectory[:, 2], 0.0)
    out.target_valid[0] = valid
    return out


def ego_future_of(sample: PolarisSample) -> np.ndarray:
    """Agent 0's target as a devkit trajectory array (F, 3), NaN where unobserved."""
    poses = np.concatenate([sample.target_xy[0], sample.target_heading[0, :, None]], axis=-1)
    return np.where(sample.target_valid[0][:, None], poses, np.nan).astype(np.float32)


class PolarisCopycatAugmentor(AbstractAugmentor):
    """Ego perturbation and history dropout on `features["polaris"]`, with `targets["trajectory"]`."""

    def __init__(self, augment_prob: float = 0.5, history_dropout_prob: float = 0.3, max_position_offset: float = 1.0,
                 max_heading_offset: float = 0.15, max_speed_fraction: float = 0.2,
                 perturb_history: str = "rigid") -> None:
        self._augment_prob = float(augment_prob)
        self._history_dropout_prob = float(history_dropout_prob)
        self._offsets = dict(max_position_offset=max_position_offset, max_heading_offset=max_heading_offset,
                             max_speed_fraction=max_speed_fraction, perturb_history=perturb_history)
        self.config()  # validate now
        self._rng: Optional[np.random.Generator] = None
        self._rng_pid: Optional[int] = None

    def config(self) -> AugmentationConfig:
        """The current settings (the devkit's augmentation scheduler may change `_augment_prob`)."""
        return AugmentationConfig(perturb_probability=self._augment_prob,
                                  history_dropout_probability=self._history_dropout_prob, **self._offsets)

    def _generator(self) -> np.random.Generator:
        """One generator per process, seeded from torch's per-worker seed (seed_everything(workers=True))."""
        if self._rng is None or self._rng_pid != os.getpid():
            self._rng = np.random.default_rng(torch.initial_seed() % 2**63)
            self._rng_pid = os.getpid()
        return self._rng

    def augment(self, features: FeaturesType, targets: TargetsType,
                scenario: Optional[AbstractScenario] = None) -> Tuple[FeaturesType, TargetsType]:
        feature, trajectory = features[FEATURE_NAME], targets[TARGET_NAME]
        ego_future = np.asarray(trajectory.data.cpu() if isinstance(trajectory.data, torch.Tensor) else trajectory.data,
                                dtype=np.float64)
        sample = augment_sample(with_ego_future(feature.sample(), ego_future), self.config(), self._generator())
        features = {**features, FEATURE_NAME: PolarisFeature.from_sample(sample)}
        targets = {**targets, TARGET_NAME: Trajectory(data=ego_future_of(sample))}
        return features, targets

    @property
    def required_features(self) -> List[str]:
        return [FEATURE_NAME]

    @property
    def required_targets(self) -> List[str]:
        return [TARGET_NAME]

    @property
    def augmentation_probability(self) -> ParameterToScale:
        return ParameterToScale(param=self._augment_prob, param_name="_augment_prob",
                                scaling_direction=ScalingDirection.MAX)
