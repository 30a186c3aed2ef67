"""`polaris-planner dagger` end to end with a tiny network: labelled samples, manifests, the fp16
export and its lineage, the curve, and a run killed after its rollouts that resumes to the same result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from polaris_planner.checkpoints import load_checkpoint
from polaris_planner.closed_loop import loop, tasks
from polaris_planner.closed_loop.loop import DaggerConfig, run
from polaris_planner.closed_loop.tasks import RolloutTask, file_sha256, run_rollouts
from polaris_planner.closed_loop.rollout import RolloutConfig, drive
from polaris_planner.closed_loop.samples import write_labelled_samples
from polaris_planner.features.cache import CachedSampleDataset, SamplingConfig, build_cache
from polaris_planner.features.config import FeatureConfig
from polaris_planner.scene import load_scenario
from polaris_planner.time_sampling import HISTORY_STEPS
from polaris_planner.worlds.expert import WorldExpert
from tests.worlds.conftest import generated

from tests.closed_loop.conftest import TRAIN_WORLDS, VAL_WORLDS


def _config(tmp: Path, world_folders, weights: Path, **overrides) -> DaggerConfig:
    train_dir, val_dir = world_folders
    settings = dict(data_dir=train_dir, val_dir=val_dir, out_dir=tmp / "run", init_checkpoint=weights,
                    export_path=tmp / "export" / "polaris.pt", iterations=1, beta=0.5, max_rollout_steps=30,
                    epochs=1, batch_size=4, max_steps=2, progress=False, command="test")
    settings.update(overrides)
    return DaggerConfig(**settings)


def test_visited_states_become_trainable_samples_labelled_by_the_expert(tmp_path, tiny_network):
    scenario = generated("following_lane_with_lead", 0)
    model, checkpoint = tiny_network
    expert = WorldExpert(scenario)
    rollout = drive(scenario, model, checkpoint.feature_config, RolloutConfig(max_steps=30), np.random.default_rng(0))
    files = write_labelled_samples(scenario, rollout, expert, 10, "test", tmp_path / "samples")
    assert len(files) == rollout.steps // 10
    first = load_scenario(files[0], require_simulation_length=False)
    row = scenario.start_index + 10
    np.testing.assert_array_equal(first.ego.pose[HISTORY_STEPS], rollout.pose[10])  # the state the network reached
    np.testing.assert_array_equal(first.ego.pose[HISTORY_STEPS - 10], scenario.ego.pose[row - 10])  # the log before the start
    plan = expert.plan(row, rollout.pose[10], rollout.speed[10], rollout.accel[10])
    np.testing.assert_array_equal(first.ego.pose[HISTORY_STEPS + 1:], plan.pose[1:])
    summary = build_cache(files, tmp_path / "cache", FeatureConfig(), SamplingConfig(), progress=False)
    assert summary.num_samples == len(files) and not summary.failures
    sample = CachedSampleDataset(tmp_path / "cache", FeatureConfig())[0]
    assert sample.target_valid[0].all()  # the expert's 8 s label is the ego's target


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, world_folders, tiny_weights):
    config = _config(tmp_path_factory.mktemp("dagger"), world_folders, tiny_weights, iterations=2)
    return config, run(config)


def test_every_iteration_trains_on_all_labelled_samples_so_far_and_its_logged_share(finished_run):
    config, _ = finished_run
    first, second = (json.loads((config.out_dir / f"iter_00{i}" / "manifest.json").read_text()) for i in (1, 2))
    labelled = len(first["rollout"]["sample_files"]) + len(second["rollout"]["sample_files"])
    assert second["mix"]["labelled_samples"] == labelled
    logged = sum(len(SamplingConfig().steps(load_scenario(p).num_steps, FeatureConfig())) for p in second["mix"]["logged_files"])
    assert second["train"]["train_samples"] + second["train"]["val_samples"] == labelled + logged
    assert logged >= labelled  # logged_share 0.5: at least as many logged samples as labelled ones
    assert second["beta"] == pytest.approx(0.25) and second["weights_in"] == first["weights_out"]


def test_one_iteration_writes_manifests_samples_export_and_curve(finished_run, tiny_weights):
    config, result = finished_run
    manifest = json.loads((config.out_dir / "iter_001" / "manifest.json").read_text())
    samples = manifest["rollout"]["sample_files"]
    assert samples and all(Path(p).is_file() for p in samples)
    assert manifest["rollout"]["summary"]["scenarios"] == len(TRAIN_WORLDS)
    assert 0.0 < manifest["rollout"]["summary"]["expert_step_share"] < 1.0
    assert manifest["train"]["train_samples"] + manifest["train"]["val_samples"] >= len(samples)
    assert manifest["mix"]["logged_files"]  # logged scenarios are mixed in
    assert [point["iteration"] for point in result["curve"]] == [0, 1, 2]
    assert all(np.isfinite(point["minFDE1"]) and 0.0 <= point["closed_loop_score"] <= 1.0 for point in result["curve"])
    assert (config.out_dir / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert manifest["weights_in"] == str(tiny_weights)
    assert manifest["weights_out_sha256"] == file_sha256(Path(manifest["weights_out"]))


def test_the_export_is_float16_and_records_its_lineage(finished_run, tiny_weights):
    config, _ = finished_run
    exported = load_checkpoint(config.export_path)
    payload = torch.load(config.export_path, weights_only=True)
    assert payload["weights_dtype"] == "float16"
    lineage = exported.metadata["lineage"]
    assert lineage["init_sha256"] == file_sha256(tiny_weights) and lineage["init_checkpoint"] == str(tiny_weights)
    assert lineage["iterations"] == 2 and lineage["command"] == "test"
    assert lineage["data"]["scenario_seeds"] == [generated(*world).metadata.seed for world in sorted(TRAIN_WORLDS)]
    assert lineage["validation"]["scenario_seeds"] == [generated(*world).metadata.seed for world in VAL_WORLDS]
    assert lineage["settings"]["beta"] == 0.5 and len(lineage["curve"]) == 3
    trained = load_checkpoint(config.out_dir / "iter_002" / "train" / "polaris.pt")
    for name, tensor in trained.state_dict.items():  # the export is the iteration's weights, in half precision
        torch.testing.assert_close(exported.state_dict[name], tensor.half().float(), rtol=0, atol=0)


def test_a_run_killed_after_its_rollouts_resumes_to_the_same_result(tmp_path, world_folders, tiny_weights, finished_run,
                                                                     monkeypatch):
    reference, _ = finished_run
    config = _config(tmp_path, world_folders, tiny_weights)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(loop, "train_iteration", killed)
        with pytest.raises(KeyboardInterrupt):
            run(config)
    assert (config.out_dir / "iter_001" / "rollout.json").is_file()
    assert not (config.out_dir / "iter_001" / "manifest.json").exists() and not config.export_path.exists()

    calls = []

    def counted(task):
        calls.append(task)
        return original(task)

    original = tasks.run_rollout
    with monkeypatch.context() as patch:
        patch.setattr(tasks, "run_rollout", counted)
        resumed = run(config)
    # neither the finished rollouts nor the init weights' validation ran again: only the new weights' validation
    assert calls and all(task.samples_dir is None and task.weights != tiny_weights for task in calls)
    assert resumed["curve"] == json.loads((reference.out_dir / "curve.json").read_text())[:2]
    mine = load_checkpoint(config.out_dir / "iter_001" / "train" / "polaris.pt")
    theirs = load_checkpoint(reference.out_dir / "iter_001" / "train" / "polaris.pt")
    exported = load_checkpoint(config.export_path)
    for name, tensor in theirs.state_dict.items():
        torch.testing.assert_close(mine.state_dict[name], tensor, rtol=0, atol=0)
        torch.testing.assert_close(exported.state_dict[name], tensor.half().float(), rtol=0, atol=0)


def test_resuming_with_other_settings_or_exporting_over_the_init_is_refused(tmp_path, world_folders, tiny_weights,
                                                                           finished_run):
    reference, _ = finished_run
    with pytest.raises(ValueError, match="beta"):
        run(_config(reference.out_dir.parent, world_folders, tiny_weights, beta=0.25))
    with pytest.raises(ValueError, match="init checkpoint"):
        _config(tmp_path, world_folders, tiny_weights, export_path=tiny_weights)


def test_worker_processes_give_the_records_of_this_process(tmp_path, tiny_weights, world_folders):
    scenario = sorted(world_folders[0].iterdir())[0]
    jobs = [RolloutTask(scenario=scenario, weights=tiny_weights, record=tmp_path / name / "record.json",
                         rollout=RolloutConfig(max_steps=4), seed=(1, 2)) for name in ("here", "there")]
    here = run_rollouts(jobs[:1], workers=0, progress=False, desc="here")[0]
    there = run_rollouts(jobs[1:], workers=1, progress=False, desc="there")[0]
    for record in (here, there):
        record.pop("drive_s"), record.pop("label_s")
    assert here == there and here["steps"] == 4


def test_the_command_reports_a_missing_folder_in_one_line(tmp_path, capsys):
    from polaris_planner.cli import main

    assert main(["dagger", "--data", str(tmp_path / "none"), "--val", str(tmp_path / "none"), "--out", str(tmp_path / "run")]) == 2
    assert "polaris-planner dagger: error: scenario folder not found" in capsys.readouterr().err
