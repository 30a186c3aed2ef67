"""Devkit-free training on a folder of scenario files (`polaris-planner train`).

Flow: list the scenario files, split them by scenario into train/validation, cache their features
once (the features package's resumable cache; later runs and epochs only read it), train the
`PolarisLightningModule` with CSV and TensorBoard logs, keep the best (val/minFDE1) and the last
Lightning checkpoints (both resumable, both readable by the planner), and export the best one as a
plain `polaris.pt`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Subset

from polaris_planner.checkpoints import DEFAULT_TRAINING_DATA_NOTE, CheckpointError, PolarisCheckpoint, load_checkpoint
from polaris_planner.contract import collate
from polaris_planner.evaluation.frames import scenario_files, split_by_scenario
from polaris_planner.features.cache import CachedSampleDataset, SamplingConfig, build_cache
from polaris_planner.features.config import AugmentationConfig, FeatureConfig
from polaris_planner.model.config import GROWABLE_FIELDS, TRAINING_FIELDS, PolarisConfig
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.callbacks import Throughput
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.lightning_trainer import CHECKPOINT_DIR, LAST_CHECKPOINT, build_trainer, save_and_export
from polaris_planner.training.optim import TRAINING_PRECISIONS, OptimConfig

logger = logging.getLogger(__name__)

BEST_METRIC = "val/minFDE1"


@dataclass
class TrainRunConfig:
    """One training run; the CLI fills it, tests build it directly."""

    data_dir: Path
    out_dir: Path
    cache_dir: Optional[Path] = None  # default: <out_dir>/feature_cache
    model: PolarisConfig = field(default_factory=PolarisConfig.nuplan)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)
    epochs: int = 20
    warmup_epochs: int = 2
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-2
    val_fraction: float = 0.1
    split_seed: int = 0
    seed: int = 0
    max_time_s: Optional[float] = None  # stop after this much wall time (the schedule still spans all epochs)
    max_steps: int = -1  # -1: no step limit (tests and smoke runs set one)
    threads: Optional[int] = None
    loader_workers: int = 0
    cache_workers: int = 1
    resume: Optional[Path] = None
    init_weights: Optional[Path] = None  # start from these weights (and their configs), fresh schedule
    # With init_weights: values for the checkpoint's TRAINING_FIELDS (e.g. {"dropout": 0.0}), which do not
    # change the parameters, and GROWABLE_FIELDS turned on (e.g. {"route_light_query": True}), whose new
    # part starts at zero output; every other network field comes from the checkpoint.
    training_options: Dict[str, Any] = field(default_factory=dict)
    trainable: Tuple[str, ...] = ()  # top-level network parts to train, the rest frozen; empty: all
    # With init_weights: overwrite this refinement stage (1-based) with the one before it, e.g. 2 to
    # replace a stage whose head has died (training.head_health) by a trained, live copy.
    reseed_stage: Optional[int] = None
    progress: bool = True
    export_half: bool = False
    precision: str = "32-true"  # or "bf16-mixed": forward and objective under bf16 autocast (lightning_trainer)

    def __post_init__(self) -> None:
        self.data_dir, self.out_dir = Path(self.data_dir), Path(self.out_dir)
        if self.epochs < 1 or self.warmup_epochs < 0 or self.warmup_epochs > self.epochs:
            raise ValueError(f"need epochs >= 1 and 0 <= warmup_epochs <= epochs, got {self.epochs}, {self.warmup_epochs}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.precision not in TRAINING_PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(TRAINING_PRECISIONS)}, got {self.precision!r}")
        if self.max_time_s is not None and self.max_time_s <= 0:
            raise ValueError(f"max_time_s must be > 0, got {self.max_time_s}")
        if self.resume is not None and self.init_weights is not None:
            raise ValueError("resume continues a run (weights, optimiser, schedule); init_weights starts a new "
                             "one from a checkpoint's weights: give one of them")
        if self.reseed_stage is not None and self.init_weights is None:
            raise ValueError("reseed_stage copies a trained refinement stage into the next one: it needs init_weights")
        settable = TRAINING_FIELDS + tuple(GROWABLE_FIELDS)
        unknown = sorted(set(self.training_options) - set(settable))
        if unknown:
            raise ValueError(f"training_options may set only {', '.join(settable)}; got {', '.join(unknown)}")

    @property
    def feature_cache(self) -> Path:
        return Path(self.cache_dir) if self.cache_dir else self.out_dir / "feature_cache"


@dataclass
class TrainResult:
    """What a run produced and how fast it went."""

    best_checkpoint: Optional[Path]
    last_checkpoint: Path
    exported: Path
    throughput: Throughput
    wall_seconds: float
    num_train_samples: int
    num_val_samples: int
    metrics: Dict[str, float]
    dead_heads: List[str]  # output heads with no live hidden unit at the last validation


def _subset(dataset: CachedSampleDataset, scenarios: Sequence[Path]) -> Subset:
    wanted = {str(p) for p in scenarios}
    return Subset(dataset, [i for i, e in enumerate(dataset.entries) if e["scenario"] in wanted])


def load_growing(model: Polaris, initial: PolarisCheckpoint) -> List[str]:
    """Load a checkpoint's weights into `model`, which may have parts the checkpoint lacks because a
    GROWABLE_FIELDS switch was turned on; those keep their zero-output initialisation. Returns the grown
    parts. Turning a switch off would drop trained weights, and any other mismatch is a broken
    checkpoint: both are errors."""
    config: PolarisConfig = model.config
    dropped = [f for f in GROWABLE_FIELDS if getattr(initial.model_config, f) and not getattr(config, f)]
    if dropped:
        raise ValueError(f"{initial.path} was trained with {', '.join(dropped)} on; turning it off would drop "
                         "trained weights")
    grown = [part for f, part in GROWABLE_FIELDS.items() if getattr(config, f) and not getattr(initial.model_config, f)]
    result = model.load_state_dict(initial.state_dict, strict=False)
    stray = [k for k in result.missing_keys if k.split(".")[0] not in grown] + list(result.unexpected_keys)
    if stray:
        raise CheckpointError(f"{initial.path} does not fit the network: {', '.join(stray[:5])}")
    return grown


def prepare_data(config: TrainRunConfig, features: FeatureConfig) -> tuple[Subset, Subset]:
    """Cache every scenario's features once, then split the cached samples by scenario."""
    files = scenario_files(config.data_dir)
    train_files, val_files = split_by_scenario(files, config.val_fraction, config.split_seed)
    logger.info("%d scenario files: %d for training, %d for validation", len(files), len(train_files), len(val_files))
    summary = build_cache(files, config.feature_cache, features, config.sampling, workers=config.cache_workers,
                          progress=config.progress)
    logger.info("feature cache %s: %d samples (%.1f scenarios/s, %d reused, %d failed)", config.feature_cache,
                summary.num_samples, summary.scenarios_per_second, summary.num_reused_scenarios, len(summary.failures))
    train_set = CachedSampleDataset(config.feature_cache, features, config.augmentation)
    val_set = CachedSampleDataset(config.feature_cache, features)
    train, val = _subset(train_set, train_files), _subset(val_set, val_files)
    if not len(train):
        raise ValueError(f"no training samples from {config.data_dir}: every scenario failed or was too short")
    return train, val


def new_module(config: TrainRunConfig, steps_per_epoch: int) -> PolarisLightningModule:
    """A fresh module whose schedule spans `config.epochs` of `steps_per_epoch` steps."""
    optim = OptimConfig.from_epochs(config.epochs, config.warmup_epochs, steps_per_epoch, lr=config.lr,
                                    weight_decay=config.weight_decay, trainable=config.trainable)
    metadata = {
        "trained_on": DEFAULT_TRAINING_DATA_NOTE,
        "data_dir": str(config.data_dir),
        "augmentation": dataclasses.asdict(config.augmentation),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    return PolarisLightningModule(config.model, config.features, optim, metadata=metadata)


def resolve_resume(resume: Optional[Path | str], out_dir: Path) -> Optional[Path]:
    """`--resume last` means the run folder's last checkpoint; a path must exist."""
    if resume is None:
        return None
    path = Path(out_dir) / CHECKPOINT_DIR / LAST_CHECKPOINT if str(resume) == "last" else Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint to resume from not found: {path}")
    return path


def train(config: TrainRunConfig) -> TrainResult:
    """Run training end to end; returns where the checkpoints are and the measured throughput."""
    started = time.perf_counter()
    if config.threads:
        torch.set_num_threads(config.threads)
    pl.seed_everything(config.seed, workers=True, verbose=False)
    config.resume = resolve_resume(config.resume, config.out_dir)
    module: Optional[PolarisLightningModule] = None
    initial: Optional[PolarisCheckpoint] = None
    features = config.features
    if config.resume is not None:
        logger.info("resuming from %s: network, feature and schedule configs come from the checkpoint", config.resume)
        module = PolarisLightningModule.from_training_checkpoint(str(config.resume))
        features = module.feature_config
    elif config.init_weights is not None:
        initial = load_checkpoint(config.init_weights)
        logger.info("starting from the weights of %s: network and feature configs come from it", config.init_weights)
        free_fields = TRAINING_FIELDS + tuple(GROWABLE_FIELDS)
        for name, given, recorded, free in (("network", config.model, initial.model_config, free_fields),
                                            ("feature", config.features, initial.feature_config, ())):
            differing = [f.name for f in dataclasses.fields(recorded)
                         if f.name not in free and getattr(given, f.name, None) != getattr(recorded, f.name)]
            if differing:
                logger.warning("init_weights: the given %s config is ignored (the checkpoint's differs in %s)", name,
                               ", ".join(differing))
        config.model = dataclasses.replace(initial.model_config, **config.training_options)
        stages = config.model.refinement_stages
        if config.reseed_stage is not None and not 2 <= config.reseed_stage <= stages:
            raise ValueError(f"reseed_stage must be in 2..{stages} for {config.init_weights} ({stages} refinement "
                             f"stage(s)), got {config.reseed_stage}")
        config.features = initial.feature_config
        features = config.features
    train_set, val_set = prepare_data(config, features)
    loader_args: Dict[str, Any] = dict(batch_size=config.batch_size, collate_fn=collate, num_workers=config.loader_workers,
                                       persistent_workers=config.loader_workers > 0)
    # a short last batch is dropped unless it is the only one
    train_loader = DataLoader(train_set, shuffle=True, drop_last=len(train_set) > config.batch_size, **loader_args)
    val_loader = DataLoader(val_set, shuffle=False, **loader_args) if len(val_set) else None
    steps_per_epoch = len(train_loader)
    if module is None:
        module = new_module(config, steps_per_epoch)
        if initial is not None:
            grown = load_growing(module.model, initial)
            module.metadata["initialised_from"] = str(initial.path)
            if grown:
                module.metadata["grown"] = ", ".join(grown)
                logger.info("new part(s) %s start at zero output: the network first plans as %s does",
                            ", ".join(grown), initial.path)
            if config.reseed_stage is not None:
                module.model.reseed_refinement_stage(config.reseed_stage)
                module.metadata["reseeded"] = f"refine{config.reseed_stage} from refine{config.reseed_stage - 1}"
                logger.info("refinement stage %d starts as a copy of stage %d", config.reseed_stage,
                            config.reseed_stage - 1)
    elif module.optim_config.total_steps != config.epochs * steps_per_epoch:
        logger.warning("the resumed schedule spans %d steps, --epochs %d gives %d: the learning rate follows the "
                       "checkpoint's schedule", module.optim_config.total_steps, config.epochs,
                       config.epochs * steps_per_epoch)
    if config.resume is not None and config.trainable and tuple(config.trainable) != module.optim_config.trainable:
        logger.warning("the resumed run trains %s as its checkpoint records; the given trainable parts (%s) are "
                       "ignored", ", ".join(module.optim_config.trainable) or "the whole network",
                       ", ".join(config.trainable))
    if module.optim_config.trainable:
        trained = sum(p.numel() for p in module.model.parameters() if p.requires_grad)
        total = sum(p.numel() for p in module.model.parameters())
        logger.info("training only %s (%d of %d parameters); the rest of the network is frozen",
                    ", ".join(module.optim_config.trainable), trained, total)
    # Training runs the schedule's steps, not a count of epochs: a session stopped by max_time or max_steps in
    # the middle of an epoch resumes with the remaining steps (on a fresh shuffle) instead of ending there.
    schedule_steps = module.optim_config.total_steps
    run = build_trainer(config.out_dir, BEST_METRIC if val_loader else None, dict(
        accelerator="auto", devices=1, max_epochs=-1, precision=config.precision,
        max_steps=min(config.max_steps, schedule_steps) if config.max_steps > 0 else schedule_steps,
        max_time={"seconds": config.max_time_s} if config.max_time_s else None,
        enable_progress_bar=config.progress, log_every_n_steps=min(50, steps_per_epoch), num_sanity_val_steps=0,
        enable_model_summary=config.progress, limit_val_batches=1.0 if val_loader else 0,
    ), progress_bar=config.progress)
    trainer = run.trainer
    logger.info("training on %d samples (%d steps per epoch, batch %d), validating on %d", len(train_set),
                steps_per_epoch, config.batch_size, len(val_set))
    trainer.fit(module, train_loader, val_loader, ckpt_path=str(config.resume) if config.resume else None)
    saved = save_and_export(run, half_precision=config.export_half)
    if val_loader is not None and BEST_METRIC not in trainer.callback_metrics:
        # stopped (max_time / max_steps) before any validation: report the weights it stopped with
        trainer.validate(module, val_loader, verbose=False)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
    throughput = run.throughput.total
    result = TrainResult(saved.best, saved.last, saved.exported, throughput, time.perf_counter() - started,
                         len(train_set), len(val_set), metrics, run.heads.dead_heads)
    logger.info("trained %d samples in %.1f s of training batches: %.2f samples/s; exported %s",
                throughput.samples, throughput.seconds, throughput.samples_per_second, saved.exported)
    return result
