"""The fused CPU kernels against the PyTorch code they replace at inference, and their fallbacks."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from polaris_planner import kernels
from polaris_planner.contract import collate, empty_sample
from polaris_planner.model.blocks import mlp
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.mamba import Mamba
from polaris_planner.model.map_encoder import PointNet
from polaris_planner.model.polaris import Polaris
from polaris_planner.model.relative import RelativeTransformer

OPS = kernels.cpu_kernels()
needs_kernels = pytest.mark.skipif(
    OPS is None, reason="the fused CPU kernels could not be built here (see the warning logged by polaris_planner.kernels)"
)
COMPILER = shutil.which(os.environ.get("CXX", "c++"))  # the compiler torch.utils.cpp_extension calls


@pytest.mark.skipif(COMPILER is None, reason="no C++ compiler here: the kernels cannot be built, the PyTorch path runs")
def test_the_kernels_build_wherever_a_compiler_exists():
    """A compile error must fail the suite, not turn the kernel tests into skips."""
    if os.environ.get(kernels.SWITCH, "1").strip().lower() in ("0", "false", "off", "no"):
        pytest.skip(f"{kernels.SWITCH} turns the kernels off in this run")
    assert OPS is not None, f"{COMPILER} exists but the fused CPU kernels did not build: see the warning logged above"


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
    with torch.inference_mode():
        fused = mixer(x, valid)
        fused_at_steps = mixer(x, valid, steps=last)
    torch.testing.assert_close(fused, reference.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fused_at_steps, reference.detach()[torch.arange(6), last], rtol=1e-5, atol=1e-5)
    if masked:
        assert torch.all(fused[~valid] == 0)


@needs_kernels
def test_mamba_mixer_kernel_refuses_bad_input() -> None:
    mixer = Mamba(16, d_state=4)
    x, valid = torch.randn(3, 5, 16), torch.ones(3, 5, dtype=torch.bool)
    weights = mixer._kernel_weights()
    with pytest.raises(RuntimeError, match="valid must be"):
        OPS.mamba_mixer(x, valid.t().contiguous(), None, *weights)
    with pytest.raises(RuntimeError, match="steps must lie"):
        OPS.mamba_mixer(x, valid, torch.tensor([0, 5, 1]), *weights)
    with pytest.raises(RuntimeError, match="in_weight_t must be"):
        OPS.mamba_mixer(x[..., :8].contiguous(), valid, None, *weights)
    with pytest.raises(RuntimeError, match="at least dt_rank"):
        OPS.mamba_mixer(x, valid, None, *weights[:4], weights[4][..., :6].contiguous(), *weights[5:])


def _layer_inputs(batch: int, rows: int, keys: int, dim: int, edge_dim: int, heads: int, update: bool, seed: int = 0):
    """Inputs of `relative_layer_rows_` (weights transposed as it takes them) and the same as plain
    tensors for the reference formulas."""
    g = torch.Generator().manual_seed(seed)

    def randn(*shape: int, scale: float = 1.0) -> torch.Tensor:
        return torch.randn(*shape, generator=g) * scale

    # Wide affine parameters: GELU sees values far into both tails.
    p = dict(edge=randn(batch, rows, keys, edge_dim, scale=2.0), w_memory=randn(dim, edge_dim, scale=0.3),
             key_term=randn(batch, keys, dim), query_term=randn(batch, rows, dim), norm_w=randn(dim, scale=3.0),
             norm_b=randn(dim), q_mem=randn(batch, rows, heads, dim, scale=0.3),
             valid=torch.rand(batch, keys, generator=g) > 0.3)
    if update:
        p.update(w_update=randn(edge_dim, dim, scale=0.3), b_update=randn(edge_dim), update_norm_w=randn(edge_dim) + 0.5,
                 update_norm_b=randn(edge_dim), edge_norm_w=randn(edge_dim) + 0.5, edge_norm_b=randn(edge_dim))
    return p


def _run_layer_rows(p: dict, edge: torch.Tensor, edge_input: torch.Tensor | None = None, embed: tuple = ()):
    update = ((p["w_update"].t().contiguous(), p["b_update"], p["update_norm_w"], p["update_norm_b"], 1e-5,
               p["edge_norm_w"], p["edge_norm_b"], 1e-6) if "w_update" in p else (None, None, None, None, 0.0, None, None, 0.0))
    return OPS.relative_layer_rows_(edge, p["w_memory"].t().contiguous(), p["key_term"], p["query_term"], p["norm_w"],
                                    p["norm_b"], 1e-5, p["q_mem"], p["valid"], *update, edge_input, *embed)


@needs_kernels
@pytest.mark.parametrize(
    "keys, dim, edge_dim, heads, update",
    [
        (7, 64, 64, 8, True),  # 8 heads, D % 32 == 0: the register-blocked attention; 7 keys: a row tail
        (7, 32, 48, 8, False),  # the last layer: no edge update
        (50, 16, 16, 8, True),  # more keys than one product block (48 rows)
        (9, 40, 24, 4, True),  # widths that are not multiples of the tiles, the general attention loop
    ],
)
def test_relative_layer_rows_matches_the_layer_formulas(keys: int, dim: int, edge_dim: int, heads: int,
                                                        update: bool) -> None:
    p = _layer_inputs(3, 3, keys, dim, edge_dim, heads, update, seed=2)
    p["valid"][1, 2:5] = False
    p["valid"][1, 0] = True  # some valid and some invalid keys, in an odd count
    p["valid"][2] = False  # no valid key: zero weights and context
    memory = F.gelu(F.layer_norm(p["edge"] @ p["w_memory"].t() + p["key_term"][:, None] + p["query_term"][:, :, None],
                                 (dim,), p["norm_w"], p["norm_b"], 1e-5))
    scores = torch.einsum("brnd,brhd->brnh", memory, p["q_mem"]).masked_fill(~p["valid"][:, None, :, None], float("-inf"))
    weights = torch.softmax(scores, dim=2).nan_to_num(0.0)
    edge = p["edge"].clone()
    context, weight_sum = _run_layer_rows(p, edge)
    torch.testing.assert_close(context, torch.einsum("brnh,brnd->brhd", weights, memory), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(weight_sum[:2], torch.ones(2, 3, heads, 1), rtol=0, atol=1e-6)
    assert torch.all(weight_sum[2] == 0) and torch.all(context[2] == 0)
    if update:
        hidden = F.gelu(F.layer_norm(memory @ p["w_update"].t() + p["b_update"], (edge_dim,), p["update_norm_w"],
                                     p["update_norm_b"], 1e-5))
        expected = F.layer_norm(p["edge"] + hidden, (edge_dim,), p["edge_norm_w"], p["edge_norm_b"], 1e-6)
        torch.testing.assert_close(edge, expected, rtol=1e-5, atol=2e-5)  # updated in place
    else:
        assert torch.equal(edge, p["edge"])
    # Masked keys do not reach the attention: changing their edges changes no context.
    changed = p["edge"].clone()
    changed[1, :, 2:5] = 1e4
    torch.testing.assert_close(_run_layer_rows(p, changed)[0], context, rtol=0, atol=1e-6)


@needs_kernels
def test_bad_input_is_refused_and_left_unchanged() -> None:
    p = _layer_inputs(2, 3, 7, 32, 32, 8, update=True)
    edge = p["edge"].clone()
    with pytest.raises(RuntimeError, match="float32"):
        _run_layer_rows(dict(p, key_term=p["key_term"].double()), edge)
    with pytest.raises(RuntimeError, match="contiguous"):
        _run_layer_rows(dict(p, key_term=p["key_term"].transpose(1, 2).contiguous().transpose(1, 2)), edge)
    with pytest.raises(RuntimeError, match="key_term must be"):
        _run_layer_rows(dict(p, key_term=p["key_term"][:, :3].contiguous()), edge)
    with pytest.raises(RuntimeError, match="update_bias must have"):
        _run_layer_rows(dict(p, b_update=p["b_update"][:5].contiguous()), edge)
    with pytest.raises(RuntimeError, match="needs all of its"):
        OPS.relative_layer_rows_(edge, p["w_memory"].t().contiguous(), p["key_term"], p["query_term"], p["norm_w"],
                                 p["norm_b"], 1e-5, p["q_mem"], p["valid"], p["w_update"].t().contiguous(), None, None,
                                 None, 1e-5, None, None, 1e-5)
    assert torch.equal(edge, p["edge"])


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
        (6, 128),  # the kernels' few-rows product
        (6, 5),  # F.linear: an input width that the few-rows product does not take
        (kernels.FEW_ROWS_MAX + 1, 128),  # F.linear
        (kernels.ONEDNN_MIN_MACS // (128 * 256) + 3, 128),  # oneDNN: enough multiply-adds
        (kernels.ONEDNN_MIN_OUTPUTS // 256 + 3, 5),  # oneDNN: a large output
        (1, 1),
    ],
)
@pytest.mark.parametrize("apply_gelu", [False, True])
def test_inference_linear_matches_linear(rows: int, in_dim: int, apply_gelu: bool) -> None:
    """Products over a few rows run in the kernels' loop, large ones (by multiply-adds or by output size)
    in oneDNN's where PyTorch has it, the rest in F.linear itself; the results agree."""
    g = torch.Generator().manual_seed(4)
    x, weight, bias = (torch.randn(shape, generator=g) for shape in ((1, rows, in_dim), (256, in_dim), (256,)))
    expected = F.linear(x, weight, bias)
    expected = F.gelu(expected) if apply_gelu else expected
    with torch.inference_mode():
        got = kernels.inference_linear(x, weight, bias, apply_gelu=apply_gelu)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-4)


@needs_kernels
@pytest.mark.parametrize("rows", [1, 2, 5])  # odd counts: the last row is paired with itself
def test_few_rows_linear_matches_linear(rows: int) -> None:
    g = torch.Generator().manual_seed(6)
    x, weight, bias = torch.randn(rows, 48, generator=g), torch.randn(24, 48, generator=g), torch.randn(24, generator=g)
    torch.testing.assert_close(OPS.few_rows_linear(x, weight, bias, False), F.linear(x, weight, bias), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(OPS.few_rows_linear(x, weight, None, True), F.gelu(F.linear(x, weight)), rtol=1e-5, atol=1e-5)
    with pytest.raises(RuntimeError, match="in % 16 == 0"):
        OPS.few_rows_linear(x[:, :40].contiguous(), weight[:, :40].contiguous(), bias, False)


@needs_kernels
@pytest.mark.parametrize("in_dim, hidden", [(5, 128), (3, 40)])
def test_relative_layer_rows_embeds_the_edges_like_the_mlp(in_dim: int, hidden: int) -> None:
    """With the edge inputs and the edge MLP's weights, the kernel computes each row's edges itself:
    the same context and updated edges as when given the MLP's output (more keys than one 48-row
    product block; widths off the tile sizes in the second case)."""
    torch.manual_seed(5)
    p = _layer_inputs(2, 3, 61, 32, 24, 8, update=True, seed=7)
    net = mlp(in_dim, hidden, 24)
    edge_input = torch.randn(2, 3, 61, in_dim) * 3.0
    with torch.no_grad():
        embedded = net(edge_input)
    expected_context, _ = _run_layer_rows(p, embedded)
    edge = torch.empty_like(embedded)
    context, _ = _run_layer_rows(p, edge, edge_input, (net[0].weight.t().contiguous(), net[0].bias,
                                                       net[2].weight.t().contiguous(), net[2].bias))
    torch.testing.assert_close(context, expected_context, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(edge, embedded, rtol=1e-5, atol=2e-5)
    with pytest.raises(RuntimeError, match="needs both layers"):
        _run_layer_rows(p, edge, edge_input, (net[0].weight.t().contiguous(), net[0].bias, None, None))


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
        with torch.inference_mode():
            fused_points, fused_scene = net(points, point_valid), layer(query, None, edges, None)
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
