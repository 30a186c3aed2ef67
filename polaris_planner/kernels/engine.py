"""CPU inference engine: the network's forward with the compiled kernels in place of its PyTorch ops.

`polaris_planner.model` is plain PyTorch, the definition (and what training runs). This engine holds,
for the module types whose inference the kernels speed up, a function that takes the module (its
parameters) and the module's inputs and returns the module's outputs, computed by `cpu_kernels.cpp`:

    RelativeTransformer  `relative_transformer`: each layer's pair work query row by query row
                         (`relative_layer_rows_`), the first layer embedding its edges on the way;
    Mamba                `mamba_mixer`: the whole mixer one sequence at a time;
    PointNet             `pointnet`: both MLPs and pools element by element;
    nn.Linear, nn.GELU   `linear`, `gelu`: products through `inference_linear`, the kernels' GELU.

`InferenceEngine(model)(inputs)` runs `model(inputs)` with those functions standing in for the
matching modules' forwards; it is the one place inference chooses between them and the plain modules:
the engine functions where the kernels built, the network is on the CPU in float32 and no gradient is
recorded, the plain modules otherwise (`forward_inference(model, inputs)` for a single call). Every engine function also checks its own inputs (float32 CPU, no gradient,
`inference_allowed`) and otherwise runs the module's own forward, so a call that does not qualify (or
a thread that trains the same network meanwhile) gets exactly the PyTorch result.

The arguments of each kernel are grouped in dataclasses whose fields are the kernel's argument names
and passed by keyword. A training kernel (issue 25: a fused forward and backward) is no part of this
engine: it would replace `model.mamba._SelectiveScan`, the autograd Function training runs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from typing import Any, Callable, Dict, List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.kernels import cpu_kernels, derived_weights, inference_allowed, inference_gelu, inference_linear
from polaris_planner.model.map_encoder import PointNet, fill_invalid_with_first_valid
from polaris_planner.model.mamba import Mamba
from polaris_planner.model.relative import RelativeAttentionLayer, RelativeTransformer, row_blocks


def keywords(group: Any) -> Dict[str, Any]:
    """A dataclass's fields as keyword arguments (not `dataclasses.asdict`, which deep-copies tensors)."""
    return {field.name: getattr(group, field.name) for field in dataclasses.fields(group)}


def _stack(tensors: List[Tensor]) -> Tensor:
    """Per-direction tensors stacked in front, [K, ...], contiguous."""
    return torch.stack(tensors).contiguous()


# ---------------------------------------------------------------------------------------------------
# Products and activations
# ---------------------------------------------------------------------------------------------------


def linear(ops: Any, module: nn.Linear, x: Tensor) -> Tensor:
    """`module(x)` through `inference_linear` (oneDNN or the kernels' few-rows product)."""
    if not inference_allowed(x):
        return type(module).forward(module, x)
    return inference_linear(x, module.weight, module.bias)


def gelu(ops: Any, module: nn.GELU, x: Tensor) -> Tensor:
    """`module(x)` (exact GELU) in the kernels' loop."""
    if module.approximate != "none" or not inference_allowed(x):
        return type(module).forward(module, x)
    return ops.gelu(x=x.contiguous())


# ---------------------------------------------------------------------------------------------------
# Relative layers
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MemoryWeights:
    """The pair memory m_ij = GELU(LN(W_e e_ij + key_term_j + query_term_i)): W_e transposed [E, D]
    and the LayerNorm's parameters."""

    memory_weight_t: Tensor
    memory_norm_weight: Tensor
    memory_norm_bias: Tensor
    memory_eps: float


@dataclasses.dataclass(frozen=True)
class EdgeUpdateWeights:
    """The residual edge update e_ij <- LN_e(e_ij + GELU(LN_u(W_u m_ij + b_u))): W_u transposed [D, E],
    b_u, and both LayerNorms' parameters."""

    update_weight_t: Tensor
    update_bias: Tensor
    update_norm_weight: Tensor
    update_norm_bias: Tensor
    update_eps: float
    edge_norm_weight: Tensor
    edge_norm_bias: Tensor
    edge_eps: float


@dataclasses.dataclass(frozen=True)
class EdgeEmbeddingWeights:
    """The edge MLP e_ij = W_2 GELU(W_1 r_ij + b_1) + b_2, weights transposed ([C, H], [H, E])."""

    embed_weight1_t: Tensor
    embed_bias1: Tensor
    embed_weight2_t: Tensor
    embed_bias2: Tensor


def memory_weights(layer: RelativeAttentionLayer) -> Tuple[MemoryWeights, Optional[EdgeUpdateWeights]]:
    norm = layer.proj_memory[1]
    memory = MemoryWeights(layer.proj_memory[0].weight[:, :layer.edge_dim].t().contiguous(), norm.weight,
                           norm.bias, norm.eps)
    if not layer.update_edge:
        return memory, None
    update_norm = layer.proj_edge[1]
    update = EdgeUpdateWeights(layer.proj_edge[0].weight.t().contiguous(), layer.proj_edge[0].bias,
                               update_norm.weight, update_norm.bias, update_norm.eps,
                               layer.norm_edge.weight, layer.norm_edge.bias, layer.norm_edge.eps)
    return memory, update


def embedding_weights(edge_embed: nn.Sequential) -> EdgeEmbeddingWeights:
    first, last = edge_embed[0], edge_embed[2]
    return EdgeEmbeddingWeights(first.weight.t().contiguous(), first.bias, last.weight.t().contiguous(), last.bias)


def relative_transformer(ops: Any, module: RelativeTransformer, query: Tensor, key: Optional[Tensor],
                         edge_input: Tensor, key_valid: Optional[Tensor]) -> Tensor:
    """`module(query, key, edge_input, key_valid)`: the first layer embeds each row's edges inside its
    kernel pass, so the embedded edges reach the memory product from the cache."""
    if not inference_allowed(query, edge_input, *(() if key is None else (key,))):
        return type(module).forward(module, query, key, edge_input, key_valid)
    b, q_len, n, _ = edge_input.shape
    blocks = row_blocks(b, q_len, n)
    edges = [edge_input[:, rows] for rows in blocks]  # embedded by the first layer's pass
    embedding: Optional[EdgeEmbeddingWeights] = derived_weights(
        module.edge_embed, lambda: embedding_weights(module.edge_embed))
    for layer in module.layers:
        query, edges = relative_layer(ops, layer, query, query if key is None else key, edges, blocks, key_valid,
                                      embedding)
        embedding = None
    return query


def relative_layer(
    ops: Any, layer: RelativeAttentionLayer, query: Tensor, key: Tensor, edges: List[Tensor], blocks: List[slice],
    key_valid: Optional[Tensor], embedding: Optional[EdgeEmbeddingWeights] = None,
) -> Tuple[Tensor, List[Tensor]]:
    """`layer(query, key, edges, blocks, key_valid)`, with the pair work in one kernel pass per row block;
    the updated edges are written over the old ones. With `embedding` the blocks are the edge inputs,
    which the pass embeds row by row first. The token-sized steps are those of the layer's forward."""
    b, q_len, d = query.shape
    h, dh = layer.num_heads, d // layer.num_heads
    memory_linear = layer.proj_memory[0]
    e = layer.edge_dim
    key_term = inference_linear(key, memory_linear.weight[:, e:e + d]).contiguous()
    query_term = inference_linear(query, memory_linear.weight[:, e + d:], memory_linear.bias)
    w_q, w_k, w_v = layer.multihead_attn.in_proj_weight.chunk(3, dim=0)
    b_q, _, b_v = layer.multihead_attn.in_proj_bias.chunk(3, dim=0)
    q = inference_linear(query, w_q, b_q).view(b * q_len, h, dh) * (1.0 / math.sqrt(dh))
    q_mem = torch.bmm(q.transpose(0, 1), w_k.view(h, dh, d)).transpose(0, 1).reshape(b, q_len, h, d)
    valid = key_term.new_ones(key_term.shape[:2], dtype=torch.bool) if key_valid is None else key_valid.contiguous()
    memory, update = derived_weights(layer, lambda: memory_weights(layer))
    weights = {**keywords(memory), **(keywords(update) if update is not None else {}),
               **(keywords(embedding) if embedding is not None else {})}
    contexts, weight_sums, out_edges = [], [], []
    for rows, edge in zip(blocks, edges):
        edge_input = None
        if embedding is not None:
            edge_input, edge = edge.contiguous(), edge.new_empty(edge.shape[:-1] + (layer.edge_dim,))
        context, weight_sum = ops.relative_layer_rows_(
            edge=edge, key_term=key_term, query_term=query_term[:, rows].contiguous(),
            q_mem=q_mem[:, rows].contiguous(), key_valid=valid, edge_input=edge_input, **weights,
        )
        contexts.append(context)
        weight_sums.append(weight_sum)
        out_edges.append(edge)
    context = torch.cat(contexts, dim=1).view(b * q_len, h, d).transpose(0, 1)
    values = torch.bmm(context, w_v.view(h, dh, d).transpose(1, 2)).transpose(0, 1).reshape(b, q_len, h, dh)
    values = values + b_v.view(h, dh) * torch.cat(weight_sums, dim=1)
    out_proj = layer.multihead_attn.out_proj
    attended = inference_linear(values.reshape(b, q_len, d), out_proj.weight, out_proj.bias)
    x = layer.norm2(query + layer.dropout(attended))
    hidden = layer.dropout(inference_gelu(inference_linear(x, layer.linear1.weight, layer.linear1.bias)))
    x = layer.norm3(x + layer.dropout(inference_linear(hidden, layer.linear2.weight, layer.linear2.bias)))
    return x, out_edges


# ---------------------------------------------------------------------------------------------------
# Mamba
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MambaMixerWeights:
    """`mamba_mixer`'s weights: transposed and stacked over the scan directions [K, ...]; conv taps
    tap-major [K, W, d]; A = -exp(A_log) transposed [K, N, d]; x_proj's columns padded with zeros to a
    multiple of 16 (keeps its product off the scalar tail)."""

    in_weight_t: Tensor
    in_bias: Optional[Tensor]
    conv_taps: Tensor
    conv_bias: Tensor
    x_weight_t: Tensor
    dt_rank: int
    dt_weight_t: Tensor
    dt_bias: Tensor
    A: Tensor
    D: Tensor
    out_weight_t: Tensor
    out_bias: Optional[Tensor]


def mixer_weights(mixer: Mamba) -> MambaMixerWeights:
    convs, x_projs, dt_projs, a_logs, skips = zip(*mixer.directions())
    x_weight_t = _stack([lin.weight.t() for lin in x_projs])  # [K, d, R + 2N]
    conv_b = [conv.bias if conv.bias is not None else conv.weight.new_zeros(mixer.d_inner) for conv in convs]
    return MambaMixerWeights(
        in_weight_t=mixer.in_proj.weight.t().contiguous(), in_bias=mixer.in_proj.bias,
        conv_taps=_stack([conv.weight.squeeze(1).t() for conv in convs]), conv_bias=_stack(conv_b),
        x_weight_t=F.pad(x_weight_t, (0, -x_weight_t.shape[-1] % 16)).contiguous(), dt_rank=mixer.dt_rank,
        dt_weight_t=_stack([lin.weight.t() for lin in dt_projs]), dt_bias=_stack([lin.bias for lin in dt_projs]),
        A=(-torch.exp(_stack(list(a_logs)))).transpose(1, 2).contiguous(), D=_stack(list(skips)),
        out_weight_t=mixer.out_proj.weight.t().contiguous(), out_bias=mixer.out_proj.bias,
    )


def mamba_mixer(ops: Any, mixer: Mamba, hidden_states: Tensor, valid: Optional[Tensor] = None,
                steps: Optional[Tensor] = None) -> Tensor:
    """`mixer(hidden_states, valid, steps)`: in_proj to out_proj in one pass per sequence, every
    intermediate in cache. Same mathematics and masking as `Mamba.forward`."""
    if not inference_allowed(hidden_states):
        return type(mixer).forward(mixer, hidden_states, valid, steps)
    batch, length, _ = hidden_states.shape
    if valid is None:
        valid = torch.ones(batch, length, dtype=torch.bool)
    steps = None if steps is None else steps.to(torch.long).contiguous()
    weights = derived_weights(mixer, lambda: mixer_weights(mixer))
    return ops.mamba_mixer(hidden=hidden_states.contiguous(), valid=valid.to(torch.bool).contiguous(), steps=steps,
                           **keywords(weights))


# ---------------------------------------------------------------------------------------------------
# PointNet
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PointNetWeights:
    """`pointnet_pool`'s weights, transposed. The first MLP's output layer is folded into the second's
    per-point product, which is linear in it: with g the hidden point features, h = W_o g + b_o and
    W_p h = (W_p W_o) g + W_p b_o, so one product of g with [W_o; W_p W_o] (`w_stack_t`) gives both
    (a quarter fewer multiply-adds per point); `b_element` is the per-element term's bias + W_p b_o."""

    w_in_t: Tensor
    b_in: Tensor
    norm1_weight: Tensor
    norm1_bias: Tensor
    eps1: float
    w_stack_t: Tensor
    b_stack: Tensor
    w_pool_t: Tensor
    b_element: Tensor
    norm2_weight: Tensor
    norm2_bias: Tensor
    eps2: float
    w_out_t: Tensor
    b_out: Tensor


def pointnet_weights(net: PointNet) -> PointNetWeights:
    first_in, first_norm, _, first_out = net.first
    fuse, norm, _, out = net.second
    w_point, w_pooled = fuse.weight[:, : net.pool_dim], fuse.weight[:, net.pool_dim :]
    return PointNetWeights(
        w_in_t=first_in.weight.t().contiguous(), b_in=first_in.bias, norm1_weight=first_norm.weight,
        norm1_bias=first_norm.bias, eps1=first_norm.eps,
        w_stack_t=torch.cat([first_out.weight, w_point @ first_out.weight]).t().contiguous(),
        b_stack=torch.cat([first_out.bias, torch.zeros_like(first_out.bias)]),
        w_pool_t=w_pooled.t().contiguous(), b_element=fuse.bias + F.linear(first_out.bias, w_point),
        norm2_weight=norm.weight, norm2_bias=norm.bias, eps2=norm.eps, w_out_t=out.weight.t().contiguous(),
        b_out=out.bias,
    )


def pointnet(ops: Any, net: PointNet, points: Tensor, valid: Tensor) -> Tensor:
    """`net(points, valid)`, element by element in one kernel pass: no per-point tensor is materialised."""
    points = fill_invalid_with_first_valid(points, valid)
    if not inference_allowed(points):
        return type(net).forward(net, points, valid)
    out = ops.pointnet_pool(points=points.contiguous(), **keywords(derived_weights(net, lambda: pointnet_weights(net))))
    return torch.where(valid.any(dim=1, keepdim=True), out, 0.0)


# ---------------------------------------------------------------------------------------------------
# The engine
# ---------------------------------------------------------------------------------------------------

# Module type -> its engine function (ops, module, *inputs) -> outputs; the first matching type wins.
ENGINE_FUNCTIONS: Tuple[Tuple[type, Callable[..., Any]], ...] = (
    (RelativeTransformer, relative_transformer),
    (Mamba, mamba_mixer),
    (PointNet, pointnet),
    (nn.Linear, linear),
    (nn.GELU, gelu),
)


def engine_function(module: nn.Module) -> Optional[Callable[..., Any]]:
    """The engine function for this module, or None where it runs its own forward."""
    for module_type, function in ENGINE_FUNCTIONS:
        if isinstance(module, module_type):
            return function
    return None


class InferenceEngine:
    """Runs a network for inference, with the engine functions standing in for its modules' forwards
    where they may (see the module docstring): the one place that chooses between them and the plain
    modules. Build it once per network and keep it (what it finds is cached here, nowhere else).

    The forwards are set on the module instances only while at least one call is running (counted
    under a lock: planners in threads share one network), then removed again.
    """

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        ops = cpu_kernels() if _on_cpu_in_float32(model) else None
        self.fused = ops is not None
        self._forwards = [] if ops is None else [
            (module, functools.partial(function, ops, module))
            for module in model.modules() if (function := engine_function(module)) is not None
        ]
        self._lock = threading.Lock()
        self._running = 0

    def __call__(self, *inputs: Any) -> Any:
        """`model(*inputs)`, through the kernels where they built and no gradient is being recorded;
        equal to `model(*inputs)` to float rounding. The kernels take float32, so they run with CPU
        autocast off (bf16-mixed training validates through here in float32)."""
        if not self.fused or torch.is_grad_enabled():
            return self.model(*inputs)
        self._enter()
        try:
            with torch.autocast("cpu", enabled=False):
                return self.model(*inputs)
        finally:
            self._exit()

    def _enter(self) -> None:
        with self._lock:
            if self._running == 0:
                for module, forward in self._forwards:
                    module.__dict__["forward"] = forward
            self._running += 1

    def _exit(self) -> None:
        with self._lock:
            self._running -= 1
            if self._running == 0:
                for module, _ in self._forwards:
                    module.__dict__.pop("forward", None)


def _on_cpu_in_float32(model: nn.Module) -> bool:
    """The kernels take float32 CPU tensors; a network elsewhere (or in another precision) runs as is."""
    return all(p.device.type == "cpu" and p.dtype == torch.float32 for p in model.parameters())


def forward_inference(model: nn.Module, *inputs: Any) -> Any:
    """`InferenceEngine(model)(*inputs)` for one call (a caller that runs the same network often keeps
    its engine); with a gradient to record, `model(*inputs)` without building one."""
    return model(*inputs) if torch.is_grad_enabled() else InferenceEngine(model)(*inputs)
