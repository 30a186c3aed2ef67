"""`polaris-planner train` end to end on tiny scenario files, resume, and option parsing."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging

import pytest
import torch

from polaris_planner.checkpoints import load_checkpoint
from polaris_planner.features.config import FeatureConfig
from polaris_planner.model.config import PolarisConfig
from polaris_planner.training.cli import add_train_parser, apply_overrides, model_config_from_args
from polaris_planner.training.optim import OptimConfig
from polaris_planner.training.train import TrainRunConfig
from tests.synthetic import tiny_model_config, write_scenarios

TINY_OPTIONS = [
    f"{key}={value}" for key, value in tiny_model_config().to_dict().items()
    if value != PolarisConfig.nuplan().to_dict()[key]
]


def _parse(argv):
    parser = argparse.ArgumentParser()
    add_train_parser(parser.add_subparsers())
    return parser.parse_args(argv)


def _train(argv, capsys) -> dict:
    args = _parse(argv)
    assert args.func(args) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _two_epoch_run(tmp_path, warmup_epochs: int) -> list:
    """Arguments of a tiny two-epoch run on three scenarios: 32 training samples, 2 steps per epoch."""
    write_scenarios(tmp_path / "data", 3)
    argv = ["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--batch-size", "16",
            "--val-fraction", "0.34", "--no-progress", "--json", "--warmup-epochs", str(warmup_epochs), "--epochs", "2"]
    for option in TINY_OPTIONS:
        argv += ["--model-option", option]
    return argv


def test_train_caches_once_logs_checkpoints_exports_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    common = _two_epoch_run(tmp_path, warmup_epochs=1)
    first = _train(common + ["--max-steps", "2"], capsys)
    assert first["train_samples"] == 32 and first["val_samples"] == 16  # 16 one-second samples per scenario
    assert first["samples_seen"] == 32  # 2 steps of batch 16
    # the rate is the samples over the timed training steps, which lie within the run's wall time
    assert 0.0 < first["train_seconds"] <= first["wall_seconds"]
    assert first["samples_per_s"] == pytest.approx(32 / first["train_seconds"], rel=0.001 + 0.005 / first["train_seconds"])
    exported = load_checkpoint(first["exported"])
    assert exported.model_config == tiny_model_config()
    assert exported.metadata["trained_on"].startswith("procedural worlds")
    assert "val/minFDE1" in first["metrics"]
    metrics_csv = next((out / "csv").rglob("metrics.csv")).read_text().splitlines()[0]
    assert "train/loss_step" in metrics_csv and "val/minFDE1" in metrics_csv
    assert list((out / "tensorboard").rglob("events.out.tfevents.*"))
    cache_files = sorted(p.stat().st_mtime_ns for p in (out / "feature_cache" / "samples").rglob("*.npz"))

    resumed = _train(common + ["--resume", "last"], capsys)
    last = torch.load(resumed["last_checkpoint"], weights_only=True)
    assert last["global_step"] == 4  # 2 steps per epoch, two epochs in all
    assert resumed["samples_seen"] == 32  # the resumed session only ran the second epoch
    assert sorted(p.stat().st_mtime_ns for p in (out / "feature_cache" / "samples").rglob("*.npz")) == cache_files


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_a_run_stopped_inside_an_epoch_resumes_with_the_remaining_steps(tmp_path, capsys, precision):
    common = _two_epoch_run(tmp_path, warmup_epochs=0) + ["--precision", precision]
    first = _train(common + ["--max-steps", "3"], capsys)  # 2 steps per epoch: stops inside the second
    assert torch.load(first["last_checkpoint"], weights_only=True)["global_step"] == 3
    resumed = _train(common + ["--resume", "last"], capsys)
    last = torch.load(resumed["last_checkpoint"], weights_only=True)
    assert last["global_step"] == 4  # the schedule's four steps in all, not one more epoch nor none
    assert resumed["samples_seen"] == 16
    optimiser = last["optimizer_states"][0]["param_groups"][0]
    assert optimiser["lr"] == pytest.approx(optimiser["initial_lr"] * OptimConfig().min_lr_ratio)


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    args = _parse(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run")])
    assert args.func(args) == 2
    assert "train: error: scenario folder not found" in capsys.readouterr().err
    write_scenarios(tmp_path / "data", 1)
    args = _parse(["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--resume", "last"])
    assert args.func(args) == 2
    assert "resume from not found" in capsys.readouterr().err


def test_resume_needs_an_existing_checkpoint(tmp_path):
    from polaris_planner.training.train import resolve_resume

    with pytest.raises(FileNotFoundError, match="resume from not found: .*last.ckpt"):
        resolve_resume("last", tmp_path)


def test_options_map_onto_the_configs():
    args = _parse(["train", "--data", "d", "--cartesian", "--model-option", "refinement_stages=0",
                   "--model-option", "attention=vanilla", "--model-option", "bidirectional=true"])
    config = model_config_from_args(args)
    assert config.coordinates == "cartesian" and config.relation_coordinates == "polar"
    assert config.refinement_stages == 0 and config.attention == "vanilla" and config.bidirectional is True
    assert config.hidden_dim == 128 and config.history_steps == 21  # paper-sized nuPlan preset otherwise
    assert apply_overrides(FeatureConfig(), ["max_agents=8", "map_radius=50.5"]) == FeatureConfig(max_agents=8, map_radius=50.5)
    with pytest.raises(ValueError, match="known: .*hidden_dim"):
        apply_overrides(PolarisConfig.nuplan(), ["hidden=3"])
    with pytest.raises(ValueError, match="hidden_dim: expected int"):
        apply_overrides(PolarisConfig.nuplan(), ["hidden_dim=wide"])
    with pytest.raises(ValueError, match="coordinates must be one of"):
        apply_overrides(PolarisConfig.nuplan(), ["coordinates=spherical"])


def _first_run(tmp_path, capsys, batch_size: int, max_steps: int):
    """A tiny run on two scenarios; returns the shared arguments (without --out) and its JSON summary."""
    data = tmp_path / "data"
    write_scenarios(data, 2)
    common = ["train", "--data", str(data), "--batch-size", str(batch_size), "--val-fraction", "0.5", "--no-progress",
              "--json", "--warmup-epochs", "0", "--epochs", "1", "--max-steps", str(max_steps),
              "--cache", str(tmp_path / "cache")]
    options = [arg for option in TINY_OPTIONS for arg in ("--model-option", option)]
    return common, _train(common + ["--out", str(tmp_path / "first")] + options, capsys)


def test_init_weights_starts_a_new_run_from_a_checkpoint(tmp_path, capsys, caplog):
    common, first = _first_run(tmp_path, capsys, batch_size=16, max_steps=1)
    # lr 1e-30: AdamW's one step moves no weight measurably, so the new run exports the initial weights;
    # no model options given: the network config must still come from the checkpoint.
    with caplog.at_level(logging.WARNING, logger="polaris_planner.training.train"):
        second = _train(common + ["--out", str(tmp_path / "second"), "--lr", "1e-30", "--init-weights", first["exported"]],
                        capsys)
    assert "the given network config is ignored (the checkpoint's differs in hidden_dim" in caplog.text
    initial, continued = load_checkpoint(first["exported"]), load_checkpoint(second["exported"])
    assert continued.model_config == tiny_model_config()
    assert continued.metadata["initialised_from"] == first["exported"]
    assert continued.state_dict.keys() == initial.state_dict.keys()
    assert all(torch.allclose(continued.state_dict[k], initial.state_dict[k], rtol=0, atol=1e-20) for k in initial.state_dict)
    assert torch.load(second["last_checkpoint"], weights_only=True)["global_step"] == 1  # a fresh schedule
    # Training-only fields may be set anew (here: no dropout); the architecture still comes from the checkpoint.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="polaris_planner.training.train"):
        third = _train(common + ["--out", str(tmp_path / "third"), "--init-weights", first["exported"],
                                 "--model-option", "dropout=0", "--model-option", "drop_path=0"], capsys)
    ignored = [record.getMessage() for record in caplog.records if "is ignored" in record.getMessage()]
    assert ignored and "hidden_dim" in ignored[0] and "dropout" not in ignored[0]
    recorded = load_checkpoint(third["exported"]).model_config
    assert recorded == dataclasses.replace(tiny_model_config(), dropout=0.0, drop_path=0.0)


def test_init_weights_may_grow_the_route_light_query_which_starts_at_zero(tmp_path, capsys, caplog):
    data = tmp_path / "data"
    write_scenarios(data, 2)
    common = ["train", "--data", str(data), "--batch-size", "16", "--val-fraction", "0.5", "--no-progress", "--json",
              "--warmup-epochs", "0", "--epochs", "1", "--max-steps", "1", "--cache", str(tmp_path / "cache")]
    options = [arg for option in TINY_OPTIONS + ["route_light_query=false"] for arg in ("--model-option", option)]
    first = _train(common + ["--out", str(tmp_path / "plain")] + options, capsys)
    with caplog.at_level(logging.INFO, logger="polaris_planner.training.train"):
        grown = _train(common + ["--out", str(tmp_path / "grown"), "--init-weights", first["exported"],
                                 "--model-option", "route_light_query=true", "--trainable", "route_light"], capsys)
    assert "new part(s) route_light start at zero output" in caplog.text
    plain, continued = load_checkpoint(first["exported"]), load_checkpoint(grown["exported"])
    assert continued.model_config == tiny_model_config(route_light_query=True)
    assert continued.metadata["grown"] == "route_light"
    added = sorted(set(continued.state_dict) - set(plain.state_dict))
    assert added and all(key.startswith("route_light.") for key in added)
    # only the new part trained: every other weight is the checkpoint's, and the new output layer left zero
    assert all(torch.equal(continued.state_dict[k], plain.state_dict[k]) for k in plain.state_dict)
    assert continued.state_dict["route_light.embed.2.weight"].abs().sum() > 0


def test_training_options_must_be_training_only_fields(tmp_path):
    with pytest.raises(ValueError, match="training_options may set only dropout"):
        TrainRunConfig(data_dir=tmp_path, out_dir=tmp_path, training_options={"hidden_dim": 64})


def test_resume_and_init_weights_exclude_each_other(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _parse(["train", "--data", "d", "--resume", "last", "--init-weights", "w.pt"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_trainable_fine_tunes_the_named_parts_of_a_checkpoint_only(tmp_path, capsys, caplog):
    common, first = _first_run(tmp_path, capsys, batch_size=4, max_steps=2)
    with caplog.at_level(logging.INFO, logger="polaris_planner.training.train"):
        tuned = _train(common + ["--out", str(tmp_path / "tuned"), "--init-weights", first["exported"],
                                 "--trainable", "decoder", "refinements"], capsys)
    assert "training only decoder, refinements" in caplog.text
    initial, continued = load_checkpoint(first["exported"]).state_dict, load_checkpoint(tuned["exported"]).state_dict
    moved = {key for key in initial if not torch.equal(initial[key], continued[key])}
    assert moved and all(key.startswith(("decoder.", "refinements.")) for key in moved)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="polaris_planner.training.train"):
        _train(common + ["--out", str(tmp_path / "tuned"), "--resume", "last", "--max-steps", "3",
                         "--trainable", "agent_head"], capsys)
    assert "trains decoder, refinements as its checkpoint records; the given trainable parts (agent_head)" in caplog.text
    with pytest.raises(SystemExit):
        _parse(["train", "--data", "d", "--trainable", "encoder"])
    assert "invalid choice: 'encoder'" in capsys.readouterr().err


def test_reseed_stage_starts_a_refinement_stage_as_a_copy_of_the_one_before(tmp_path, capsys, caplog):
    data = tmp_path / "data"
    write_scenarios(data, 2)
    options = [arg for option in TINY_OPTIONS + ["refinement_stages=2"] for arg in ("--model-option", option)]
    common = ["train", "--data", str(data), "--batch-size", "4", "--val-fraction", "0.5", "--no-progress", "--json",
              "--warmup-epochs", "0", "--epochs", "1", "--max-steps", "1", "--cache", str(tmp_path / "cache")]
    first = _train(common + ["--out", str(tmp_path / "first")] + options, capsys)
    assert isinstance(first["dead_heads"], list)
    assert "val/live_units/refine2/theta" in first["metrics"]
    # Only the agent head trains, so the exported refinement stages show the copy exactly.
    with caplog.at_level(logging.INFO, logger="polaris_planner.training.train"):
        reseeded = _train(common + ["--out", str(tmp_path / "reseeded"), "--init-weights", first["exported"],
                                    "--reseed-stage", "2", "--trainable", "agent_head",
                                    "--perturb-prob", "1.0", "--perturb-history", "drift"], capsys)
    assert "refinement stage 2 starts as a copy of stage 1" in caplog.text
    initial, result = load_checkpoint(first["exported"]), load_checkpoint(reseeded["exported"])
    assert result.metadata["reseeded"] == "refine2 from refine1"
    assert result.metadata["augmentation"]["perturb_history"] == "drift"
    stage2 = {k: v for k, v in result.state_dict.items() if k.startswith("refinements.1.")}
    assert stage2 and all(torch.equal(v, initial.state_dict[k.replace("refinements.1.", "refinements.0.")])
                          for k, v in stage2.items())
    assert not all(torch.equal(v, initial.state_dict[k]) for k, v in stage2.items())
    with pytest.raises(ValueError, match="reseed_stage must be in 2..2"):
        args = _parse(common + ["--out", str(tmp_path / "bad"), "--init-weights", first["exported"], "--reseed-stage", "3"])
        args.func(args)
    with pytest.raises(ValueError, match="needs init_weights"):
        TrainRunConfig(data_dir=tmp_path, out_dir=tmp_path, reseed_stage=2)


def test_precision_is_one_the_trainers_are_tested_with(tmp_path):
    with pytest.raises(ValueError, match="precision must be one of 32-true, bf16-mixed"):
        TrainRunConfig(data_dir=tmp_path, out_dir=tmp_path, precision="16-mixed")
    assert _parse(["train", "--data", "d", "--precision", "bf16-mixed"]).precision == "bf16-mixed"
