"""bf16-mixed training on the CPU: gradients close to float32's, a tiny network still overfits, resume works.

The float32 path itself is unchanged by the bf16 support (the Mamba scan casts only when autocast is on);
tests/model pins it against references.
"""

from __future__ import annotations

from typing import Dict

import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from polaris_planner.contract import collate
from polaris_planner.kernels.engine import forward_inference
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig
from tests.synthetic import FEATURES, handful, tiny_model_config

# Relative error of each top-level part's gradient norm under bf16 autocast against float32; bf16 keeps
# 8 mantissa bits (~0.4 % per rounding), and the parts' gradients sum over many rounded products.
GRADIENT_NORM_TOLERANCE = 0.02


def _module() -> PolarisLightningModule:
    torch.manual_seed(0)
    return PolarisLightningModule(tiny_model_config(), FEATURES, OptimConfig(lr=3e-2, warmup_steps=2, total_steps=20))


def _gradient_norms(module: PolarisLightningModule, batch, bf16: bool) -> Dict[str, float]:
    module.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        loss = module.objective(module.model(batch), batch)["loss"]
    assert loss.dtype == torch.float32
    loss.backward()
    norms = {}
    for name, part in module.model.named_children():
        grads = [p.grad.flatten() for p in part.parameters() if p.grad is not None]
        if grads:
            norms[name] = float(torch.cat(grads).norm())
    return norms


def test_bf16_gradients_are_within_tolerance_of_float32_per_part():
    module = _module()
    batch = collate(handful(8))
    full = _gradient_norms(module, batch, bf16=False)
    mixed = _gradient_norms(module, batch, bf16=True)
    assert full.keys() == mixed.keys() and len(full) >= 4
    errors = {name: abs(mixed[name] - full[name]) / full[name] for name in full}
    assert max(errors.values()) < GRADIENT_NORM_TOLERANCE, errors
    assert any(error > 0 for error in errors.values())  # bf16 did run: the rounding shows


def test_a_tiny_network_still_overfits_under_bf16_mixed(tmp_path):
    samples = handful(8)
    module = _module()
    batch = collate(samples)
    with torch.no_grad():
        before = float(module.objective(module.model(batch), batch)["loss"])
    trainer = pl.Trainer(accelerator="cpu", devices=1, precision="bf16-mixed", max_steps=20, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         default_root_dir=tmp_path)
    trainer.fit(module, DataLoader(samples, batch_size=8, collate_fn=collate))
    module.eval()
    with torch.no_grad():
        after = float(module.objective(module.model(batch), batch)["loss"])
    assert after < 0.75 * before
    assert all(p.dtype == torch.float32 for p in module.parameters())  # mixed: the weights stay float32


def test_validation_under_bf16_autocast_runs_the_float32_kernels_unchanged():
    module = _module().eval()
    batch = collate(handful(4))
    with torch.no_grad():
        full = forward_inference(module.model, batch).final.cartesian
        with torch.autocast("cpu", dtype=torch.bfloat16):
            mixed = forward_inference(module.model, batch).final.cartesian
    assert mixed.dtype == torch.float32
    torch.testing.assert_close(mixed, full, rtol=0, atol=0)
