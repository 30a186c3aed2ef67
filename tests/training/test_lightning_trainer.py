"""The one Trainer set-up of the three front doors: its checkpoints, monitors and loggers."""

import pytorch_lightning as pl
import pytest

from polaris_planner.training.callbacks import ThroughputMonitor
from polaris_planner.training.head_health import HeadActivityMonitor
from polaris_planner.training.lightning_trainer import CHECKPOINT_DIR, build_trainer


class Marker(pl.Callback):
    pass


def test_checkpoints_monitors_and_loggers(tmp_path):
    run = build_trainer(tmp_path, "val/minFDE6", dict(accelerator="cpu", max_steps=3, enable_progress_bar=False),
                        mode="max", save_top_k=2, tensorboard=False, extra_callbacks=[Marker()])
    assert run.trainer.max_steps == 3 and run.checkpoint_dir == tmp_path / CHECKPOINT_DIR
    assert run.trainer.checkpoint_callback is run.best
    assert (run.best.monitor, run.best.mode, run.best.save_top_k, run.best.save_last) == ("val/minFDE6", "max", 2, True)
    assert run.best.dirpath == str(tmp_path / CHECKPOINT_DIR)
    kinds = [type(c) for c in run.trainer.callbacks]  # Lightning moves checkpoint callbacks last
    order = [ThroughputMonitor, HeadActivityMonitor, pl.callbacks.LearningRateMonitor, Marker]
    assert [k for k in kinds if k in order] == order
    assert run.throughput in run.trainer.callbacks and run.heads in run.trainer.callbacks
    assert [type(lg) for lg in run.trainer.loggers] == [pl.loggers.CSVLogger]


def test_tensorboard_and_progress_bar(tmp_path):
    pytest.importorskip("tensorboard")
    run = build_trainer(tmp_path, None, dict(accelerator="cpu"), progress_bar=True)
    assert [type(lg) for lg in run.trainer.loggers] == [pl.loggers.CSVLogger, pl.loggers.TensorBoardLogger]
    assert run.best.monitor is None
    assert any(isinstance(c, pl.callbacks.TQDMProgressBar) for c in run.trainer.callbacks)
