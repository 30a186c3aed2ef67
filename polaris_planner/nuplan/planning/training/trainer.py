"""Our training engine behind `nuplan_run_training +training=train_polaris`.

The devkit's own `build_training_engine` cannot run on current Lightning (it builds the removed
`DDPPlugin` and passes removed Trainer arguments). Everything else is the devkit's: the model is built
by its model builder from `model=polaris_model`, the scenarios by its scenario builders (or read back
from the feature cache with `cache.use_cache_without_dataset=true`), the split by its splitter, the
samples by its feature preprocessor and cache. What differs:
- the LightningModule is `PolarisLightningModule` (the devkit-free trainer's) via `DevkitPolarisModule`;
- the data module is the devkit's with `PolarisDataModule`'s two fixes;
- `pl.Trainer` takes `lightning.trainer.params` as they are (`lightning=polaris_lightning` holds
  Lightning-2 arguments), so DDP is configuration: `lightning.trainer.params.strategy=ddp` and
  `devices=N` (CPU processes with gloo, or GPUs);
- the best checkpoint (by `lightning.trainer.checkpoint.monitor`) is exported as `<output_dir>/polaris.pt`
  for `planner.polaris_planner.checkpoint_path=...`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import pytorch_lightning as pl
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nuplan.planning.script.builders.data_augmentation_builder import build_agent_augmentor
from nuplan.planning.script.builders.model_builder import build_torch_module_wrapper
from nuplan.planning.script.builders.scenario_builder import build_scenarios
from nuplan.planning.script.builders.splitter_builder import build_splitter
from nuplan.planning.training.preprocessing.feature_preprocessor import FeaturePreprocessor
from nuplan.planning.utils.multithreading.worker_pool import WorkerPool

from polaris_planner.checkpoints import DEFAULT_TRAINING_DATA_NOTE
from polaris_planner.nuplan.planning.training.data_loader.datamodule import PolarisDataModule
from polaris_planner.nuplan.planning.training.modeling.lightning_adapter import DevkitPolarisModule
from polaris_planner.nuplan.planning.training.modeling.polaris_model_wrapper import PolarisModelWrapper
from polaris_planner.training.lightning_trainer import (
    CHECKPOINT_DIR,
    LAST_CHECKPOINT,
    RunTrainer,
    build_trainer,
    save_and_export,
)
from polaris_planner.training.optim import OptimConfig

logger = logging.getLogger(__name__)

# Trainer arguments of the devkit's default_lightning.yaml that Lightning 2 no longer accepts.
REMOVED_TRAINER_ARGUMENTS = frozenset({
    "gpus", "amp_level", "auto_scale_batch_size", "auto_lr_find", "terminate_on_nan", "track_grad_norm",
    "checkpoint_callback", "resume_from_checkpoint", "weights_summary", "progress_bar_refresh_rate",
})


class TrainingConfigError(ValueError):
    """The training configuration cannot be used; the message names the setting."""


@dataclass
class PolarisTrainingEngine:
    """What `fit` needs: the trainer (and its checkpoint callbacks), the modules, where to resume from."""

    run: RunTrainer
    model: DevkitPolarisModule
    datamodule: PolarisDataModule
    resume_from: Optional[Path]

    @property
    def trainer(self) -> pl.Trainer:
        return self.run.trainer


def trainer_arguments(cfg: DictConfig) -> Dict[str, Any]:
    """`lightning.trainer.params` as Trainer keyword arguments; removed devkit-era arguments are refused."""
    params: Dict[str, Any] = OmegaConf.to_container(  # type: ignore[assignment]
        cfg.lightning.trainer.params, resolve=True)
    stale = sorted(REMOVED_TRAINER_ARGUMENTS & set(params))
    if stale:
        raise TrainingConfigError(
            f"lightning.trainer.params has arguments current Lightning removed: {', '.join(stale)}. Use "
            "lightning=polaris_lightning (+training=train_polaris selects it) and set accelerator/devices/strategy")
    if not cfg.get("gpu", True):
        params["accelerator"] = "cpu"
    return params


def build_datamodule(cfg: DictConfig, worker: WorkerPool,
                     wrapper: PolarisModelWrapper) -> Tuple[PolarisDataModule, int]:
    """The devkit's data-module wiring (splitter, preprocessor with the cache, scenarios, training-set
    augmentors such as `data_augmentation=[polaris_copycat]`) with our class, and the number of
    training samples (which the learning-rate schedule is sized by)."""
    preprocessor = FeaturePreprocessor(
        cache_path=cfg.cache.cache_path,
        force_feature_computation=cfg.cache.force_feature_computation,
        feature_builders=wrapper.get_list_of_required_feature(),
        target_builders=wrapper.get_list_of_computed_target(),
    )
    splitter = build_splitter(cfg.splitter)
    scenarios = build_scenarios(cfg, worker, wrapper)
    train_samples = int(len(splitter.get_train_samples(scenarios, worker)) * cfg.data_loader.datamodule.train_fraction)
    if train_samples < 1:
        raise TrainingConfigError("the splitter gave no training scenarios: check scenario_filter and splitter")
    datamodule = PolarisDataModule(
        feature_preprocessor=preprocessor,
        splitter=splitter,
        all_scenarios=scenarios,
        dataloader_params=cfg.data_loader.params,
        augmentors=build_agent_augmentor(cfg.data_augmentation) if cfg.get("data_augmentation") else None,
        worker=worker,
        scenario_type_sampling_weights=cfg.scenario_type_weights.scenario_type_sampling_weights,
        **cfg.data_loader.datamodule,
    )
    return datamodule, train_samples


def steps_per_epoch(cfg: DictConfig, train_samples: int, world_size: int) -> int:
    """Optimiser steps per epoch (for the warm-up/cosine schedule), as Lightning will count them."""
    params, loader = cfg.lightning.trainer.params, cfg.data_loader.params
    per_step = int(loader.batch_size) * world_size
    batches = train_samples // per_step if loader.get("drop_last", False) else math.ceil(train_samples / per_step)
    limit = params.get("limit_train_batches", 1.0)
    if isinstance(limit, int) and not isinstance(limit, bool):
        batches = min(batches, limit)
    else:
        batches = int(batches * float(limit))
    return max(1, batches // max(int(params.get("accumulate_grad_batches", 1)), 1))


def latest_last_checkpoint(output_dir: Path) -> Optional[Path]:
    """The newest `checkpoints/last.ckpt` among earlier runs of the same experiment (sibling folders)."""
    pattern = f"*/{CHECKPOINT_DIR}/{LAST_CHECKPOINT}"
    candidates = [p for p in output_dir.parent.glob(pattern) if output_dir not in p.parents]
    return max(candidates, key=lambda p: p.stat().st_mtime) if candidates else None


def extra_callbacks(cfg: DictConfig) -> List[pl.Callback]:
    """Any `callbacks.<name>` the user adds, after the standard ones of `build_trainer`."""
    callbacks: List[pl.Callback] = []
    for name, callback_cfg in (cfg.get("callbacks") or {}).items():
        callback = instantiate(callback_cfg)
        if not isinstance(callback, pl.Callback):
            raise TrainingConfigError(f"callbacks.{name} is a {type(callback).__name__}, not a Lightning callback")
        callbacks.append(callback)
    return callbacks


def build_training_engine(cfg: DictConfig, worker: WorkerPool) -> PolarisTrainingEngine:
    """Model, data module, Lightning module and trainer from a composed `default_training` config."""
    wrapper = build_torch_module_wrapper(cfg.model)
    if not isinstance(wrapper, PolarisModelWrapper):
        raise TrainingConfigError(f"+training=train_polaris trains model=polaris_model, got {type(wrapper).__name__}")
    datamodule, train_samples = build_datamodule(cfg, worker, wrapper)
    output_dir = Path(cfg.output_dir)
    checkpoint_cfg = cfg.lightning.trainer.checkpoint
    run = build_trainer(output_dir, checkpoint_cfg.monitor, trainer_arguments(cfg), mode=checkpoint_cfg.mode,
                        save_top_k=checkpoint_cfg.save_top_k, extra_callbacks=extra_callbacks(cfg))
    trainer = run.trainer
    settings = cfg.polaris_training
    if int(settings.warmup_epochs) > int(cfg.lightning.trainer.params.max_epochs):
        raise TrainingConfigError(f"polaris_training.warmup_epochs={settings.warmup_epochs} exceeds "
                                  f"lightning.trainer.params.max_epochs={cfg.lightning.trainer.params.max_epochs}")
    per_epoch = steps_per_epoch(cfg, train_samples, trainer.world_size)
    optim = OptimConfig.from_epochs(
        int(cfg.lightning.trainer.params.max_epochs), int(settings.warmup_epochs), per_epoch, lr=float(settings.lr),
        weight_decay=float(settings.weight_decay), min_lr_ratio=float(settings.min_lr_ratio),
        grad_clip_norm=float(settings.grad_clip_norm), trainable=tuple(settings.trainable))
    metadata = {"trained_on": settings.get("trained_on") or DEFAULT_TRAINING_DATA_NOTE,
                "trainer": "nuplan_run_training",
                "scenario_builder": str(cfg.scenario_builder.get("_target_", "")), "job_name": str(cfg.job_name),
                "created": time.strftime("%Y-%m-%d %H:%M:%S")}
    module = DevkitPolarisModule(wrapper, optim, metadata=metadata)
    resume = latest_last_checkpoint(output_dir) if cfg.lightning.trainer.checkpoint.resume_training else None
    if cfg.lightning.trainer.checkpoint.resume_training and resume is None:
        raise TrainingConfigError(f"resume_training is set but no earlier {CHECKPOINT_DIR}/{LAST_CHECKPOINT} exists "
                                  f"next to {output_dir}")
    logger.info("Polaris training: %d steps per epoch on %d process(es), lr %.2g, resume from %s", per_epoch,
                trainer.world_size, optim.lr, resume)
    return PolarisTrainingEngine(run, module, datamodule, resume)


def fit(engine: PolarisTrainingEngine, export_half: bool = False) -> Optional[Path]:
    """Train, then (on the main process) export the best checkpoint, or the last one, as polaris.pt."""
    engine.trainer.fit(engine.model, datamodule=engine.datamodule,
                       ckpt_path=str(engine.resume_from) if engine.resume_from else None)
    saved = save_and_export(engine.run, half_precision=export_half)
    if saved.exported is not None:
        logger.info("exported %s (from %s): planner.polaris_planner.checkpoint_path=%s", saved.exported.name,
                    (saved.best or saved.last).name, saved.exported)
    return saved.exported
