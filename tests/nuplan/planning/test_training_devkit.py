"""`+training=train_polaris` end to end through the devkit: cache, train from the cache (with and without
the dataset, with a damaged file), DDP on 2 CPU processes, and the planner on the trained checkpoint."""

from __future__ import annotations

import gzip
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import List

import numpy as np
import pytest
import torch

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from hydra import compose, initialize_config_dir  # noqa: E402

from polaris_planner.nuplan.planning.script.run_training import CONFIG_NAME, CONFIG_PATH, run  # noqa: E402
from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import PolarisPlanner  # noqa: E402
from polaris_planner.nuplan.planning.training.caching import CacheSummary  # noqa: E402
from polaris_planner.nuplan.planning.training.data_augmentation.copycat_augmentor import (  # noqa: E402
    PolarisCopycatAugmentor,
)
from polaris_planner.nuplan.planning.training.data_loader.log_fraction_splitter import LogFractionSplitter  # noqa: E402
from tests.nuplan.planning.handmade import Drive, initialization, road_map  # noqa: E402

CONFIG_DIR = Path(__file__).resolve().parents[3] / "config"
SEARCH_PATH = (f"hydra.searchpath=[file://{CONFIG_DIR},pkg://nuplan.planning.script.config.common,"
               "pkg://nuplan.planning.script.experiments]")
TINY_MODEL = ("model.model={hidden_dim:16,num_heads:2,relative_ff_dim:16,decoder_ff_dim:16,head_hidden_dim:16,"
              "score_hidden_dim:8,agent_mlp_dim:8,lane_point_dim:8,lane_pool_dim:16,encoder_layers:1,mamba_layers:1,"
              "refinement_stages:1}")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("nuplan_training")
    saved = {k: os.environ.get(k) for k in ("NUPLAN_EXP_ROOT", "NUPLAN_DATA_ROOT", "NUPLAN_MAPS_ROOT")}
    os.environ.update(NUPLAN_EXP_ROOT=str(root / "exp"), NUPLAN_DATA_ROOT=str(root), NUPLAN_MAPS_ROOT=str(root))
    yield root
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _overrides(scenario_dir: Path, cache: Path, *extra: str) -> List[str]:
    return [SEARCH_PATH, "+training=train_polaris", "scenario_builder=polaris_synthetic",
            f"scenario_builder.path={scenario_dir}", "worker=sequential", f"cache.cache_path={cache}", TINY_MODEL,
            "lightning.trainer.params.max_epochs=1", "polaris_training.warmup_epochs=0",
            "lightning.trainer.params.enable_progress_bar=false",
            "data_loader.params.batch_size=2", "data_loader.params.num_workers=0", "splitter.val_fraction=0.25",
            *extra]


def _run(overrides: List[str]):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base=None):
        cfg = compose(CONFIG_NAME, overrides=overrides)
    return run(cfg)


@pytest.fixture(scope="module")
def cache(env, scenario_dir):
    path = env / "cache"
    started = time.perf_counter()
    summary = _run(_overrides(scenario_dir, path, "py_func=cache"))
    return path, summary, time.perf_counter() - started


def test_caching_stores_features_and_targets_and_reports_the_speed(cache):
    path, summary, wall_s = cache
    assert isinstance(summary, CacheSummary)
    assert summary.scenarios == 4 and summary.stored == 8 and summary.failed == 0
    assert 0.0 < summary.seconds <= wall_s  # the timed span lies within the run
    assert summary.scenarios_per_second == pytest.approx(4 / summary.seconds)
    assert len(list(path.rglob("polaris.gz"))) == 4 and len(list(path.rglob("trajectory.gz"))) == 4


def test_training_with_the_dataset_and_copycat_augmentation_reuses_the_cache(cache, scenario_dir, monkeypatch):
    path, _, _ = cache
    stamps = {p: p.stat().st_mtime_ns for p in path.rglob("*.gz")}
    changed = []
    real_augment = PolarisCopycatAugmentor.augment

    def recording(self, features, targets, scenario=None):
        out_features, out_targets = real_augment(self, features, targets, scenario)
        before, after = features["polaris"].sample(), out_features["polaris"].sample()
        changed.append(not np.array_equal(np.asarray(targets["trajectory"].data), np.asarray(out_targets["trajectory"].data))
                       or not np.array_equal(before.agent_history_valid, after.agent_history_valid))
        return out_features, out_targets

    monkeypatch.setattr(PolarisCopycatAugmentor, "augment", recording)
    exported = _run(_overrides(scenario_dir, path, "py_func=train", "data_augmentation=[polaris_copycat]"))
    assert exported.is_file()
    assert {p: p.stat().st_mtime_ns for p in path.rglob("*.gz")} == stamps  # read, not recomputed
    assert len(changed) == 3  # every training sample (3 of the 4 scenarios; 1 is validation) went through it
    assert any(changed)  # and the seeded run perturbed or hid the ego's past of at least one


def test_training_from_a_partly_damaged_cache_reports_it_and_the_planner_runs_the_result(cache, scenario_dir,
                                                                                           tmp_path, caplog):
    path, _, _ = cache
    damaged = tmp_path / "damaged_cache"
    shutil.copytree(path, damaged)
    files = sorted(damaged.rglob("polaris.gz"))  # <cache>/<log>/<type>/<token>/polaris.gz
    split = LogFractionSplitter(val_fraction=0.25).assignment([f.parents[2].name for f in files])
    victim = next(f for f in files if split[f.parents[2].name] == "train")
    with gzip.open(victim, "wb") as handle:
        handle.write(b"not a pickle")
    with caplog.at_level(logging.WARNING):
        exported = _run(_overrides(scenario_dir, damaged, "py_func=train", "cache.use_cache_without_dataset=true"))
    assert "unreadable and skipped" in caplog.text and victim.parent.name in caplog.text
    assert exported.name == "polaris.pt" and exported.is_file()
    assert (exported.parent / "checkpoints" / "last.ckpt").is_file()
    planner = PolarisPlanner(checkpoint_path=str(exported))
    planner.initialize(initialization(road_map()))
    trajectory = planner.compute_trajectory(Drive().planner_input(21))
    assert len(trajectory.get_sampled_trajectory()) == 81 and planner.fallback_count == 0


def test_trainable_parts_reach_the_lightning_module(cache, scenario_dir):
    path, _, _ = cache
    exported = _run(_overrides(scenario_dir, path, "py_func=train", "cache.use_cache_without_dataset=true",
                               "polaris_training.trainable=[decoder,refinements]"))
    recorded = torch.load(exported.parent / "checkpoints" / "last.ckpt", weights_only=True)["optim_config"]
    assert recorded["fields"]["trainable"] == ["decoder", "refinements"]
    # The dead-head monitor runs in the devkit trainer too: its live fractions are in the CSV log.
    header = next(exported.parent.glob("csv/*/metrics.csv")).read_text().splitlines()[0].split(",")
    assert "val/live_units/refine1/theta" in header and "val/live_units/agents/future" in header


def test_bf16_mixed_precision_trains_and_validates(cache, scenario_dir):
    # Validation runs the float32 CPU kernels inside Lightning's bf16 autocast (they refused bfloat16 before).
    path, _, _ = cache
    exported = _run(_overrides(scenario_dir, path, "py_func=train", "cache.use_cache_without_dataset=true",
                               "lightning.trainer.params.precision=bf16-mixed"))
    weights = torch.load(exported.parent / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert all(tensor.dtype == torch.float32 for tensor in weights.values() if tensor.is_floating_point())
    header = next(exported.parent.glob("csv/*/metrics.csv")).read_text().splitlines()[0].split(",")
    assert "val/minFDE1" in header


def test_unsupported_py_func_is_named(cache, scenario_dir):
    path, _, _ = cache
    with pytest.raises(ValueError, match="py_func=test is not supported"):
        _run(_overrides(scenario_dir, path, "py_func=test"))


def test_ddp_on_two_cpu_processes(cache, scenario_dir, env):
    path, _, _ = cache
    group = env / "ddp_exp"
    # Through the console script when installed: DDP re-runs sys.argv[0], which must be a real path.
    script = shutil.which("nuplan_run_training", path=str(Path(sys.executable).parent))
    entry = [script] if script else [sys.executable, "-m", "polaris_planner.nuplan.planning.script.run_training"]
    command = [*entry,
               *_overrides(scenario_dir, path, "py_func=train", "cache.use_cache_without_dataset=true",
                           "lightning.trainer.params.strategy=ddp", "lightning.trainer.params.devices=2",
                           "lightning.trainer.params.accelerator=cpu", "data_loader.params.batch_size=1",
                           f"group={group}")]
    repo = Path(__file__).resolve().parents[3]
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(command, cwd=repo, env=environment, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    runs = [p for p in group.rglob("polaris.pt")]
    assert len(runs) == 1
    assert (runs[0].parent / "train_ddp_process_1.log").is_file()  # the second process wrote into the same run
    assert len([p for p in runs[0].parent.parent.iterdir() if p.is_dir()]) == 1
