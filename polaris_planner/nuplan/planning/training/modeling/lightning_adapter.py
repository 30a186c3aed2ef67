"""The devkit face of `PolarisLightningModule`: the same module, reading the devkit's batches.

The devkit's data module yields `(features, targets, scenarios)`. The contract batch is
`features["polaris"]`; the ego's target comes from the target builder (`targets["trajectory"]`,
non-finite poses = unobserved) and is written into agent row 0 of the batch, so the objective and
the validation metrics are exactly those of the devkit-free trainer. The trained network is the
`PolarisModelWrapper`'s own, so there is one network per run.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

import torch

from polaris_planner.contract import ContractError, PolarisBatch
from polaris_planner.nuplan.planning.training.modeling.polaris_model_wrapper import PolarisModelWrapper
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.polaris_feature_builder import (
    FEATURE_NAME,
)
from polaris_planner.nuplan.planning.training.preprocessing.target_builders.ego_future_target_builder import (
    TARGET_NAME,
)
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig


def with_ego_target(batch: PolarisBatch, trajectory: torch.Tensor) -> PolarisBatch:
    """`batch` with agent 0's target taken from an ego trajectory (B, F, 3); NaN rows are unobserved."""
    steps = batch.target_xy.shape[2]
    if trajectory.ndim != 3 or trajectory.shape[0] != batch.batch_size or trajectory.shape[1:] != (steps, 3):
        raise ContractError(f"ego target must be ({batch.batch_size}, {steps}, 3), got {tuple(trajectory.shape)}")
    trajectory = trajectory.to(device=batch.target_xy.device, dtype=batch.target_xy.dtype)
    valid = torch.isfinite(trajectory).all(dim=-1)
    clean = torch.where(valid[..., None], trajectory, torch.zeros_like(trajectory))
    fields = batch.as_dict()
    fields["target_xy"] = fields["target_xy"].clone()
    fields["target_heading"] = fields["target_heading"].clone()
    fields["target_valid"] = fields["target_valid"].clone()
    fields["agent_scored"] = fields["agent_scored"].clone()
    fields["target_xy"][:, 0] = clean[..., :2]
    fields["target_heading"][:, 0] = clean[..., 2]
    fields["target_valid"][:, 0] = valid
    fields["agent_scored"][:, 0] = batch.agent_history_valid[:, 0, -1] & valid.all(dim=-1)
    return PolarisBatch(**fields)


class DevkitPolarisModule(PolarisLightningModule):
    """`PolarisLightningModule` training a `PolarisModelWrapper`'s network on devkit batches."""

    def __init__(self, wrapper: PolarisModelWrapper, optim_config: OptimConfig,
                 metadata: Optional[Mapping[str, Any]] = None) -> None:
        super().__init__(wrapper.model_config, wrapper.feature_config, optim_config, metadata=metadata,
                         model=wrapper.polaris)

    def polaris_batch(self, batch: Any) -> PolarisBatch:
        try:
            features, targets = batch[0], batch[1]
            feature, trajectory = features[FEATURE_NAME], targets[TARGET_NAME]
        except (TypeError, KeyError, IndexError) as error:
            raise TypeError(f"expected a devkit batch (features, targets, scenarios) with features[{FEATURE_NAME!r}] "
                            f"and targets[{TARGET_NAME!r}], got {type(batch).__name__}: {error}") from error
        return with_ego_target(feature.batch(), trajectory.data)
