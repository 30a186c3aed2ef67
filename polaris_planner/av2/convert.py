"""Checkpoints of the original authors (LogosRoboticsGroup/Polaris, AV2) -> our network's state dict.

Their `ModelForecast` and our `Polaris` compute the same function with different parameter names,
except for five differences that the conversion handles:
- names: a prefix table below (`hist_embed_mamba.{i}` -> `agent_encoder.mamba.layers.{i}`, ...);
- lane PointNets: 1x1 `Conv1d` weights (out, in, 1) become `Linear` weights (out, in), and the
  second layer's input halves are swapped (theirs concatenates [pooled, point], ours [point, pooled]);
- refinement edges: theirs run from the mode endpoint to the token (query - key), ours from the token
  to the endpoint (key - query), which flips the sign of dr, sin(dtheta) and sin(dpsi): the matching
  input columns of the first edge-embedding layer are negated (exact);
- refinement memories: their input order is [edge, query, key], ours [edge, key, query]: the column
  blocks of the memory projection are swapped (exact);
- lane PointNets normalise with BatchNorm + ReLU where ours use LayerNorm + GELU. No weight mapping
  turns one into the other, so `published_compatible` swaps our two PointNets for the published
  form (`PublishedPointNet`, same parameter names as ours plus the BatchNorm buffers).
Their released code runs bidirectional Mamba blocks (extra `*_b` weights, see the reference notes);
`published_model_config` reads the direction from the checkpoint. Their `modal` buffer (0..5) is not
a parameter of ours and is dropped. The stream variant (Polaris + RealMotion) is not supported.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.model.blocks import masked_max
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.map_encoder import PointNet
from polaris_planner.model.polaris import Polaris

Transform = Callable[[Tensor], Tensor]
PUBLISHED_LIGHTNING_PREFIX = "net."
IGNORED_KEYS = ("wo_time_decoder.modal",)
PUBLISHED_METADATA_KEY = "published_lane_encoder"  # checkpoint metadata flag: build with published_compatible


class ConversionError(ValueError):
    """The state dict does not map onto the target network; the message lists the offending keys."""


def _prefix_rules(refinement_stages: int) -> List[Tuple[str, str]]:
    """(their prefix, our prefix), most specific first (prefixes end at a name boundary)."""
    rules = [
        ("hist_embed_mlp.", "agent_encoder.step_embed."),
        ("hist_embed_mamba.", "agent_encoder.mamba.layers."),
        ("norm_f.", "agent_encoder.mamba.norm_f."),
        ("actor_type_embed", "agent_encoder.type_embed"),
        ("lane_embed.first_conv.", "map_encoder.lane_embed.first."),
        ("lane_embed.second_conv.", "map_encoder.lane_embed.second."),
        ("lane_embed_relative.first_conv.", "map_encoder.lane_change_embed.first."),
        ("lane_embed_relative.second_conv.", "map_encoder.lane_change_embed.second."),
        ("lane_cat.", "map_encoder.fuse."),
        ("lane_type_embed", "map_encoder.type_embed"),
        ("pos_embed_relative.", "scene_encoder.relative.edge_embed."),
        ("pos_embed.", "scene_encoder.pos_embed."),
        ("blocks_relative.fusion.", "scene_encoder.relative.layers."),
        ("norm.", "scene_encoder.norm."),
        ("dense_predictor.", "agent_head.mlp."),
        ("wo_time_decoder.multi_modal_query_embedding.", "decoder.mode_embed."),
        ("wo_time_decoder.cross_block_mode.", "decoder.cross_blocks."),
        ("wo_time_decoder.self_block_mode.", "decoder.self_blocks."),
        ("wo_time_decoder.predictor.gaussian_r.", "decoder.head.coordinate_heads.0."),
        ("wo_time_decoder.predictor.gaussian_theta.", "decoder.head.coordinate_heads.1."),
        ("wo_time_decoder.predictor.score.", "decoder.head.score."),
    ]
    for stage in range(refinement_stages):
        suffix = "_new" * stage  # '', '_new' (the release has exactly two stages)
        ours = f"refinements.{stage}."
        rules += [
            (f"wo_time_decoder.re_input{suffix}.", ours + "re_input."),
            (f"wo_time_decoder.pos_embed_relative_refine{suffix}.", ours + "relative.edge_embed."),
            (f"wo_time_decoder.blocks_relative_refine{suffix}.fusion.", ours + "relative.layers."),
            (f"wo_time_decoder.self_block_mode_refine{suffix}.", ours + "self_blocks."),
            (f"wo_time_decoder.re_output_r{suffix}.", ours + "head.coordinate_heads.0."),
            (f"wo_time_decoder.re_output_theta{suffix}.", ours + "head.coordinate_heads.1."),
            (f"wo_time_decoder.re_output_pi{suffix}.", ours + "head.score."),
        ]
    return rules


def _squeeze_conv(weight: Tensor) -> Tensor:
    return weight.squeeze(-1) if weight.dim() == 3 else weight


def _swap_halves(weight: Tensor) -> Tensor:
    """Columns [pooled, point] -> [point, pooled] of the PointNet's second layer."""
    half = weight.shape[1] // 2
    return torch.cat([weight[:, half:], weight[:, :half]], dim=1)


def _flip_edge_direction(weight: Tensor) -> Tensor:
    """Edge input [dr, cos dtheta, sin dtheta, cos dpsi, sin dpsi]: negate the odd-under-swap columns."""
    flipped = weight.clone()
    flipped[:, [0, 2, 4]] *= -1.0
    return flipped


def _swap_memory_blocks(weight: Tensor, dim: int) -> Tensor:
    """[edge, query, key] columns -> [edge, key, query]."""
    edge = weight.shape[1] - 2 * dim
    return torch.cat([weight[:, :edge], weight[:, edge + dim:], weight[:, edge:edge + dim]], dim=1)


def _transform_for(our_key: str, dim: int) -> Optional[Transform]:
    if ".lane_embed." in our_key or ".lane_change_embed." in our_key:
        if our_key.endswith("second.0.weight"):
            return lambda w: _swap_halves(_squeeze_conv(w))
        if our_key.endswith(("first.0.weight", "first.3.weight", "second.3.weight")):
            return _squeeze_conv
    if our_key.startswith("refinements."):
        if our_key.endswith("relative.edge_embed.0.weight"):
            return _flip_edge_direction
        if our_key.endswith("proj_memory.0.weight"):
            return lambda w: _swap_memory_blocks(w, dim)
    return None


@dataclass
class KeyMapping:
    """Where each of our keys comes from, and how its tensor is changed on the way."""

    source: Dict[str, str]  # our key -> their key
    transforms: Dict[str, Transform]  # our key -> transform (absent: copied as is)


def key_mapping(their_keys: List[str], refinement_stages: int = 2, dim: int = 128) -> KeyMapping:
    """Map every key of theirs (except the ignored ones) to ours; ConversionError on unknown keys."""
    rules = _prefix_rules(refinement_stages)
    source: Dict[str, str] = {}
    unknown = []
    for key in their_keys:
        if key in IGNORED_KEYS:
            continue
        match = next(((theirs, ours) for theirs, ours in rules if key.startswith(theirs)), None)
        if match is None:
            unknown.append(key)
            continue
        our_key = match[1] + key[len(match[0]):]
        if our_key in source:
            raise ConversionError(f"{key} and {source[our_key]} both map to {our_key}")
        source[our_key] = key
    if unknown:
        raise ConversionError(f"{len(unknown)} keys of the published checkpoint have no counterpart: {unknown[:8]}")
    transforms = {k: t for k in source if (t := _transform_for(k, dim)) is not None}
    return KeyMapping(source=source, transforms=transforms)


def convert_state_dict(theirs: Mapping[str, Tensor], target: Mapping[str, Tensor]) -> Dict[str, Tensor]:
    """Their state dict -> ours, checked against `target` (our network's state dict): every target key
    produced exactly once, with the target's shape; ConversionError listing what does not fit."""
    stages = 1 + max((int(k.split(".")[1]) for k in target if k.startswith("refinements.")), default=-1)
    dim = int(target["scene_encoder.norm.weight"].shape[0])
    mapping = key_mapping(list(theirs), stages, dim)
    missing = sorted(set(target) - set(mapping.source))
    extra = sorted(set(mapping.source) - set(target))
    if missing or extra:
        raise ConversionError(
            f"published weights do not fit this network: {len(missing)} of our keys have no source "
            f"(e.g. {missing[:6]}), {len(extra)} of theirs have no place (e.g. {extra[:6]}); is the "
            "network configured to match (published_model_config, published_compatible)?"
        )
    out: Dict[str, Tensor] = {}
    for our_key, their_key in mapping.source.items():
        tensor = theirs[their_key]
        transform = mapping.transforms.get(our_key)
        if transform is not None:
            tensor = transform(tensor)
        if tuple(tensor.shape) != tuple(target[our_key].shape):
            raise ConversionError(
                f"{their_key} -> {our_key}: shape {tuple(tensor.shape)}, expected {tuple(target[our_key].shape)}"
            )
        out[our_key] = tensor.detach().clone().to(target[our_key].dtype)
    return out


def is_bidirectional(theirs: Mapping[str, Tensor]) -> bool:
    return any(k.endswith("mixer.A_b_log") for k in theirs)


def published_model_config(theirs: Mapping[str, Tensor], **overrides) -> PolarisConfig:
    """Our AV2 configuration with the checkpoint's Mamba direction (the release: bidirectional)."""
    return PolarisConfig.argoverse2(**{"bidirectional": is_bidirectional(theirs), **overrides})


class PublishedPointNet(PointNet):
    """Our PointNet with the published normalisation: BatchNorm + ReLU instead of LayerNorm + GELU.

    Parameter names are ours (`first.1` / `second.1` are the BatchNorm layers). Statistics and the
    normalisation run over valid points only, and pooling is masked, as everywhere in our network.
    """

    def __init__(self, in_dim: int, point_dim: int, pool_dim: int, out_dim: int) -> None:
        super().__init__(in_dim, point_dim, pool_dim, out_dim)
        self.first[1] = nn.BatchNorm1d(point_dim)
        self.first[2] = nn.ReLU()
        self.second[1] = nn.BatchNorm1d(pool_dim)
        self.second[2] = nn.ReLU()

    @staticmethod
    def _batch_norm(norm: nn.BatchNorm1d, h: Tensor, valid: Tensor) -> Tensor:
        out = torch.zeros_like(h)
        out[valid] = norm(h[valid])
        return out

    def forward(self, points: Tensor, valid: Tensor) -> Tensor:
        """points (E, P, C), valid (E, P) -> (E, out_dim)."""
        h = self.first[3](F.relu(self._batch_norm(self.first[1], self.first[0](points), valid)))
        pooled = masked_max(h, valid, dim=1)
        fuse = self.second[0]
        w_point, w_pooled = fuse.weight[:, : self.pool_dim], fuse.weight[:, self.pool_dim:]
        h = F.linear(h, w_point) + F.linear(pooled, w_pooled, fuse.bias)[:, None, :]
        h = self.second[3](F.relu(self._batch_norm(self.second[1], h, valid)))
        return masked_max(h, valid, dim=1)


def published_compatible(model: Polaris) -> Polaris:
    """Swap the map encoder's PointNets for the published form (in place); returns the model."""
    encoder = model.map_encoder
    config = model.config
    width = dict(point_dim=config.lane_point_dim, pool_dim=config.lane_pool_dim, out_dim=config.hidden_dim)
    in_dim = encoder.lane_embed.first[0].in_features
    encoder.lane_embed = PublishedPointNet(in_dim, **width)
    if encoder.lane_change:
        encoder.lane_change_embed = PublishedPointNet(in_dim, **width)
    return model


def build_published_model(config: PolarisConfig) -> Polaris:
    """Our network configured to match the published one (a checkpoint's PolarisConfig + PointNets)."""
    return published_compatible(Polaris(config))


def read_published_state_dict(path: Path | str, trust_pickle: bool = False) -> Dict[str, Tensor]:
    """The network weights of a published Lightning checkpoint (`net.` entries of its state_dict).

    Their checkpoints store hyperparameters as pickled objects, which torch only unpickles with
    `trust_pickle=True`: do that only for a file from a source you trust.
    """
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"published checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=not trust_pickle)
    except Exception as error:  # torch raises many types for pickles it refuses or cannot read
        raise ConversionError(
            f"{path}: cannot be read with weights_only={not trust_pickle} ({type(error).__name__}: {error}); "
            "if you trust the file, pass trust_pickle=True (--trust-pickle)"
        ) from None
    state = payload.get("state_dict", payload) if isinstance(payload, dict) else None
    if not isinstance(state, Mapping):
        raise ConversionError(f"{path}: holds no state dict")
    prefix = PUBLISHED_LIGHTNING_PREFIX
    weights = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    return weights or {k: v for k, v in state.items() if isinstance(v, Tensor)}


def convert_checkpoint(source: Path | str, target: Path | str, trust_pickle: bool = False) -> Path:
    """Published checkpoint -> one of ours (exported form) with the matching network and feature configs."""
    from polaris_planner.av2.features import Av2FeatureConfig
    from polaris_planner.checkpoints import save_checkpoint

    theirs = read_published_state_dict(source, trust_pickle)
    config = published_model_config(theirs)
    model = build_published_model(config)
    weights = convert_state_dict(theirs, model.state_dict())
    model.load_state_dict(weights, strict=True)
    metadata = {"trained_on": "Argoverse 2 (checkpoint of the original authors, converted)",
                "converted_from": str(source), PUBLISHED_METADATA_KEY: True}
    return save_checkpoint(target, model.state_dict(), config, Av2FeatureConfig.published(), metadata=metadata)
