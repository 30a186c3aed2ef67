"""Training on AV2 caches with the shared `PolarisLightningModule` (the paper's settings by default).

The network, objective, optimiser schedule, checkpoint contents and throughput callback are the
project's single implementations (`polaris_planner.training`); this module only wires AV2 caches,
multi-device training and the AV2 defaults: AdamW lr 1e-3, weight decay 1e-2, 80 epochs with 10 of
linear warm-up then cosine decay (to 1e-5, as the release), gradient clipping 5, batch 6 per device,
seed 2024. More than one device (or node) trains with Lightning's DDP.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import pytorch_lightning as pl

from polaris_planner.av2.dataset import Av2DataModule, LoaderConfig
from polaris_planner.model.config import PolarisConfig
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.lightning_trainer import build_trainer, save_and_export
from polaris_planner.training.optim import OptimConfig
from polaris_planner.training.train import resolve_resume

logger = logging.getLogger(__name__)

BEST_METRIC = "val/minFDE6"  # what the authors select checkpoints by
TRAINED_ON = "Argoverse 2 motion forecasting (train split)"


@dataclass
class Av2TrainConfig:
    train_cache: Path
    out_dir: Path
    val_cache: Optional[Path] = None
    model: PolarisConfig = field(default_factory=PolarisConfig.argoverse2)
    epochs: int = 80  # the paper (the authors' release: 60)
    warmup_epochs: int = 10
    lr: float = 1e-3
    weight_decay: float = 1e-2
    min_lr_ratio: float = 0.01  # cosine down to 1e-5 from 1e-3, as the release
    loader: LoaderConfig = field(default_factory=LoaderConfig)
    accelerator: str = "auto"
    devices: int = 1
    num_nodes: int = 1
    precision: str = "32-true"
    seed: int = 2024
    max_steps: int = -1  # -1: no limit (smoke runs set one)
    resume: Optional[Path] = None
    progress: bool = True

    def __post_init__(self) -> None:
        self.train_cache, self.out_dir = Path(self.train_cache), Path(self.out_dir)
        if self.epochs < 1 or not 0 <= self.warmup_epochs <= self.epochs:
            raise ValueError(
                f"need epochs >= 1 and 0 <= warmup_epochs <= epochs, got {self.epochs}, {self.warmup_epochs}"
            )
        if self.devices < 1 or self.num_nodes < 1:
            raise ValueError(f"devices and num_nodes must be >= 1, got {self.devices}, {self.num_nodes}")

    @property
    def world_size(self) -> int:
        return self.devices * self.num_nodes

    @property
    def strategy(self) -> str:
        return "ddp" if self.world_size > 1 else "auto"


@dataclass
class Av2TrainResult:
    best_checkpoint: Optional[Path]
    last_checkpoint: Path
    exported: Optional[Path]  # None on the processes of a multi-device run but the first
    samples_per_second: float
    wall_seconds: float
    metrics: Dict[str, float]
    dead_heads: List[str]  # output heads with no live hidden unit at the last validation


def train(config: Av2TrainConfig) -> Av2TrainResult:
    started = time.perf_counter()
    pl.seed_everything(config.seed, workers=True, verbose=False)
    data = Av2DataModule(config.train_cache, config.val_cache, config.loader)
    steps_per_epoch = max(1, len(data.train_dataset) // (config.loader.batch_size * config.world_size))
    resume = resolve_resume(config.resume, config.out_dir)
    if resume is not None:
        module = PolarisLightningModule.from_training_checkpoint(str(resume))
        if module.feature_config != data.feature_config:
            raise ValueError(f"{resume} was trained on other features than {config.train_cache} holds")
    else:
        optim = OptimConfig.from_epochs(config.epochs, config.warmup_epochs, steps_per_epoch, lr=config.lr,
                                        weight_decay=config.weight_decay, min_lr_ratio=config.min_lr_ratio)
        metadata = {"trained_on": TRAINED_ON, "train_cache": str(config.train_cache),
                    "created": time.strftime("%Y-%m-%d %H:%M:%S")}
        module = PolarisLightningModule(config.model, data.feature_config, optim, metadata=metadata)
    run = build_trainer(config.out_dir, BEST_METRIC if data.val_dataset else None, dict(
        accelerator=config.accelerator, devices=config.devices, num_nodes=config.num_nodes, strategy=config.strategy,
        precision=config.precision, max_epochs=config.epochs, max_steps=config.max_steps,
        enable_progress_bar=config.progress, enable_model_summary=config.progress,
        log_every_n_steps=min(50, steps_per_epoch), num_sanity_val_steps=0,
        limit_val_batches=1.0 if data.val_dataset else 0,
    ), tensorboard=False)
    trainer = run.trainer
    logger.info("training on %d AV2 samples (%d steps per epoch per device, %d device(s))",
                len(data.train_dataset), steps_per_epoch, config.world_size)
    trainer.fit(module, datamodule=data, ckpt_path=str(resume) if resume else None)
    saved = save_and_export(run)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
    return Av2TrainResult(saved.best, saved.last, saved.exported, run.throughput.total.samples_per_second,
                          time.perf_counter() - started, metrics, run.heads.dead_heads)

