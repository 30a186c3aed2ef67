"""`polaris-planner av2 train` runs the shared Lightning module on AV2 caches (a two-step smoke run)."""

from __future__ import annotations

import json
from pathlib import Path

from polaris_planner.av2.cache import preprocess
from polaris_planner.av2.cli import main
from polaris_planner.av2.features import Av2FeatureConfig
from polaris_planner.checkpoints import load_checkpoint

from tests.av2.conftest import tiny_model_config
from tests.synthetic import write_av2_scenario

TINY_OPTIONS = [f"{k}={v}" for k, v in {
    "hidden_dim": 16, "num_heads": 2, "relative_ff_dim": 32, "decoder_ff_dim": 32, "head_hidden_dim": 32,
    "score_hidden_dim": 16, "agent_mlp_dim": 16, "lane_point_dim": 16, "lane_pool_dim": 32, "mamba_layers": 1,
    "encoder_layers": 1, "refinement_stages": 1, "refinement_layers": 1, "refinement_self_blocks": 1,
    "decoder_cross_blocks": 1, "decoder_self_blocks": 1,
}.items()]


def test_train_smoke(tmp_path: Path, capsys):
    for name, rotation in (("train-a", 0.1), ("train-b", 2.0), ("train-c", -1.0)):
        write_av2_scenario(tmp_path / "raw_train", rotation=rotation, scenario_id=name)
    write_av2_scenario(tmp_path / "raw_val", rotation=0.5, scenario_id="val-a")
    assert preprocess(tmp_path / "raw_train", tmp_path / "train", progress=False).samples == 3
    assert preprocess(tmp_path / "raw_val", tmp_path / "val", progress=False).samples == 1
    argv = ["av2", "train", "--train-cache", str(tmp_path / "train"), "--val-cache", str(tmp_path / "val"),
            "--out", str(tmp_path / "run"), "--batch-size", "2", "--epochs", "2", "--warmup-epochs", "1",
            "--max-steps", "2", "--num-workers", "0", "--accelerator", "cpu", "--json", "--quiet"]
    for option in TINY_OPTIONS:
        argv += ["--model-option", option]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "val/minFDE6" in result["metrics"]
    assert 0.0 < result["metrics"]["val/live_units/refine1/theta"] <= 1.0  # the dead-head monitor ran
    checkpoint = load_checkpoint(result["exported"])
    assert checkpoint.feature_config == Av2FeatureConfig()
    assert checkpoint.model_config == tiny_model_config()
    assert checkpoint.metadata["trained_on"].startswith("Argoverse 2")
