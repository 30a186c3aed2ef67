"""The training objective: winner-take-all, masks, the +-pi seam, term bookkeeping, and overfitting."""

import math

import pytest
import torch

from polaris_planner.contract import ContractError, collate
from polaris_planner.geometry.polar import cartesian_to_polar, polar_difference
from polaris_planner.model.outputs import PolarisOutput, StageOutput
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.objective import PolarisObjective, masked_smooth_l1, winner_take_all
from polaris_planner.training.optim import OptimConfig, build_optimizer, build_scheduler
from tests.synthetic import scene_samples, single_thread, tiny_config


@pytest.fixture(autouse=True)
def _one_thread():
    with single_thread():
        yield


def test_winner_take_all_picks_smallest_cartesian_ade():
    target = torch.stack([torch.linspace(0, 10, 5), torch.zeros(5)], -1)[None]  # (1, F, 2)
    offsets = torch.tensor([3.0, 2.0, 0.5, 1.0])
    modes = target[:, None] + torch.stack([torch.zeros(4), offsets], -1)[None, :, None]  # y offsets
    valid = torch.ones(1, 5, dtype=torch.bool)
    assert winner_take_all(modes, target, valid).tolist() == [2]
    # Mode 3 is exact on the first four steps but far off on the last (mean ADE 20 > 0.5) ...
    modes[0, 3, :4, 1] = 0.0
    modes[0, 3, 4, 1] = 100.0
    assert winner_take_all(modes, target, valid).tolist() == [2]
    valid[0, 4] = False  # ... so once that step is invalid, it must win
    assert winner_take_all(modes, target, valid).tolist() == [3]


def test_polar_loss_is_continuous_across_the_seam():
    target = torch.tensor([[10.0, math.pi - 0.01]])
    thetas = torch.linspace(math.pi - 0.05, math.pi + 0.05, 101)
    thetas = torch.remainder(thetas + math.pi, 2 * math.pi) - math.pi  # predictions straddle +-pi
    valid = torch.ones(1, dtype=torch.bool)
    losses = torch.stack([masked_smooth_l1(polar_difference(torch.tensor([[10.0, t]]), target), valid) for t in thetas])
    assert losses.max() < 0.05  # all within 0.06 rad of the target: no 2*pi jump
    assert (losses[1:] - losses[:-1]).abs().max() < 1e-3
    unwrapped = torch.stack([torch.tensor([[10.0, t]]) - target for t in thetas])
    assert unwrapped[..., 1].abs().max() > 6  # what an unwrapped loss would have seen


def _fake_output(config, b, a, stages=2):
    k, f = config.num_modes, config.future_steps
    xy = [torch.randn(b, k, f, 2, requires_grad=True) for _ in range(stages)]
    logits = [torch.randn(b, k, requires_grad=True) for _ in range(stages)]
    agents = torch.randn(b, a, f, 2, requires_grad=True)
    out = PolarisOutput(
        stages=[StageOutput(polar=cartesian_to_polar(x), cartesian=x, logits=l) for x, l in zip(xy, logits)],
        agents_polar=cartesian_to_polar(agents),
        agents_cartesian=agents,
    )
    return out, xy, agents


def test_terms_sum_to_total_and_follow_the_loss_switch():
    for switch, expected in (
        ("both", {"reg_cartesian", "reg_polar", "cls"}),
        ("polar", {"reg_polar", "cls"}),
        ("cartesian", {"reg_cartesian", "cls"}),
    ):
        config = tiny_config(loss_coordinates=switch)
        batch = collate(scene_samples(config, 2))
        out, _, _ = _fake_output(config, 2, batch.agent_valid.shape[1])
        terms = PolarisObjective(config)(out, batch)
        stage_terms = {k.split("/")[1] for k in terms if k.startswith(("proposal/", "refine1/"))}
        assert stage_terms == expected
        assert {k for k in terms if k.startswith("agents/")} == {f"agents/{t}" for t in {"cartesian", "polar"} if switch in (t, "both")}
        total = sum(v for k, v in terms.items() if k != "loss")
        assert torch.allclose(terms["loss"], total)


def test_invalid_targets_change_nothing():
    config = tiny_config()
    samples = scene_samples(config, 2)
    samples[0].target_valid[0, 5:] = False  # ego future partly invalid
    samples[1].target_valid[0, :] = False  # a sample without any ego target
    samples[0].target_valid[2, :3] = False
    batch = collate(samples)
    out, xy, agents = _fake_output(config, 2, batch.agent_valid.shape[1])
    objective = PolarisObjective(config)
    base = objective(out, batch)
    changed = collate(samples)
    changed.target_xy[~changed.target_valid] = 1e4
    for k, v in objective(out, changed).items():
        assert torch.allclose(v, base[k]), k
    base["loss"].backward()
    assert torch.equal(xy[0].grad[1], torch.zeros_like(xy[0].grad[1]))  # no ego target: no ego gradient
    assert torch.all(xy[0].grad[0][:, 5:] == 0)


def test_future_length_mismatch_is_a_clear_error():
    config = tiny_config()
    batch = collate(scene_samples(tiny_config(future_steps=5), 1))
    out, _, _ = _fake_output(config, 1, batch.agent_valid.shape[1])
    with pytest.raises(ContractError, match="future steps"):
        PolarisObjective(config)(out, batch)


def test_tiny_model_overfits_a_fixed_batch():
    torch.manual_seed(0)
    config = tiny_config(dropout=0.0, drop_path=0.0, label_smoothing=0.0, refinement_stages=1, encoder_layers=1)
    model = Polaris(config).train()
    batch = collate(scene_samples(config, 2, agents=3, elements=4, points=5, seed=1))
    objective = PolarisObjective(config)
    optim_config = OptimConfig(lr=3e-3, warmup_steps=10, total_steps=150)
    optimizer = build_optimizer(model, optim_config)
    scheduler = build_scheduler(optimizer, optim_config)
    losses = []
    for _ in range(optim_config.total_steps):
        optimizer.zero_grad()
        loss = objective(model(batch), batch)["loss"]
        loss.backward()
        optimizer.step()
        scheduler.step()
        losses.append(loss.item())
    assert losses[-1] <= 0.1 * losses[0], (losses[0], losses[-1])
