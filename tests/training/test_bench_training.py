"""scripts/bench_training.py --breakdown: every module's forward and backward is observed, the input-side
encoders included (their inputs need no gradient, so a plain module backward hook never spans them)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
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


def test_compare_takes_medians_and_pairs_repetitions():
    current = [{"samples_per_s": rate, "cpu_s_per_step": cpu} for rate, cpu in ((10.0, 1.0), (30.0, 3.0), (12.0, 2.0))]
    baseline = [{"samples_per_s": rate, "cpu_s_per_step": cpu} for rate, cpu in ((5.0, 4.0), (5.0, 5.0), (8.0, 9.0))]
    summary = _script().compare(current, baseline)
    assert summary["current_median"] == 12.0 and summary["baseline_median"] == 5.0
    assert summary["ratio"] == 2.4  # ratio of the medians, not the median of the pair ratios (2.0)
    assert summary["pair_ratios"] == [2.0, 6.0, 1.5]
    assert summary["cpu_ratio"] == 2.5  # baseline's median CPU-s per step (5) over the current one's (2)


def test_compare_refuses_unpaired_repetitions():
    with pytest.raises(ValueError, match="as many"):
        _script().compare([{"samples_per_s": 1.0, "cpu_s_per_step": 1.0}], [])


def test_baseline_gets_only_the_options_both_trees_know():
    script = _script()
    args = script.arguments().parse_args(["--baseline-rev", "HEAD~1", "--steps", "2", "--threads", "1",
                                          "--precision", "bf16-mixed", "--cartesian"])
    shared = script.shared_arguments(args)
    assert "--steps=2" in shared and "--threads=1" in shared and "--cartesian" in shared
    assert not any(flag.startswith(("--precision", "--baseline-rev", "--repeats")) for flag in shared)
    # every shared flag is one the script itself parses back to the same value
    again = script.arguments().parse_args(shared)
    assert all(getattr(again, name) == getattr(args, name) for name in script.SHARED_OPTIONS)


def test_exported_revision_holds_that_commit_and_is_removed():
    script = _script()
    with script.exported_revision("HEAD") as root:
        assert (root / "scripts" / "bench_training.py").is_file()
        assert (root / "polaris_planner" / "model" / "mamba.py").is_file()
    assert not root.exists()
    with pytest.raises(ValueError, match="not a commit"):
        with script.exported_revision("no-such-revision-xyz"):
            pass


def test_side_by_side_refuses_the_single_tree_options(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench_training.py", "--baseline-rev", "HEAD", "--breakdown"])
    with pytest.raises(SystemExit):
        _script().main()
