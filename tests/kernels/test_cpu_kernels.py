"""The compiled ops of cpu_kernels.cpp against the formulas they compute, and the input they refuse."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from polaris_planner.kernels import engine
from polaris_planner.kernels.engine import EdgeEmbeddingWeights, EdgeUpdateWeights, MemoryWeights, keywords
from polaris_planner.model.blocks import mlp
from polaris_planner.model.mamba import Mamba
from tests.kernels.conftest import OPS, needs_kernels


@needs_kernels
def test_mamba_mixer_kernel_refuses_bad_input() -> None:
    mixer = Mamba(16, d_state=4)
    x, valid = torch.randn(3, 5, 16), torch.ones(3, 5, dtype=torch.bool)
    weights = engine.mixer_weights(mixer)
    narrow = dataclasses.replace(weights, x_weight_t=weights.x_weight_t[..., :6].contiguous())
    with pytest.raises(RuntimeError, match="valid must be"):
        OPS.mamba_mixer(hidden=x, valid=valid.t().contiguous(), steps=None, **keywords(weights))
    with pytest.raises(RuntimeError, match="steps must lie"):
        OPS.mamba_mixer(hidden=x, valid=valid, steps=torch.tensor([0, 5, 1]), **keywords(weights))
    with pytest.raises(RuntimeError, match="in_weight_t must be"):
        OPS.mamba_mixer(hidden=x[..., :8].contiguous(), valid=valid, steps=None, **keywords(weights))
    with pytest.raises(RuntimeError, match="at least dt_rank"):
        OPS.mamba_mixer(hidden=x, valid=valid, steps=None, **keywords(narrow))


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


def _run_layer_rows(p: dict, edge: torch.Tensor, edge_input: torch.Tensor | None = None,
                    embed: EdgeEmbeddingWeights | None = None):
    weights = keywords(MemoryWeights(p["w_memory"].t().contiguous(), p["norm_w"], p["norm_b"], 1e-5))
    if "w_update" in p:
        weights.update(keywords(EdgeUpdateWeights(p["w_update"].t().contiguous(), p["b_update"], p["update_norm_w"],
                                                  p["update_norm_b"], 1e-5, p["edge_norm_w"], p["edge_norm_b"], 1e-6)))
    if embed is not None:
        weights.update(keywords(embed))
    return OPS.relative_layer_rows_(edge=edge, key_term=p["key_term"], query_term=p["query_term"], q_mem=p["q_mem"],
                                    key_valid=p["valid"], edge_input=edge_input, **weights)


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
        OPS.relative_layer_rows_(edge=edge, memory_weight_t=p["w_memory"].t().contiguous(), key_term=p["key_term"],
                                 query_term=p["query_term"], memory_norm_weight=p["norm_w"], memory_norm_bias=p["norm_b"],
                                 memory_eps=1e-5, q_mem=p["q_mem"], key_valid=p["valid"],
                                 update_weight_t=p["w_update"].t().contiguous())
    assert torch.equal(edge, p["edge"])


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
    context, _ = _run_layer_rows(p, edge, edge_input, engine.embedding_weights(net))
    torch.testing.assert_close(context, expected_context, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(edge, embedded, rtol=1e-5, atol=2e-5)
    with pytest.raises(RuntimeError, match="needs both layers"):
        OPS.relative_layer_rows_(edge=edge, key_term=p["key_term"], query_term=p["query_term"], q_mem=p["q_mem"],
                                 key_valid=p["valid"], edge_input=edge_input, embed_weight1_t=net[0].weight.t().contiguous(),
                                 **keywords(MemoryWeights(p["w_memory"].t().contiguous(), p["norm_w"], p["norm_b"], 1e-5)))
