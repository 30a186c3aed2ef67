"""scripts/bench_training.py --breakdown: every module's forward and backward is observed, the input-side
encoders included (their inputs need no gradient, so a plain module backward hook never spans them)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import torch

from polaris_planner.contract import collate
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig
from tests.synthetic import FEATURES, straight_sample, tiny_model_config

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_training.py"


def _script():
    spec = importlib.util.spec_from_file_location("bench_training", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_breakdown_times_every_module_forward_and_backward():
    torch.manual_seed(0)
    module = PolarisLightningModule(tiny_model_config(), FEATURES, OptimConfig(warmup_steps=1, total_steps=10))
    optimizer = module.configure_optimizers()["optimizer"]
    batch = collate([straight_sample(speed) for speed in (0.0, 5.0)])
    result = _script().breakdown(module, optimizer, batch, steps=2)
    seconds = result["seconds"]
    for name, child in module.model.named_children():
        names = [f"{name}.{i}" for i in range(len(child))] if isinstance(child, torch.nn.ModuleList) else [name]
        for key in names:
            assert seconds[f"forward/{key}"] > 0.0, key
            assert seconds[f"backward/{key}"] > 0.0, key  # 0 for the encoders with plain backward hooks
    parts = sum(value for key, value in seconds.items() if key != "step")
    np.testing.assert_allclose(parts, seconds["step"], rtol=0.1)  # two steps: medians are means, so parts add up
    assert isinstance(result["minor_page_faults_per_step"], int)
    assert not any(hooks for hooks in (module.model._forward_hooks, module.model.agent_encoder._forward_hooks))
