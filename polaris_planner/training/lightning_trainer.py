"""The one Lightning `Trainer` set-up every front door trains with: `polaris-planner train`, the AV2
trainer and `nuplan_run_training` (`nuplan/planning/training/trainer.py`).

A run keeps, under `<out_dir>/checkpoints/`, the best Lightning checkpoint by one validation metric and
the last one (both resumable, both readable by the planner), logs to CSV (and TensorBoard), measures
throughput, dead output heads and the learning rate, and ends by exporting the best checkpoint (or the
last) as a plain `<out_dir>/polaris.pt`. What differs between the front doors (devices, schedule
length, time limits, progress output, extra callbacks) comes in as Trainer arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Mapping, Optional, Sequence

import pytorch_lightning as pl

from polaris_planner.checkpoints import export_checkpoint
from polaris_planner.training.callbacks import ThroughputMonitor
from polaris_planner.training.head_health import HeadActivityMonitor

CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last.ckpt"
EXPORTED_CHECKPOINT = "polaris.pt"


@dataclass
class RunTrainer:
    """The trainer and the callbacks whose results a front door reads after `fit`."""

    trainer: pl.Trainer
    best: pl.callbacks.ModelCheckpoint
    throughput: ThroughputMonitor
    heads: HeadActivityMonitor
    out_dir: Path

    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / CHECKPOINT_DIR


@dataclass
class RunCheckpoints:
    """What a finished run left: `exported` is None on the processes of a multi-process run but the first."""

    best: Optional[Path]
    last: Path
    exported: Optional[Path]


def build_trainer(out_dir: Path | str, monitor: Optional[str], trainer_arguments: Mapping[str, Any], *,
                  mode: str = "min", save_top_k: int = 1, tensorboard: bool = True, progress_bar: bool = False,
                  extra_callbacks: Sequence[pl.Callback] = ()) -> RunTrainer:
    """A `pl.Trainer` writing to `out_dir`, best checkpoint by `monitor` (None: no validation, only the
    last is kept), with `trainer_arguments` passed as they are; `progress_bar` adds a per-step bar."""
    out_dir = Path(out_dir)
    best = pl.callbacks.ModelCheckpoint(
        dirpath=out_dir / CHECKPOINT_DIR, filename="best-epoch{epoch:03d}", monitor=monitor, mode=mode,
        save_top_k=save_top_k, save_last=True, auto_insert_metric_name=False,
    )
    throughput, heads = ThroughputMonitor(), HeadActivityMonitor()
    callbacks: List[pl.Callback] = [best, throughput, heads, pl.callbacks.LearningRateMonitor(logging_interval="step")]
    if progress_bar:
        callbacks.append(pl.callbacks.TQDMProgressBar(refresh_rate=1))
    callbacks.extend(extra_callbacks)
    loggers: List[pl.loggers.Logger] = [pl.loggers.CSVLogger(out_dir, name="csv")]
    if tensorboard:
        loggers.append(pl.loggers.TensorBoardLogger(out_dir, name="tensorboard"))
    trainer = pl.Trainer(logger=loggers, callbacks=callbacks, default_root_dir=out_dir, **trainer_arguments)
    return RunTrainer(trainer, best, throughput, heads, out_dir)


def save_and_export(run: RunTrainer, half_precision: bool = False) -> RunCheckpoints:
    """After `fit`: save the last checkpoint (max_time / max_steps may stop after ModelCheckpoint's last
    save; every process takes part), then, on the first process, export the best one or else the last."""
    last = run.checkpoint_dir / LAST_CHECKPOINT
    run.trainer.save_checkpoint(last)
    best = Path(run.best.best_model_path) if run.best.best_model_path else None
    if not run.trainer.is_global_zero:
        return RunCheckpoints(best, last, None)
    exported = export_checkpoint(best or last, run.out_dir / EXPORTED_CHECKPOINT, half_precision=half_precision)
    return RunCheckpoints(best, last, exported)
