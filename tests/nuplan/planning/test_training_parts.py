"""Pieces of training through the devkit: the model wrapper, the batch adapter, the splitter, the
tolerant dataset, the Trainer arguments."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

from nuplan.planning.training.preprocessing.features.trajectory import Trajectory  # noqa: E402

from polaris_planner.contract import ContractError, collate  # noqa: E402
from polaris_planner.nuplan.planning.training.data_loader.datamodule import (  # noqa: E402
    TolerantDataset,
    UnreadableDatasetError,
)
from polaris_planner.nuplan.planning.training.data_loader.log_fraction_splitter import LogFractionSplitter  # noqa: E402
from polaris_planner.nuplan.planning.training.modeling.lightning_adapter import (  # noqa: E402
    DevkitPolarisModule,
    with_ego_target,
)
from polaris_planner.nuplan.planning.training.modeling.polaris_model_wrapper import (  # noqa: E402
    PolarisModelWrapper,
    build_configs,
)
from polaris_planner.nuplan.planning.training.preprocessing.features.polaris_feature import PolarisFeature  # noqa: E402
from polaris_planner.nuplan.planning.training.trainer import TrainingConfigError, trainer_arguments  # noqa: E402
from polaris_planner.training.optim import OptimConfig  # noqa: E402
from tests.synthetic import straight_sample  # noqa: E402

TINY = dict(hidden_dim=16, num_heads=2, relative_ff_dim=16, decoder_ff_dim=16, head_hidden_dim=16, score_hidden_dim=8,
            agent_mlp_dim=8, lane_point_dim=8, lane_pool_dim=16, encoder_layers=1, mamba_layers=1, refinement_stages=1)


def _devkit_batch(samples, ego_future):
    features = {"polaris": PolarisFeature.collate([PolarisFeature.from_sample(s) for s in samples])}
    return features, {"trajectory": Trajectory(data=torch.as_tensor(ego_future, dtype=torch.float32))}, []


def test_configs_agree_on_lengths_and_refuse_conflicts():
    model, features = build_configs({"hidden_dim": 32}, {"history_steps": 10, "future_steps": 40})
    assert (model.history_steps, model.future_steps, model.hidden_dim) == (11, 40, 32)
    with pytest.raises(ValueError, match="do not match"):
        build_configs({"future_steps": 60}, {})


def test_wrapper_forward_gives_a_devkit_trajectory():
    wrapper = PolarisModelWrapper(model=TINY)
    assert wrapper.future_trajectory_sampling.num_poses == 80
    assert wrapper.future_trajectory_sampling.time_horizon == pytest.approx(8.0)
    [builder], [target] = wrapper.get_list_of_required_feature(), wrapper.get_list_of_computed_target()
    assert builder.features == wrapper.feature_config and target.num_poses == 80
    batch, _, _ = _devkit_batch([straight_sample(5.0), straight_sample(3.0)], np.zeros((2, 80, 3)))
    out = wrapper.eval()(batch)["trajectory"]
    assert isinstance(out, Trajectory) and tuple(out.data.shape) == (2, 80, 3)
    assert torch.isfinite(out.data).all()


def test_ego_target_comes_from_the_target_builder_with_nan_as_unobserved():
    samples = [straight_sample(5.0), straight_sample(2.0)]
    future = np.zeros((2, 80, 3))
    future[0, :, 0] = np.arange(1, 81) * 0.5
    future[1, 60:] = np.nan  # the log ended early
    features, targets, _ = _devkit_batch(samples, future)
    batch = with_ego_target(features["polaris"].batch(), targets["trajectory"].data)
    np.testing.assert_allclose(batch.target_xy[0, 0, :, 0].numpy(), future[0, :, 0], rtol=1e-6)
    assert batch.target_valid[0, 0].all() and batch.target_valid[1, 0].sum() == 60
    assert batch.agent_scored[:, 0].tolist() == [True, False]
    assert torch.isfinite(batch.target_xy).all()
    torch.testing.assert_close(batch.target_xy[:, 1], collate(samples).target_xy[:, 1])  # other agents untouched
    with pytest.raises(ContractError, match="ego target"):
        with_ego_target(features["polaris"].batch(), torch.zeros(2, 60, 3))


def test_devkit_module_trains_the_wrappers_network_on_devkit_batches():
    wrapper = PolarisModelWrapper(model=TINY)
    module = DevkitPolarisModule(wrapper, OptimConfig(warmup_steps=1, total_steps=10))
    assert module.model is wrapper.polaris
    future = np.zeros((2, 80, 3))
    future[..., 0] = np.arange(1, 81) * 0.5
    loss = module.training_step(_devkit_batch([straight_sample(5.0), straight_sample(2.0)], future), 0)
    assert torch.isfinite(loss) and loss.requires_grad
    with pytest.raises(TypeError, match="devkit batch"):
        module.polaris_batch(collate([straight_sample(5.0)]))
    partial = DevkitPolarisModule(wrapper, OptimConfig(warmup_steps=1, total_steps=10, trainable=("refinements",)))
    assert partial.model is wrapper.polaris
    assert {n for n, p in wrapper.polaris.named_parameters() if p.requires_grad} == {
        n for n, _ in wrapper.polaris.named_parameters() if n.startswith("refinements.")}


def test_log_fraction_splitter_keeps_logs_whole_and_validation_non_empty():
    scenarios = [SimpleNamespace(log_name=f"log{i // 3}", token=str(i)) for i in range(30)]
    splitter = LogFractionSplitter(val_fraction=0.2, test_fraction=0.1)
    train, val, test = (splitter.get_train_samples(scenarios, None), splitter.get_val_samples(scenarios, None),
                        splitter.get_test_samples(scenarios, None))
    assert len(train) + len(val) + len(test) == 30
    logs = [{s.log_name for s in part} for part in (train, val, test)]
    assert len(logs[1]) == 2 and len(logs[2]) == 1 and not (logs[0] & logs[1]) and not (logs[0] & logs[2])
    assert LogFractionSplitter(0.2, 0.1).assignment([f"log{i}" for i in range(10)]) == splitter.assignment(
        [f"log{i}" for i in range(10)])
    two = LogFractionSplitter(val_fraction=0.1).assignment(["a", "b"])
    assert sorted(two.values()) == ["train", "val"]
    with pytest.raises(ValueError):
        LogFractionSplitter(val_fraction=0.6, test_fraction=0.5)


class _Flaky:
    def __init__(self, bad):
        self.bad = bad
        self._scenarios = [SimpleNamespace(log_name="log", scenario_type="t", token=f"tok{i}") for i in range(4)]

    def __len__(self):
        return 4

    def __getitem__(self, index):
        if index in self.bad:
            raise RuntimeError(f"cache file {index} is truncated")
        return index


def test_tolerant_dataset_skips_unreadable_samples_and_says_which(caplog):
    dataset = TolerantDataset(_Flaky({1, 2}), "train")
    with caplog.at_level(logging.WARNING):
        assert [dataset[i] for i in range(4)] == [0, 3, 3, 3]
    assert dataset.unreadable == {1, 2}
    assert "token tok1" in caplog.text and "truncated" in caplog.text
    assert caplog.text.count("unreadable") == 2  # each reported once
    assert dataset._scenarios[0].token == "tok0"  # the devkit's sampler reads the wrapped dataset's scenarios
    with pytest.raises(UnreadableDatasetError, match="none of the 4"):
        TolerantDataset(_Flaky({0, 1, 2, 3}), "validation")[0]


def test_trainer_arguments_refuse_the_devkits_removed_ones():
    params = {"max_epochs": 2, "accelerator": "auto"}
    cfg = OmegaConf.create({"gpu": False, "lightning": {"trainer": {"params": params}}})
    assert trainer_arguments(cfg) == {"max_epochs": 2, "accelerator": "cpu"}
    stale = OmegaConf.create({"lightning": {"trainer": {"params": {"gpus": -1, "amp_level": "O2"}}}})
    with pytest.raises(TrainingConfigError, match="amp_level, gpus.*polaris_lightning"):
        trainer_arguments(stale)


def test_copycat_augmentor_moves_the_ego_future_with_the_perturbation():
    from polaris_planner.nuplan.planning.training.data_augmentation.copycat_augmentor import PolarisCopycatAugmentor

    sample = straight_sample(5.0)
    future = np.zeros((80, 3))
    future[:, 0] = np.arange(1, 81) * 0.5
    future[70:] = np.nan
    features = {"polaris": PolarisFeature.from_sample(sample)}
    targets = {"trajectory": Trajectory(data=future.astype(np.float32))}
    never = PolarisCopycatAugmentor(augment_prob=0.0, history_dropout_prob=0.0)
    _, same_targets = never.augment(features, targets)
    np.testing.assert_array_equal(same_targets["trajectory"].data, future.astype(np.float32))
    always = PolarisCopycatAugmentor(augment_prob=1.0, history_dropout_prob=1.0, max_position_offset=2.0)
    always.validate(features, targets)
    moved_features, moved_targets = always.augment(features, targets)
    moved = moved_targets["trajectory"].data
    assert np.isnan(moved[70:]).all() and np.isfinite(moved[:70]).all()  # unobserved stays unobserved
    assert not np.allclose(moved[:70], future[:70])
    out = moved_features["polaris"].sample()
    assert not out.agent_history_valid[0, :-1].any() and out.agent_history_valid[0, -1]  # history dropped
    # the lane (world) and the ego future moved by the same rigid transform: their offset is preserved
    lane_before = sample.map_points_xy[0, 0]
    lane_after = out.map_points_xy[0, 0]
    np.testing.assert_allclose(np.linalg.norm(moved[0, :2] - lane_after), np.linalg.norm(future[0, :2] - lane_before),
                               atol=1e-4)
    # the devkit's probability scaling sets the attribute the parameter names: at 0 nothing moves any more
    scaled = always.augmentation_probability
    setattr(always, scaled.param_name, 0.0)
    np.testing.assert_array_equal(always.augment(features, targets)[1]["trajectory"].data, future.astype(np.float32))
    # rigid: the ego's past keeps its ego-frame shape; drift: its oldest step stays where the expert was
    moves = dict(augment_prob=1.0, history_dropout_prob=0.0, max_position_offset=2.0)
    torch.manual_seed(0)  # the augmentors' generators are seeded from torch's seed: a fixed offset
    rigid = PolarisCopycatAugmentor(**moves).augment(features, targets)[0]["polaris"].sample()
    drift = PolarisCopycatAugmentor(perturb_history="drift", **moves).augment(features, targets)[0]["polaris"].sample()
    np.testing.assert_allclose(rigid.agent_history_xy[0], sample.agent_history_xy[0])
    np.testing.assert_allclose(drift.agent_history_xy[0, -1], sample.agent_history_xy[0, -1], atol=1e-5)
    oldest_moved = drift.agent_history_xy[0, 0] - sample.agent_history_xy[0, 0]
    assert np.linalg.norm(oldest_moved) > 0.05  # re-expressed in the offset frame, not carried along
    with pytest.raises(ValueError, match="perturb_history"):
        PolarisCopycatAugmentor(perturb_history="bent")
