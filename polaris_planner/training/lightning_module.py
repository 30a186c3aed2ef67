"""The one LightningModule: Polaris + its objective + AdamW with warm-up/cosine, for both trainers.

`polaris-planner train` and the devkit's `nuplan_run_training` (issue 6) use this class, so it imports
`pytorch_lightning` (the devkit's classes derive from it, not from `lightning.pytorch`) and nothing
from nuplan. Batches are `PolarisBatch`es; a devkit adapter overrides `polaris_batch` to unwrap its own.
Checkpoints written by Lightning carry the network and feature configs and the contract version, so
`polaris_planner.checkpoints.load_checkpoint` reads them like exported ones.
"""

from __future__ import annotations

import logging
from typing import Any, Dict, Mapping, Optional

import pytorch_lightning as pl
import torch

from polaris_planner.checkpoints import CheckpointError, checkpoint_entries, config_from_dict, config_to_dict
from polaris_planner.contract import PolarisBatch
from polaris_planner.evaluation.metrics import ForecastMetricConfig, forecast_metrics
from polaris_planner.features.config import FeatureConfig
from polaris_planner.kernels.engine import forward_inference
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.outputs import PolarisOutput
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.objective import PolarisObjective
from polaris_planner.training.optim import (
    OptimConfig,
    build_optimizer,
    build_scheduler,
    clip_gradients,
    restrict_trainable,
)

logger = logging.getLogger(__name__)

OPTIM_CONFIG_KEY = "optim_config"


class PolarisLightningModule(pl.LightningModule):
    """Trains `Polaris(model_config)`, or `model` when given (a network built from `model_config`, e.g. the
    devkit wrapper's), only its `optim_config.trainable` parts if any are named; logs every objective term
    ("train/...", "val/...") and the validation ego metrics of the last stage (val/minADE1, val/minFDE1,
    val/minADE6, val/minFDE6, val/MR6, val/brier_minFDE6).

    `feature_config` is recorded in checkpoints and only read for `history_length` and `future_steps`,
    so any front door's feature dataclass fits (the Argoverse 2 one too)."""

    def __init__(
        self,
        model_config: PolarisConfig,
        feature_config: FeatureConfig,
        optim_config: OptimConfig,
        metadata: Optional[Mapping[str, Any]] = None,
        metric_config: ForecastMetricConfig = ForecastMetricConfig(),
        model: Optional[Polaris] = None,
    ) -> None:
        super().__init__()
        if feature_config.history_length != model_config.history_steps:
            raise ValueError(
                f"feature config yields {feature_config.history_length} history steps, the network expects "
                f"{model_config.history_steps}"
            )
        if feature_config.future_steps != model_config.future_steps:
            raise ValueError(
                f"feature config yields {feature_config.future_steps} future steps, the network predicts "
                f"{model_config.future_steps}"
            )
        if model is not None and model.config != model_config:
            raise ValueError("the given network was built from another PolarisConfig than model_config")
        self.model_config = model_config
        self.feature_config = feature_config
        self.optim_config = optim_config
        self.metric_config = metric_config
        self.metadata: Dict[str, Any] = dict(metadata or {})
        self.model = model if model is not None else Polaris(model_config)
        restrict_trainable(self.model, optim_config.trainable)
        self.objective = PolarisObjective(model_config)

    # ---------------------------------------------------------------------------------------- steps

    def polaris_batch(self, batch: Any) -> PolarisBatch:
        """The contract batch inside whatever the data loader yields (here: the batch itself)."""
        if not isinstance(batch, PolarisBatch):
            raise TypeError(f"expected a PolarisBatch, got {type(batch).__name__}; override polaris_batch to adapt")
        return batch

    def forward(self, batch: PolarisBatch) -> PolarisOutput:
        return self.model(batch)

    def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        batch = self.polaris_batch(batch)
        terms = self.objective(self.model(batch), batch)
        self._log_terms("train", terms, batch.batch_size, on_step=True)
        return terms["loss"]

    def validation_step(self, batch: Any, batch_idx: int) -> None:
        batch = self.polaris_batch(batch)
        output = forward_inference(self.model, batch)  # no gradient here: the CPU kernels may run
        terms = self.objective(output, batch)
        self._log_terms("val", terms, batch.batch_size, on_step=False)
        scored = batch.target_valid[:, 0].any(dim=-1)
        if not bool(scored.any()):
            return
        final = output.final
        metrics = forecast_metrics(
            final.cartesian[scored], final.probabilities[scored], batch.target_xy[scored, 0],
            batch.target_valid[scored, 0], self.metric_config,
        )
        count = int(scored.sum())
        for name, value in metrics.items():
            self.log(f"val/{name}", value, batch_size=count, prog_bar=name == "minFDE1", sync_dist=True)

    def _log_terms(self, stage: str, terms: Mapping[str, torch.Tensor], batch_size: int, on_step: bool) -> None:
        for name, value in terms.items():
            self.log(
                f"{stage}/{name}", value.detach(), batch_size=batch_size, on_step=on_step, on_epoch=True,
                prog_bar=name == "loss", sync_dist=not on_step,
            )

    # ------------------------------------------------------------------------------------ optimiser

    def configure_optimizers(self) -> Dict[str, Any]:
        optimizer = build_optimizer(self.model, self.optim_config)
        scheduler = build_scheduler(optimizer, self.optim_config)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def configure_gradient_clipping(self, optimizer: torch.optim.Optimizer, gradient_clip_val=None,
                                    gradient_clip_algorithm=None) -> None:
        """Always clip to the optimiser config's norm (one place for the setting, both trainers)."""
        norm = clip_gradients(self.model.parameters(), self.optim_config)
        self.log("train/grad_norm", norm, on_step=True, on_epoch=False)

    # ---------------------------------------------------------------------------------- checkpoints

    def on_save_checkpoint(self, checkpoint: Dict[str, Any]) -> None:
        checkpoint.update(checkpoint_entries(self.model_config, self.feature_config, self.metadata))
        checkpoint[OPTIM_CONFIG_KEY] = config_to_dict(self.optim_config)

    @classmethod
    def from_training_checkpoint(cls, path: str, **overrides: Any) -> "PolarisLightningModule":
        """A module with the configs a Lightning checkpoint recorded (weights are restored by
        `Trainer.fit(ckpt_path=...)`, together with the optimiser state)."""
        from polaris_planner.checkpoints import load_checkpoint

        loaded = load_checkpoint(path)
        raw = torch.load(path, map_location="cpu", weights_only=True)
        if OPTIM_CONFIG_KEY not in raw:
            raise CheckpointError(f"{path} records no optimiser config: it is not a training checkpoint")
        optim_config = overrides.pop("optim_config", None) or config_from_dict(raw[OPTIM_CONFIG_KEY])
        return cls(loaded.model_config, loaded.feature_config, optim_config,
                   metadata=overrides.pop("metadata", loaded.metadata), **overrides)

