"""The Lightning module trains a tiny network, logs its terms and writes usable checkpoints."""

from __future__ import annotations

import pytest
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from polaris_planner.checkpoints import load_checkpoint
from polaris_planner.contract import collate
from polaris_planner.features.config import FeatureConfig
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig
from tests.synthetic import FEATURES, handful, tiny_model_config


def _module(**optim) -> PolarisLightningModule:
    torch.manual_seed(0)
    return PolarisLightningModule(
        tiny_model_config(), FEATURES, OptimConfig(**{"lr": 3e-2, "warmup_steps": 2, "total_steps": 20, **optim}),
        metadata={"trained_on": "synthetic straight lanes"},
    )


def _loader(samples, batch_size=4):
    return DataLoader(samples, batch_size=batch_size, shuffle=False, collate_fn=collate)


def _mean_loss(module: PolarisLightningModule, samples) -> float:
    module.eval()
    with torch.no_grad():
        batch = collate(samples)
        return float(module.objective(module.model(batch), batch)["loss"])


def _trainer(tmp_path, **kwargs) -> pl.Trainer:
    return pl.Trainer(
        accelerator="cpu", devices=1, logger=pl.loggers.CSVLogger(tmp_path, name="logs"), enable_progress_bar=False,
        enable_model_summary=False, default_root_dir=tmp_path, **kwargs,
    )


def test_a_few_steps_reduce_the_loss_and_log_every_term(tmp_path):
    samples = handful(8)
    module = _module()
    before = _mean_loss(module, samples)
    trainer = _trainer(tmp_path, max_steps=20, limit_val_batches=1, check_val_every_n_epoch=10, enable_checkpointing=False)
    trainer.fit(module, _loader(samples, batch_size=8), _loader(samples, batch_size=8))
    after = _mean_loss(module, samples)
    assert after < 0.75 * before
    logged = set(trainer.logged_metrics)
    for name in ("train/loss_step", "train/proposal/reg_cartesian_step", "train/refine1/cls_step",
                 "val/loss", "val/proposal/reg_polar", "val/minFDE1", "val/minADE6", "val/MR6", "val/brier_minFDE6"):
        assert name in logged, name


def test_lightning_checkpoint_is_readable_by_the_shared_loader_and_resumable(tmp_path):
    samples = handful(4)
    module = _module()
    trainer = _trainer(tmp_path, max_steps=3, limit_val_batches=0)
    trainer.fit(module, _loader(samples))
    path = tmp_path / "step3.ckpt"
    trainer.save_checkpoint(path)
    loaded = load_checkpoint(path)
    assert loaded.model_config == module.model_config
    assert loaded.feature_config == FEATURES
    assert loaded.metadata["trained_on"] == "synthetic straight lanes"
    model = loaded.build_model()
    batch = collate(samples)
    module.eval()
    with torch.no_grad():
        torch.testing.assert_close(model(batch).final.cartesian, module.model(batch).final.cartesian)
    resumed = PolarisLightningModule.from_training_checkpoint(str(path))
    assert resumed.optim_config == module.optim_config
    trainer = _trainer(tmp_path, max_steps=5, limit_val_batches=0)
    trainer.fit(resumed, _loader(samples), ckpt_path=str(path))
    assert trainer.global_step == 5


def test_configs_must_agree():
    with pytest.raises(ValueError, match="history steps"):
        PolarisLightningModule(tiny_model_config(), FeatureConfig(history_steps=10), OptimConfig())
    with pytest.raises(ValueError, match="future steps"):
        PolarisLightningModule(tiny_model_config(), FeatureConfig(future_steps=60), OptimConfig())


def test_other_batch_types_are_rejected_with_a_hint():
    with pytest.raises(TypeError, match="override polaris_batch"):
        _module().training_step({"features": 1}, 0)


def test_training_only_some_parts_leaves_the_rest_unchanged_and_survives_resume(tmp_path):
    samples = handful(4)
    module = _module(trainable=("refinements",))
    before = {name: p.detach().clone() for name, p in module.model.named_parameters()}
    trainer = _trainer(tmp_path, max_steps=3, limit_val_batches=0)
    trainer.fit(module, _loader(samples))
    moved = {name for name, p in module.model.named_parameters() if not torch.equal(p, before[name])}
    assert moved and all(name.startswith("refinements.") for name in moved)
    path = tmp_path / "partial.ckpt"
    trainer.save_checkpoint(path)
    resumed = PolarisLightningModule.from_training_checkpoint(str(path))
    assert resumed.optim_config.trainable == ("refinements",)
    assert {n for n, p in resumed.model.named_parameters() if p.requires_grad} == {
        n for n, p in module.model.named_parameters() if n.startswith("refinements.")}
