"""AdamW groups, the warm-up + cosine schedule as a function of the step, gradient clipping."""

import math

import pytest
import torch
import torch.nn as nn

from polaris_planner.model.config import NETWORK_PARTS
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.optim import (
    OptimConfig,
    build_optimizer,
    build_scheduler,
    clip_gradients,
    lr_factor,
    parameter_groups,
    restrict_trainable,
)
from tests.synthetic import tiny_config


def test_paper_defaults():
    config = OptimConfig()
    assert (config.lr, config.weight_decay, config.grad_clip_norm) == (1e-3, 1e-2, 5.0)


def test_schedule_shape():
    config = OptimConfig(warmup_steps=10, total_steps=110, min_lr_ratio=0.1)
    factors = [lr_factor(s, config) for s in range(130)]
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)
    assert all(b > a for a, b in zip(factors[:10], factors[1:10]))  # linear ramp up
    assert all(b <= a for a, b in zip(factors[10:], factors[11:]))  # then never increases
    assert factors[60] == pytest.approx(0.1 + 0.9 * 0.5)  # half-way through the cosine
    assert factors[110] == pytest.approx(0.1) and factors[129] == pytest.approx(0.1)
    assert lr_factor(0, OptimConfig(warmup_steps=0, total_steps=5)) == pytest.approx(1.0)


def test_from_epochs_and_validation():
    config = OptimConfig.from_epochs(80, 10, steps_per_epoch=100)
    assert (config.warmup_steps, config.total_steps) == (1000, 8000)
    with pytest.raises(ValueError, match="warmup_steps"):
        OptimConfig(warmup_steps=10, total_steps=5)
    with pytest.raises(ValueError, match="lr"):
        OptimConfig(lr=0.0)


def test_weight_decay_groups_and_scheduler():
    model = Polaris(tiny_config())
    decay, no_decay = parameter_groups(model, 0.01)
    names = {id(p): n for n, p in model.named_parameters()}
    decayed = {names[id(p)] for p in decay["params"]}
    assert "scene_encoder.relative.layers.0.multihead_attn.in_proj_weight" in decayed
    assert not any(n.endswith(("bias", "A_log", "type_embed")) or ".norm" in n for n in decayed)
    assert len(decay["params"]) + len(no_decay["params"]) == len(list(model.parameters()))
    config = OptimConfig(warmup_steps=4, total_steps=8)
    optimizer = build_optimizer(model, config)
    scheduler = build_scheduler(optimizer, config)
    seen = []
    for _ in range(8):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert seen == pytest.approx([config.lr * lr_factor(s, config) for s in range(8)])


def test_clip_gradients():
    layer = nn.Linear(3, 3)
    for p in layer.parameters():
        p.grad = torch.full_like(p, 100.0)
    norm = clip_gradients(layer.parameters(), OptimConfig())
    assert norm == pytest.approx(100.0 * math.sqrt(12), rel=1e-5)
    total = torch.sqrt(sum(p.grad.square().sum() for p in layer.parameters()))
    assert total == pytest.approx(5.0, rel=1e-4)


def test_network_parts_name_every_child_of_the_network():
    assert tuple(name for name, _ in Polaris(tiny_config(route_light_query=True)).named_children()) == NETWORK_PARTS
    without = tuple(name for name, _ in Polaris(tiny_config()).named_children())
    assert without == tuple(part for part in NETWORK_PARTS if part != "route_light")


def test_restrict_trainable_freezes_the_other_parts_and_keeps_them_out_of_the_optimiser():
    model = Polaris(tiny_config())
    restrict_trainable(model, ())
    assert all(p.requires_grad for p in model.parameters())
    restrict_trainable(model, ("decoder", "refinements"))
    for name, param in model.named_parameters():
        assert param.requires_grad == name.startswith(("decoder.", "refinements.")), name
    grouped = {id(p) for group in parameter_groups(model, 0.01) for p in group["params"]}
    assert grouped == {id(p) for p in model.parameters() if p.requires_grad}
    with pytest.raises(ValueError, match="unknown trainable part.*encoder.*the network has agent_encoder"):
        restrict_trainable(model, ("encoder",))
    assert OptimConfig(trainable=["decoder"]).trainable == ("decoder",)
