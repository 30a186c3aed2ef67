"""`PolarisModelWrapper`: Polaris as the devkit's `TorchModuleWrapper` (`model=polaris_model`).

The devkit asks a model for its feature and target builders (caching, data loading) and, in its own
ML planner, for `forward(features)["trajectory"]`. This wrapper owns the network (built from
`PolarisConfig.nuplan()` plus overrides) and the two builders, with one feature config for both, so
cached features always fit the network they are trained with. Training through the devkit trains
this very network inside `PolarisLightningModule` (see `lightning_adapter.py`).
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import torch
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
from nuplan.planning.training.modeling.torch_module_wrapper import TorchModuleWrapper
from nuplan.planning.training.modeling.types import FeaturesType, TargetsType
from nuplan.planning.training.preprocessing.features.trajectory import Trajectory

from polaris_planner.features.config import FeatureConfig
from polaris_planner.geometry.paths import path_headings
from polaris_planner.kernels.engine import forward_inference
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.polaris import Polaris
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.polaris_feature_builder import (
    FEATURE_NAME,
    PolarisFeatureBuilder,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.scene import NuplanFeatureConfig
from polaris_planner.nuplan.planning.training.preprocessing.features.polaris_feature import PolarisFeature
from polaris_planner.nuplan.planning.training.preprocessing.target_builders.ego_future_target_builder import (
    TARGET_NAME,
    EgoFutureTargetBuilder,
)
from polaris_planner.time_sampling import DT


def build_configs(model: Optional[Dict[str, Any]] = None,
                  features: Optional[Dict[str, Any]] = None) -> tuple[PolarisConfig, FeatureConfig]:
    """The network and feature configs from overrides; history and horizon lengths must agree."""
    feature_config = FeatureConfig(**(features or {}))
    overrides = {"history_steps": feature_config.history_length, "future_steps": feature_config.future_steps,
                 **(model or {})}
    model_config = PolarisConfig.nuplan(**overrides)
    if (model_config.history_steps, model_config.future_steps) != (feature_config.history_length,
                                                                   feature_config.future_steps):
        raise ValueError(
            f"model history/future steps {model_config.history_steps}/{model_config.future_steps} do not match the "
            f"features' {feature_config.history_length}/{feature_config.future_steps}; set them in features only")
    return model_config, feature_config


class PolarisModelWrapper(TorchModuleWrapper):
    """The devkit-facing model: builders + the Polaris network."""

    def __init__(self, model: Optional[Dict[str, Any]] = None, features: Optional[Dict[str, Any]] = None,
                 map_refresh_distance: float = NuplanFeatureConfig.map_refresh_distance) -> None:
        model_config, feature_config = build_configs(model, features)
        steps = feature_config.future_steps
        super().__init__(
            future_trajectory_sampling=TrajectorySampling(num_poses=steps, interval_length=DT),
            feature_builders=[PolarisFeatureBuilder(feature_config,
                                                    NuplanFeatureConfig(map_refresh_distance=map_refresh_distance))],
            target_builders=[EgoFutureTargetBuilder(num_poses=steps, time_horizon=steps * DT)],
        )
        self.model_config = model_config
        self.feature_config = feature_config
        self.polaris = Polaris(model_config)

    def forward(self, features: FeaturesType) -> TargetsType:
        """The top mode of the last refinement as a devkit Trajectory (x, y, heading from the path)."""
        feature = features[FEATURE_NAME]
        if not isinstance(feature, PolarisFeature):
            raise TypeError(f"features[{FEATURE_NAME!r}] must be a PolarisFeature, got {type(feature).__name__}")
        batch = feature.batch().to(next(self.polaris.parameters()).device)
        xy = forward_inference(self.polaris, batch).top_mode().cartesian  # the kernels where no gradient is recorded
        heading = torch.as_tensor(path_headings(xy.detach().cpu().numpy()), dtype=xy.dtype, device=xy.device)
        return {TARGET_NAME: Trajectory(data=torch.cat([xy, heading[..., None]], dim=-1))}
