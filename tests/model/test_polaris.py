"""The Polaris network: shapes, invariances, masking, gradients, determinism, parameter count, switches."""

import dataclasses
import re

import numpy as np
import pytest
import torch

from polaris_planner.contract import ContractError, collate
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.objective import PolarisObjective
from tests.synthetic import random_world, scene_samples, single_thread, tiny_config, world_to_sample


@pytest.fixture(autouse=True)
def _one_thread_and_seeded():
    """One thread, and every network initialised from the same seed whatever ran before it."""
    torch.manual_seed(0)
    with single_thread():
        yield


def _outputs(model, batch):
    with torch.no_grad():
        out = model(batch)
    tensors = {}
    for i, stage in enumerate(out.stages):
        tensors[f"{i}/xy"], tensors[f"{i}/polar"], tensors[f"{i}/logits"] = stage.cartesian, stage.polar, stage.logits
    tensors["agents"] = out.agents_cartesian
    return tensors


def test_output_shapes_and_top_mode():
    config = tiny_config()
    model = Polaris(config).eval()
    batch = collate(scene_samples(config, 3))
    with torch.no_grad():
        out = model(batch)
    b, a = 3, batch.agent_valid.shape[1]
    assert len(out.stages) == 1 + config.refinement_stages
    for stage in out.stages:
        assert stage.polar.shape == stage.cartesian.shape == (b, config.num_modes, config.future_steps, 2)
        assert stage.logits.shape == (b, config.num_modes)
        assert torch.allclose(stage.probabilities.sum(-1), torch.ones(b))
        theta = stage.polar[..., 1]
        assert (theta > -torch.pi).all() and (theta <= torch.pi + 1e-6).all()
        r, th = stage.polar.unbind(-1)
        assert torch.allclose(stage.cartesian, torch.stack([r * th.cos(), r * th.sin()], -1), atol=1e-4)
    assert out.agents_cartesian.shape == out.agents_polar.shape == (b, a, config.future_steps, 2)
    top = out.top_mode()
    assert top.cartesian.shape == (b, config.future_steps, 2)
    expected = out.final.logits.argmax(-1)
    assert torch.equal(top.index, expected)
    assert torch.equal(top.cartesian, out.final.cartesian[torch.arange(b), expected])
    assert torch.equal(out.agents_cartesian[:, 0], top.cartesian)


def test_invariant_to_the_global_frame():
    """Translating (~1e5 m) and rotating the whole world, ego included, changes neither the contract
    inputs nor the outputs, because the frame change is done in float64 before the float32 cast."""
    config = tiny_config()
    model = Polaris(config).eval()
    world = random_world(np.random.default_rng(3), 5, 6, config.history_steps, config.future_steps, 7)
    moved = world.transformed(dx=3.2e5, dy=-1.7e5, angle=2.1)
    assert np.abs(moved.pose[..., :2]).max() > 1e5
    a, b = world_to_sample(world), world_to_sample(moved)
    for name, value in a.as_dict().items():
        assert np.allclose(value, getattr(b, name), atol=1e-4), name
    out_a, out_b = _outputs(model, collate([a])), _outputs(model, collate([b]))
    for name in out_a:
        assert torch.allclose(out_a[name], out_b[name], atol=1e-4), name


def test_padded_tokens_change_nothing():
    """Extra agents and map elements marked invalid, filled with garbage, change no output."""
    config = tiny_config()
    model = Polaris(config).eval()
    sample = scene_samples(config, 1, agents=4, elements=5)[0]
    big = scene_samples(config, 1, agents=9, elements=11, seed=5)[0]
    plain = _outputs(model, collate([sample]))
    padded_batch = collate([sample, big])
    rng = np.random.default_rng(0)
    for name, value in padded_batch.as_dict().items():  # garbage in the padding slots of sample 0
        if value.dtype.is_floating_point:
            noise = torch.from_numpy(rng.normal(0, 50, size=value.shape[2:]).astype(np.float32))
            if name.startswith("agent_"):
                value[0, 4:] = noise
            elif name.startswith("map_"):
                value[0, 5:] = noise
    padded = _outputs(model, padded_batch)
    for name, value in plain.items():
        got = padded[name][:1]
        if name == "agents":
            got = got[:, :4]
        assert torch.allclose(got, value, atol=1e-5), name


def test_invalid_history_steps_and_points_are_ignored():
    config = tiny_config()
    model = Polaris(config).eval()
    sample = scene_samples(config, 1)[0]
    base = _outputs(model, collate([sample]))
    noisy = dataclasses.replace(sample, **{k: v.copy() for k, v in sample.as_dict().items()})
    noisy.agent_history_xy[~noisy.agent_history_valid] = 777.0
    noisy.agent_history_velocity[~noisy.agent_history_valid] = -55.0
    noisy.map_points_xy[~noisy.map_points_valid] = 321.0
    assert (~noisy.agent_history_valid).any() and (~noisy.map_points_valid).any()
    got = _outputs(model, collate([noisy]))
    for name in base:
        assert torch.allclose(got[name], base[name], atol=1e-5), name


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)  # the initialisation must not depend on the tests that ran before
    config = tiny_config(refinement_stages=2)
    model = Polaris(config).train()
    samples = scene_samples(config, 4, agents=8, elements=12)
    for i, s in enumerate(samples):  # every embedding row in use
        s.agent_type[:] = np.arange(len(s.agent_type)) % config.num_agent_types
        s.map_type[:] = np.arange(len(s.map_type)) % config.num_map_types
        s.map_traffic_light[:] = np.arange(len(s.map_type)) % config.num_traffic_light_states
        s.map_on_route[:] = np.arange(len(s.map_type)) % 2 == 0
    batch = collate(samples)
    torch.manual_seed(0)
    loss = PolarisObjective(config)(model(batch), batch)["loss"]
    loss.backward()
    # A score head's output bias is shared by the modes, and the cross-entropy over modes does not change
    # when every logit shifts: its gradient is zero but for rounding (and sometimes exactly zero).
    shift_invariant = {n for n, _ in model.named_parameters() if n.endswith("head.score.2.bias")}
    assert len(shift_invariant) == 1 + config.refinement_stages
    dead = [n for n, p in model.named_parameters()
            if n not in shift_invariant and (p.grad is None or not torch.any(p.grad != 0))]
    assert not dead, dead
    assert all(model.get_parameter(n).grad.abs().max() < 1e-5 for n in shift_invariant)
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_deterministic_under_fixed_seed():
    config = tiny_config()
    batch = collate(scene_samples(config, 2))
    results = []
    for _ in range(2):
        torch.manual_seed(123)
        model = Polaris(config).train()  # dropout active: the seed must fix it too
        out = model(batch)
        loss = PolarisObjective(config)(out, batch)["loss"]
        loss.backward()
        results.append((out.final.cartesian.detach(), loss.detach(), [p.grad.clone() for p in model.parameters()]))
    assert torch.equal(results[0][0], results[1][0])
    assert torch.equal(results[0][1], results[1][1])
    assert all(torch.equal(a, b) for a, b in zip(results[0][2], results[1][2]))


def _count(config):
    return sum(p.numel() for p in Polaris(config).parameters())


def test_parameter_count_matches_the_paper():
    count = _count(PolarisConfig.argoverse2())
    assert abs(count - 4_400_000) <= 100_000, count
    # Same layout as the authors' release (4,435,235 unidirectional, 4,489,763 bidirectional).
    assert count == 4_435_235
    assert _count(PolarisConfig.argoverse2(bidirectional=True)) == 4_489_763


FIRST_INPUTS = r"agent_encoder\.step_embed\.0|map_encoder\.lane_(change_)?embed\.first\.0|scene_encoder\.pos_embed\.0|refinements\.\d\.re_input\.0"
EDGE_INPUTS = r"(scene_encoder|refinements\.\d)\.relative\.edge_embed\.0"
# Each switch with what it must change in the network (patterns every removed / added / reshaped
# parameter name must match, None: none may be), or, for the loss switches, nothing but the loss.
ABLATIONS = [
    (dict(coordinates="cartesian"), None, None, FIRST_INPUTS),  # polar features dropped from the inputs
    (dict(coordinates="cartesian", relation_coordinates="cartesian"), None, None, f"{FIRST_INPUTS}|{EDGE_INPUTS}"),
    (dict(relation_coordinates="cartesian"), None, None, EDGE_INPUTS),
    (dict(attention="vanilla"), r".*\.relative\..*", r".*(attn|blocks).*", None),
    (dict(motion_change_embedding=False), None, None, r"agent_encoder\.step_embed\.0"),
    (dict(lane_change_embedding=False), r"map_encoder\.lane_change_embed\..*", None, r"map_encoder\.fuse\.0"),
    (dict(loss_coordinates="polar"), None, None, None),
    (dict(loss_coordinates="cartesian"), None, None, None),
    (dict(refinement_stages=0), r"refinements\.[01]\..*", None, None),
    (dict(refinement_stages=1), r"refinements\.1\..*", None, None),
    (dict(refinement_stages=3), None, r"refinements\.2\..*", None),
    (dict(map_attributes=False), r"map_encoder\.(on_route|speed_limit|traffic_light)_embed\..*", None, None),
    (dict(bidirectional=True), None, r"agent_encoder\.mamba\.layers\.\d\.mixer\.\w+_b(_log)?(\.(weight|bias))?", None),
]


def _names_match(names, pattern):
    """All `names` match `pattern` and there is at least one; no names at all when pattern is None."""
    if pattern is None:
        return not names
    return bool(names) and all(re.fullmatch(pattern, name) for name in names)


@pytest.mark.parametrize("switch, removed, added, reshaped", ABLATIONS,
                         ids=[",".join(f"{k}={v}" for k, v in a[0].items()) for a in ABLATIONS])
def test_each_ablation_switch_changes_what_it_names(switch, removed, added, reshaped):
    base = {name: tuple(p.shape) for name, p in Polaris(tiny_config()).state_dict().items()}
    config = tiny_config(**switch)
    model = Polaris(config).train()
    shapes = {name: tuple(p.shape) for name, p in model.state_dict().items()}
    assert _names_match(sorted(set(base) - set(shapes)), removed)
    assert _names_match(sorted(set(shapes) - set(base)), added)
    weights = [name + f" {base[name][1:]}->{shapes[name][1:]}" for name in base if name in shapes and base[name] != shapes[name]]
    assert _names_match([w.split()[0] for w in weights], None if reshaped is None else rf"({reshaped})\.weight"), weights
    if reshaped is not None:  # only the input widths of those layers change
        assert all(base[name][0] == shapes[name][0] and base[name][1] != shapes[name][1] for name in
                   (w.split()[0] for w in weights))
    batch = collate(scene_samples(config, 2))
    out = model(batch)
    assert len(out.stages) == 1 + config.refinement_stages
    terms = PolarisObjective(config)(out, batch)
    terms["loss"].backward()
    assert torch.isfinite(terms["loss"])
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


@pytest.mark.parametrize("loss_coordinates", ["polar", "cartesian"])
def test_the_loss_switch_changes_the_loss_and_nothing_else(loss_coordinates):
    config = tiny_config(loss_coordinates=loss_coordinates)
    reference, switched = Polaris(tiny_config()).eval(), Polaris(config).eval()
    switched.load_state_dict(reference.state_dict())  # same weights: any difference is the switch's
    batch = collate(scene_samples(config, 2))
    with torch.no_grad():
        ours, theirs = switched(batch), reference(batch)
        assert all(torch.equal(a.cartesian, b.cartesian) for a, b in zip(ours.stages, theirs.stages))
        both = float(PolarisObjective(tiny_config())(theirs, batch)["loss"])
        only = float(PolarisObjective(config)(ours, batch)["loss"])
    assert abs(only - both) > 0.05 * both  # "both" (the default) adds the other coordinate system's terms


def test_contract_mismatch_is_a_clear_error():
    config = tiny_config()
    batch = collate(scene_samples(tiny_config(history_steps=4), 1))
    with pytest.raises(ContractError, match="history steps"):
        Polaris(config)(batch)


def test_a_sample_copy_shares_no_array_with_its_original():
    sample = scene_samples(tiny_config(), 1)[0]
    copy = sample.copy()
    for name, array in copy.as_dict().items():
        np.testing.assert_array_equal(array, getattr(sample, name))
        assert not np.shares_memory(array, getattr(sample, name)), name
    copy.agent_history_xy += 1.0
    assert not np.array_equal(copy.agent_history_xy, sample.agent_history_xy)


def test_config_validation_and_round_trip():
    with pytest.raises(ValueError, match="coordinates"):
        PolarisConfig(coordinates="spherical")
    with pytest.raises(ValueError, match="refinement_stages"):
        PolarisConfig(refinement_stages=4)
    with pytest.raises(ValueError, match="divisible"):
        PolarisConfig(hidden_dim=100, num_heads=8)
    config = PolarisConfig.nuplan()
    assert (config.history_steps, config.future_steps, config.map_attributes) == (21, 80, True)
    assert PolarisConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown"):
        PolarisConfig.from_dict({**config.to_dict(), "bogus": 1})


def test_ego_only_scene_without_map_elements():
    config = tiny_config()
    batch = collate(scene_samples(config, 1, agents=1, elements=0))
    model = Polaris(config)
    out = model(batch)
    assert out.agents_cartesian.shape == (1, 1, config.future_steps, 2)
    terms = PolarisObjective(config)(out, batch)
    assert terms["agents/cartesian"] == 0  # no other agents: the term is empty, not NaN
    terms["loss"].backward()
    assert torch.isfinite(terms["loss"])


def test_refinement_distance_scale_only_divides_the_re_encoded_distances():
    config = tiny_config()
    raw = Polaris(config).eval()
    scaled = Polaris(dataclasses.replace(config, refinement_distance_scale=10.0)).eval()
    scaled.load_state_dict(raw.state_dict())
    assert len(scaled.refinements) > 0
    with torch.no_grad():
        for stage in scaled.refinements:
            first = stage.re_input[0].weight
            first.view(first.shape[0], config.future_steps, 6)[..., :2] *= 10.0  # (r, dr) of every step
    batch = collate(scene_samples(config, 2))
    expected, got = _outputs(raw, batch), _outputs(scaled, batch)
    for name in expected:
        torch.testing.assert_close(got[name], expected[name], rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="refinement_distance_scale"):
        PolarisConfig(refinement_distance_scale=0.0)
