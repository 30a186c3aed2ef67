"""The inference engine against the plain PyTorch modules it stands in for (forward values), and the
plain modules where the kernels are unavailable or a gradient is recorded."""

from __future__ import annotations

import threading

import pytest
import torch

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, load_model
from polaris_planner.contract import collate, empty_sample
from polaris_planner.evaluation.frames import scenario_frames
from polaris_planner.kernels import engine
from polaris_planner.kernels.engine import InferenceEngine, forward_inference
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.mamba import Mamba
from polaris_planner.model.map_encoder import PointNet
from polaris_planner.model.polaris import Polaris
from polaris_planner.model.relative import RelativeTransformer
from polaris_planner.worlds import generate_scenario
from tests.kernels.conftest import needs_kernels


def _infer(module: torch.nn.Module, *inputs):
    with torch.inference_mode():
        return InferenceEngine(module)(*inputs)


@needs_kernels
@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize("masked", [False, True])
def test_mamba_mixer_inference_matches_pytorch_path(bidirectional: bool, masked: bool) -> None:
    torch.manual_seed(0)
    mixer = Mamba(24, d_state=5, bidirectional=bidirectional)
    with torch.no_grad():  # non-trivial conv biases, skips and decays
        for p in mixer.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    x = torch.randn(6, 11, 24)
    valid = None
    if masked:
        valid = torch.ones(6, 11, dtype=torch.bool)
        valid[1, :4] = False  # leading padding
        valid[2, 7:] = False  # trailing padding
        valid[3, 5] = False  # a gap
        valid[4] = False  # nothing observed
    reference = mixer(x, valid)  # gradient recorded: the PyTorch path
    last = torch.tensor([10, 3, 6, 0, 9, 10])
    fused = _infer(mixer, x, valid)
    fused_at_steps = _infer(mixer, x, valid, last)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fused_at_steps, reference.detach()[torch.arange(6), last], rtol=1e-5, atol=1e-5)
    if masked:
        assert torch.all(fused[~valid] == 0)


@needs_kernels
def test_relative_transformer_inference_matches_training_path() -> None:
    torch.manual_seed(0)
    layer = RelativeTransformer(dim=32, edge_in_dim=5, num_layers=3, num_heads=4, ff_dim=64, dropout=0.0).eval()
    query, edges = torch.randn(2, 9, 32), torch.randn(2, 9, 9, 5)
    valid = torch.ones(2, 9, dtype=torch.bool)
    valid[1, 6:] = False
    reference = layer(query, None, edges, valid)  # gradient recorded: PyTorch ops
    fused = _infer(layer, query, None, edges, valid)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)


def _small_batch(config: PolarisConfig):
    samples = []
    g = torch.Generator().manual_seed(3)
    for _ in range(2):
        s = empty_sample(5, 6, config.history_steps, config.future_steps, 4)
        s.agent_history_xy[:] = torch.randn(s.agent_history_xy.shape, generator=g).numpy() * 10
        s.agent_history_velocity[:] = torch.randn(s.agent_history_velocity.shape, generator=g).numpy()
        s.agent_history_valid[:, 3:] = True
        s.agent_valid[:4] = True
        s.agent_keypoint_xy[:] = s.agent_history_xy[:, -1]
        s.map_points_xy[:] = torch.randn(s.map_points_xy.shape, generator=g).numpy() * 20
        s.map_points_valid[:5] = True
        s.map_keypoint_xy[:] = s.map_points_xy[:, 0]
        s.map_valid[:5] = True
        samples.append(s)
    return collate(samples)


@needs_kernels
def test_whole_network_inference_matches_training_path() -> None:
    torch.manual_seed(0)
    config = PolarisConfig.nuplan()
    model = Polaris(config).eval()
    batch = _small_batch(config)
    reference = model(batch)
    fused = _infer(model, batch)
    for got, expected in zip(fused.stages, reference.stages):
        torch.testing.assert_close(got.cartesian, expected.cartesian.detach(), rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(got.logits, expected.logits.detach(), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fused.agents_cartesian, reference.agents_cartesian.detach(), rtol=1e-4, atol=1e-4)


@needs_kernels
def test_pointnet_inference_matches_training_path() -> None:
    torch.manual_seed(1)
    net = PointNet(6, 32, 48, 40).eval()
    points = torch.randn(9, 7, 6)
    valid = torch.rand(9, 7) > 0.3
    valid[0] = False  # an element without any valid point gives 0
    reference = net(points, valid)
    fused = _infer(net, points, valid)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)
    assert torch.all(fused[0] == 0)


@needs_kernels
def test_derived_kernel_weights_follow_parameter_changes() -> None:
    """The transposed / folded weights kept for the kernels are rebuilt when a parameter changes in place
    (an optimiser step) or is loaded from a state dict: inference keeps matching the PyTorch path."""
    torch.manual_seed(2)
    net = PointNet(4, 32, 48, 32).eval()
    layer = RelativeTransformer(dim=32, edge_in_dim=5, num_layers=2, num_heads=8, ff_dim=64, dropout=0.0).eval()
    points, point_valid = torch.randn(5, 6, 4), torch.ones(5, 6, dtype=torch.bool)
    query, edges = torch.randn(1, 7, 32), torch.randn(1, 7, 7, 5)

    def agree() -> None:
        fused_points, fused_scene = _infer(net, points, point_valid), _infer(layer, query, None, edges, None)
        torch.testing.assert_close(fused_points, net(points, point_valid).detach(), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(fused_scene, layer(query, None, edges, None).detach(), rtol=1e-5, atol=1e-5)

    agree()
    with torch.no_grad():
        for module in (net, layer):
            for parameter in module.parameters():
                parameter.mul_(1.5)
    agree()
    net.load_state_dict(PointNet(4, 32, 48, 32).state_dict())
    layer.load_state_dict(
        RelativeTransformer(dim=32, edge_in_dim=5, num_layers=2, num_heads=8, ff_dim=64, dropout=0.0).state_dict()
    )
    agree()


def _tiny_network():
    torch.manual_seed(0)
    config = PolarisConfig.nuplan()
    return Polaris(config).eval(), _small_batch(config)


def test_without_the_kernels_the_engine_runs_the_plain_modules(monkeypatch) -> None:
    """Where the extension cannot be built the engine is the network itself: the same numbers, bit for bit."""
    model, batch = _tiny_network()
    monkeypatch.setattr(engine, "cpu_kernels", lambda: None)
    runner = InferenceEngine(model)
    assert not runner.fused
    with torch.inference_mode():
        assert torch.equal(runner(batch).final.cartesian, model(batch).final.cartesian)


@needs_kernels
def test_with_a_gradient_or_in_float64_the_plain_modules_run() -> None:
    model, batch = _tiny_network()
    runner = InferenceEngine(model)
    assert runner.fused
    graph = runner(batch).final.cartesian
    assert graph.requires_grad and torch.equal(graph, model(batch).final.cartesian)
    model.double()
    assert not InferenceEngine(model).fused


@needs_kernels
def test_the_modules_get_their_own_forwards_back_even_after_a_failure() -> None:
    model, batch = _tiny_network()
    runner = InferenceEngine(model)
    with torch.inference_mode():
        runner(batch)
        with pytest.raises(AttributeError):
            runner(None)  # the network fails inside
    assert not any("forward" in module.__dict__ for module in model.modules())


@needs_kernels
def test_threads_sharing_one_engine_all_get_the_engines_result() -> None:
    """Planners in threads share one network and its engine: the forwards stay in place until the last
    running call ends."""
    model, batch = _tiny_network()
    runner = InferenceEngine(model)
    with torch.inference_mode():
        expected = runner(batch).final.cartesian
    results = []

    def infer() -> None:
        with torch.inference_mode():
            for _ in range(3):
                results.append(runner(batch).final.cartesian)

    threads = [threading.Thread(target=infer) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(results) == 9 and all(torch.equal(result, expected) for result in results)
    assert not any("forward" in module.__dict__ for module in model.modules())


@needs_kernels
def test_forward_inference_is_the_engine_without_a_gradient_and_the_model_with_one() -> None:
    model, batch = _tiny_network()
    with torch.inference_mode():
        assert torch.equal(forward_inference(model, batch).final.cartesian, _infer(model, batch).final.cartesian)
    assert torch.equal(forward_inference(model, batch).final.cartesian, model(batch).final.cartesian)


@needs_kernels
@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="the shipped checkpoint is not installed")
def test_the_shipped_network_on_world_frames_gives_the_plain_modules_numbers() -> None:
    """Real features (a procedural world's frames, batch 1 as the planner runs it and batch 8): every
    stage and the agents' futures as the plain modules give them, to float rounding."""
    model, checkpoint = load_model(DEFAULT_CHECKPOINT)
    model.float().eval()
    frames = scenario_frames(generate_scenario("starting_left_turn", 2), checkpoint.feature_config)
    runner = InferenceEngine(model)
    for chosen in (frames[5:6], frames[10:18]):
        batch = collate([frame.sample for frame in chosen])
        with torch.no_grad():
            plain = model(batch)
            fused = runner(batch)
        for got, expected in zip(fused.stages, plain.stages):
            torch.testing.assert_close(got.cartesian, expected.cartesian, rtol=0, atol=2e-3)
            torch.testing.assert_close(got.logits, expected.logits, rtol=0, atol=1e-4)
        torch.testing.assert_close(fused.agents_cartesian, plain.agents_cartesian, rtol=0, atol=2e-3)
