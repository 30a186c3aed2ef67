"""The fused CPU kernels against the PyTorch code they replace at inference, and their fallbacks."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from polaris_planner import kernels
from polaris_planner.contract import collate, empty_sample
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.mamba import Mamba
from polaris_planner.model.map_encoder import PointNet
from polaris_planner.model.polaris import Polaris
from polaris_planner.model.relative import RelativeTransformer

OPS = kernels.cpu_kernels()
needs_kernels = pytest.mark.skipif(
    OPS is None, reason="the fused CPU kernels could not be built here (see the warning logged by polaris_planner.kernels)"
)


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
    with torch.inference_mode():
        fused = mixer(x, valid)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)
    if masked:
        assert torch.all(fused[~valid] == 0)


@needs_kernels
def test_mamba_kernels_refuse_bad_input() -> None:
    xz, valid = torch.randn(5, 3, 16), torch.ones(3, 5, dtype=torch.bool)
    weight, bias = torch.randn(1, 8, 4), torch.randn(1, 8)
    with pytest.raises(RuntimeError, match="valid must be"):
        OPS.mamba_conv_silu(xz, weight, bias, valid.t().contiguous())
    with pytest.raises(RuntimeError, match="weight must be"):
        OPS.mamba_conv_silu(xz, torch.randn(3, 8, 4), bias, valid)


def _pair_inputs(batch: int = 2, rows: int = 5, keys: int = 7, dim: int = 48, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, rows, keys, dim, generator=g) * 3.0
    key_term = torch.randn(batch, keys, dim, generator=g)
    query_term = torch.randn(batch, rows, dim, generator=g)
    # Wide affine parameters: GELU sees values far into both tails.
    weight, bias = torch.randn(dim, generator=g) * 3.0, torch.randn(dim, generator=g)
    return x, key_term, query_term, weight, bias


@needs_kernels
def test_add_layer_norm_gelu_matches_pytorch() -> None:
    x, key_term, query_term, weight, bias = _pair_inputs()
    expected = F.gelu(F.layer_norm(x + key_term[:, None] + query_term[:, :, None], (x.shape[-1],), weight, bias, 1e-5))
    got = x.clone()
    OPS.add_layer_norm_gelu_(got, key_term, query_term, weight, bias, 1e-5)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=2e-6)


@needs_kernels
def test_edge_update_matches_pytorch() -> None:
    x, residual, _, weight1, bias1 = _pair_inputs(seed=1)
    residual = torch.randn_like(x)
    bias = torch.randn(x.shape[-1])
    weight2, bias2 = torch.rand(x.shape[-1]) + 0.5, torch.randn(x.shape[-1])
    d = x.shape[-1]
    expected = F.layer_norm(residual + F.gelu(F.layer_norm(x + bias, (d,), weight1, bias1, 1e-5)), (d,), weight2, bias2, 1e-6)
    got = x.clone()
    OPS.bias_layer_norm_gelu_residual_layer_norm_(got, bias, residual, weight1, bias1, 1e-5, weight2, bias2, 1e-6)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=2e-6)


@needs_kernels
def test_bad_input_is_refused_and_left_unchanged() -> None:
    x, key_term, query_term, weight, bias = _pair_inputs()
    before = x.clone()
    with pytest.raises(RuntimeError, match="float32"):
        OPS.add_layer_norm_gelu_(x, key_term.double(), query_term, weight, bias, 1e-5)
    with pytest.raises(RuntimeError, match="contiguous"):
        OPS.add_layer_norm_gelu_(x, key_term.transpose(1, 2).contiguous().transpose(1, 2), query_term, weight, bias, 1e-5)
    with pytest.raises(RuntimeError, match="key_term must be"):
        OPS.add_layer_norm_gelu_(x, key_term[:, :3].contiguous(), query_term, weight, bias, 1e-5)
    assert torch.equal(x, before)


@needs_kernels
@pytest.mark.parametrize("dim", [16, 32, 64])  # 8 heads with D % 32 == 0 take the register-blocked path
def test_pair_memory_attention_matches_layer_norm_gelu_then_softmax_attention(dim: int) -> None:
    x, key_term, query_term, weight, bias = _pair_inputs(batch=3, rows=3, keys=7, dim=dim, seed=2)
    q_mem = torch.randn(3, 3, 8, dim, generator=torch.Generator().manual_seed(5)) * 0.3
    valid = torch.ones(3, 7, dtype=torch.bool)
    valid[1, 2:5] = False  # 4 valid keys in sample 1, 7 (an odd count) in sample 0
    valid[2] = False  # no valid key: zero weights and context
    memory = F.gelu(F.layer_norm(x + key_term[:, None] + query_term[:, :, None], (dim,), weight, bias, 1e-5))
    scores = torch.einsum("brnd,brhd->brnh", memory, q_mem).masked_fill(~valid[:, None, :, None], float("-inf"))
    weights = torch.softmax(scores, dim=2).nan_to_num(0.0)
    got = x.clone()
    context, weight_sum = OPS.pair_memory_attention_(got, key_term, query_term, weight, bias, 1e-5, q_mem, valid)
    torch.testing.assert_close(got, memory, rtol=1e-5, atol=2e-6)
    torch.testing.assert_close(context, torch.einsum("brnh,brnd->brhd", weights, memory), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(weight_sum[:2], torch.ones(2, 3, 8, 1), rtol=0, atol=1e-6)
    assert torch.all(weight_sum[2] == 0) and torch.all(context[2] == 0)
    # Masked keys do not reach the attention: changing their inputs changes no context.
    changed = x.clone()
    changed[1, :, 2:5] = 1e4
    again = OPS.pair_memory_attention_(changed, key_term, query_term, weight, bias, 1e-5, q_mem, valid)[0]
    torch.testing.assert_close(again, context, rtol=0, atol=1e-6)
    # Other head counts take the general dot-product loop.
    context4, _ = OPS.pair_memory_attention_(x.clone(), key_term, query_term, weight, bias, 1e-5, q_mem[:, :, :4].contiguous(), valid)
    weights4 = torch.softmax(scores[..., :4], dim=2).nan_to_num(0.0)
    torch.testing.assert_close(context4, torch.einsum("brnh,brnd->brhd", weights4, memory), rtol=1e-5, atol=1e-5)


@needs_kernels
def test_relative_transformer_inference_matches_training_path() -> None:
    torch.manual_seed(0)
    layer = RelativeTransformer(dim=32, edge_in_dim=5, num_layers=3, num_heads=4, ff_dim=64, dropout=0.0).eval()
    query, edges = torch.randn(2, 9, 32), torch.randn(2, 9, 9, 5)
    valid = torch.ones(2, 9, dtype=torch.bool)
    valid[1, 6:] = False
    reference = layer(query, None, edges, valid)  # gradient recorded: PyTorch ops
    with torch.inference_mode():
        fused = layer(query, None, edges, valid)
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
    with torch.inference_mode():
        fused = model(batch)
    for got, expected in zip(fused.stages, reference.stages):
        torch.testing.assert_close(got.cartesian, expected.cartesian.detach(), rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(got.logits, expected.logits.detach(), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fused.agents_cartesian, reference.agents_cartesian.detach(), rtol=1e-4, atol=1e-4)


def test_fused_only_without_gradient_and_for_float32_cpu() -> None:
    x = torch.zeros(2)
    assert kernels.fused_inference(x) is None  # autograd is recording
    with torch.no_grad():
        assert kernels.fused_inference(x.double()) is None
        assert kernels.fused_inference(x) is OPS


def test_switch_turns_the_kernels_off() -> None:
    code = "from polaris_planner import kernels; print(kernels.cpu_kernels() is None)"
    env = dict(os.environ, **{kernels.SWITCH: "0"})
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "True"


def test_a_failed_build_falls_back_with_a_warning(tmp_path, monkeypatch, caplog) -> None:
    broken = tmp_path / "cpu_kernels.cpp"
    broken.write_text("#error this source does not compile\n")
    monkeypatch.setattr(kernels, "SOURCE", broken)
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "build"))
    path_before = os.environ.get("PATH")
    with caplog.at_level(logging.WARNING, logger="polaris_planner.kernels"):
        assert kernels.cpu_kernels.__wrapped__() is None
    assert "fused CPU kernels unavailable" in caplog.text
    assert os.environ.get("PATH") == path_before


@needs_kernels
def test_gelu_matches_torch_and_keeps_autograd() -> None:
    x = torch.linspace(-12.0, 12.0, 3003).view(3, 1001)[:, ::2]  # tails, zero and a strided view
    with torch.inference_mode():
        got = kernels.gelu(x)
    torch.testing.assert_close(got, F.gelu(x), rtol=1e-5, atol=1e-6)
    leaf = x.clone().requires_grad_(True)
    kernels.gelu(leaf).sum().backward()  # with a gradient recorded it is F.gelu itself
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()


@pytest.mark.parametrize(
    "rows, in_dim",
    [
        (6, 128),  # F.linear
        (kernels.ONEDNN_MIN_MACS // (128 * 256) + 3, 128),  # oneDNN: enough multiply-adds
        (kernels.ONEDNN_MIN_MACS // (128 * 256) + 3, kernels.NARROW_MAX_IN + 1),  # oneDNN: a large output
        (kernels.ONEDNN_MIN_OUTPUTS // 256 + 3, 5),  # the kernels' narrow-input loop
        (1, 1),
    ],
)
@pytest.mark.parametrize("apply_gelu", [False, True])
def test_inference_linear_matches_linear(rows: int, in_dim: int, apply_gelu: bool) -> None:
    """Small products are F.linear itself; large ones (by multiply-adds or by output size) oneDNN's
    where PyTorch has it, those over a few input features the kernels' own; the results agree."""
    g = torch.Generator().manual_seed(4)
    x, weight, bias = (torch.randn(shape, generator=g) for shape in ((1, rows, in_dim), (256, in_dim), (256,)))
    expected = F.linear(x, weight, bias)
    expected = F.gelu(expected) if apply_gelu else expected
    with torch.inference_mode():
        got = kernels.inference_linear(x, weight, bias, apply_gelu=apply_gelu)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-4)


@needs_kernels
def test_narrow_linear_refuses_mismatched_shapes() -> None:
    x, weight, bias = torch.randn(3, 5), torch.randn(8, 4), torch.randn(8)
    with pytest.raises(RuntimeError, match="weight must be"):
        OPS.narrow_linear(x, weight, bias, False)
    with pytest.raises(RuntimeError, match="bias must have"):
        OPS.narrow_linear(x, torch.randn(8, 5), bias[:7].contiguous(), False)


@needs_kernels
def test_pointnet_inference_matches_training_path() -> None:
    torch.manual_seed(1)
    net = PointNet(6, 32, 48, 40).eval()
    points = torch.randn(9, 7, 6)
    valid = torch.rand(9, 7) > 0.3
    valid[0] = False  # an element without any valid point gives 0
    reference = net(points, valid)
    with torch.inference_mode():
        fused = net(points, valid)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)
    assert torch.all(fused[0] == 0)


def test_probing_onednn_leaves_the_global_random_stream_alone() -> None:
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    kernels._onednn_linear.__wrapped__()
    torch.testing.assert_close(torch.rand(3), expected, rtol=0, atol=0)


@needs_kernels
def test_loading_the_kernels_keeps_denormals() -> None:
    """-ffast-math at link time would set flush-to-zero for the whole process; it is a compile flag only."""
    tiny = torch.tensor([1e-39], dtype=torch.float32)  # below float32's smallest normal (1.2e-38)
    assert (tiny * 1.0).item() != 0.0
