"""Checkpoint converter: every key of ours produced exactly once with its shape, exact re-parameterisations."""

from __future__ import annotations

import pytest
import torch

from polaris_planner.av2.convert import (
    ConversionError,
    PublishedPointNet,
    build_published_model,
    convert_checkpoint,
    convert_state_dict,
    key_mapping,
    published_model_config,
)
from polaris_planner.model.polaris import Polaris

from tests.av2.published_spec import parameter_count, published_spec, random_published_state_dict


def test_spec_matches_the_reference_parameter_counts():
    # shared/reference/polaris_official.md: 4,489,763 as released (bidirectional), 4,435,235 unidirectional
    assert parameter_count(bidirectional=True) == 4_489_763
    assert parameter_count(bidirectional=False) == 4_435_235


@pytest.mark.parametrize("bidirectional", [True, False])
def test_every_key_mapped_once_with_matching_shape(bidirectional: bool):
    theirs = random_published_state_dict(bidirectional)
    config = published_model_config(theirs)
    assert config.bidirectional is bidirectional
    model = build_published_model(config)
    target = model.state_dict()
    mapping = key_mapping(list(theirs))
    assert set(mapping.source) == set(target)  # every key of ours ...
    assert len(set(mapping.source.values())) == len(mapping.source)  # ... from a distinct key of theirs
    assert set(theirs) - set(mapping.source.values()) == {"wo_time_decoder.modal"}
    converted = convert_state_dict(theirs, target)
    for key, tensor in converted.items():
        assert tensor.shape == target[key].shape, key
    model.load_state_dict(converted, strict=True)


def test_transforms():
    theirs = random_published_state_dict()
    converted = convert_state_dict(theirs, build_published_model(published_model_config(theirs)).state_dict())
    # a copied tensor
    assert torch.equal(converted["agent_encoder.mamba.layers.1.mixer.A_b_log"], theirs["hist_embed_mamba.1.mixer.A_b_log"])
    # 1x1 convolutions become linear weights; the second layer's [pooled, point] halves swap to [point, pooled]
    assert torch.equal(converted["map_encoder.lane_embed.first.0.weight"], theirs["lane_embed.first_conv.0.weight"][..., 0])
    ours = converted["map_encoder.lane_change_embed.second.0.weight"]
    source = theirs["lane_embed_relative.second_conv.0.weight"][..., 0]
    assert torch.equal(ours[:, :256], source[:, 256:]) and torch.equal(ours[:, 256:], source[:, :256])
    # refinement edge direction: dr, sin dtheta, sin dpsi columns negated
    ours = converted["refinements.1.relative.edge_embed.0.weight"]
    source = theirs["wo_time_decoder.pos_embed_relative_refine_new.0.weight"]
    assert torch.equal(ours[:, [1, 3]], source[:, [1, 3]]) and torch.equal(ours[:, [0, 2, 4]], -source[:, [0, 2, 4]])
    # the encoder's edges already run our way: untouched
    assert torch.equal(converted["scene_encoder.relative.edge_embed.0.weight"], theirs["pos_embed_relative.0.weight"])
    # refinement memory: [edge, query, key] -> [edge, key, query]
    ours = converted["refinements.0.relative.layers.1.proj_memory.0.weight"]
    source = theirs["wo_time_decoder.blocks_relative_refine.fusion.1.proj_memory.0.weight"]
    assert torch.equal(ours[:, :128], source[:, :128])
    assert torch.equal(ours[:, 128:256], source[:, 256:]) and torch.equal(ours[:, 256:], source[:, 128:256])
    assert torch.equal(converted["scene_encoder.relative.layers.0.proj_memory.0.weight"],
                       theirs["blocks_relative.fusion.0.proj_memory.0.weight"])


def test_plain_network_is_refused():
    theirs = random_published_state_dict()
    plain = Polaris(published_model_config(theirs)).state_dict()  # LayerNorm PointNets: no BatchNorm buffers
    with pytest.raises(ConversionError, match="running_mean"):
        convert_state_dict(theirs, plain)


def test_unknown_and_misshapen_keys():
    theirs = random_published_state_dict()
    target = build_published_model(published_model_config(theirs)).state_dict()
    with pytest.raises(ConversionError, match="no counterpart"):
        convert_state_dict({**theirs, "interaction.0.mln.gamma.weight": torch.zeros(1)}, target)
    bad = dict(theirs)
    bad["lane_cat.0.weight"] = torch.zeros(128, 255)
    with pytest.raises(ConversionError, match="lane_cat.0.weight"):
        convert_state_dict(bad, target)


def test_published_pointnet_normalises_valid_points_only():
    torch.manual_seed(0)
    net = PublishedPointNet(4, 8, 16, 8).eval()
    net.first[1].running_mean.normal_()
    points = torch.randn(3, 5, 4)
    valid = torch.ones(3, 5, dtype=torch.bool)
    valid[1, 3:] = False
    changed = points.clone()
    changed[1, 3:] = 1e3  # values at invalid points must not matter
    assert torch.allclose(net(points, valid), net(changed, valid))


def test_convert_checkpoint_file(tmp_path):
    from polaris_planner.av2.features import Av2FeatureConfig
    from polaris_planner.checkpoints import load_checkpoint

    theirs = random_published_state_dict()
    source = tmp_path / "epoch=59.ckpt"
    torch.save({"state_dict": {f"net.{k}": v for k, v in theirs.items()}, "epoch": 59}, source)
    target = convert_checkpoint(source, tmp_path / "converted.pt")
    loaded = load_checkpoint(target)
    assert loaded.model_config.bidirectional
    assert loaded.feature_config == Av2FeatureConfig.published()
    assert loaded.metadata["published_lane_encoder"] is True
    assert len(loaded.state_dict) == len(published_spec()) - 1  # all but the `modal` buffer
    assert torch.equal(loaded.state_dict["decoder.head.score.2.weight"], theirs["wo_time_decoder.predictor.score.2.weight"])
