"""Mamba selective-state-space block that runs anywhere, with masking for padded time steps.

`Mamba` has exactly the parameter names, shapes and initialisation of `mamba_ssm.Mamba`, so state
dicts load strictly both ways; with `bidirectional=True` it adds the backward-direction weights of the
authors' Polaris fork (`A_b_log`, `conv1d_b`, `x_proj_b`, `dt_proj_b`, `D_b`, Vision-Mamba style).
`MambaLayer` / `MambaEncoder` mirror `mamba_ssm`'s pre-norm `Block` stack (`mixer`, `norm`, `norm_f`),
so a Polaris agent encoder maps by renaming `hist_embed_mamba.{i}.` to `layers.{i}.`.

Masking (`valid`, bool [B, L], True = real step):
- the convolution input is zeroed at invalid steps, and the scan step size delta is 0 there, so the
  state is carried unchanged (exp(0 * A) = 1, delta * B * x = 0);
- outputs at invalid steps are exactly 0 (`Mamba`, `MambaEncoder`); `MambaLayer` passes its input
  through unchanged there.
Hence a sequence whose first k steps are invalid gives, at its valid steps, the output of the same
sequence with those k steps cut off; the backward direction treats trailing invalid steps the same way.
Inputs at invalid steps never reach valid outputs, but must be finite for parameter gradients.

The scan is `_SelectiveScan`, an autograd Function (forward and hand-written backward) that runs on any
device; training on the CPU runs it. On CUDA tensors, where `mamba_ssm` (and `causal_conv1d`) are
importable, their differentiable kernels do the scan (and the convolution) behind the same contract,
as `mamba_ssm.Mamba` itself does. A compiled training kernel (a fused forward and backward) would replace it
there, behind the same contract. CPU inference may run the whole mixer in compiled code instead
(`polaris_planner.kernels.engine`), tested against this module.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

ScanFn = Callable[..., Tensor]
ConvFn = Callable[..., Tensor]


@functools.lru_cache(maxsize=1)
def _cuda_kernels() -> Tuple[Optional[ScanFn], Optional[ConvFn]]:
    """(selective_scan_fn, causal_conv1d_fn) or None each; imported lazily, only once CUDA is in use,
    because importing mamba_ssm pulls in triton and fails on machines built without its extension."""
    try:
        from mamba_ssm.ops.selective_scan_interface import selective_scan_fn
    except Exception:  # not installed, or installed without its compiled CUDA extension
        selective_scan_fn = None
    try:
        from causal_conv1d import causal_conv1d_fn
    except Exception:
        causal_conv1d_fn = None
    return selective_scan_fn, causal_conv1d_fn


def _kernels_for(x: Tensor) -> Tuple[Optional[ScanFn], Optional[ConvFn]]:
    """The library kernels to use for tensors like x: only CUDA tensors have any."""
    return _cuda_kernels() if x.is_cuda else (None, None)


def _stack_directions(tensors: Sequence[Tensor]) -> Tensor:
    """torch.stack over the scan directions: [K, ...]; for the usual single direction a view, not a copy."""
    return tensors[0].unsqueeze(0) if len(tensors) == 1 else torch.stack(list(tensors))


def _causal_conv_silu(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """silu(depthwise causal conv) along dim 1 of x [K, L, B, d], weight [K, d, W], bias [K, d].

    W shifted multiply-adds into one buffer: cheaper than nn.Conv1d here, which needs [B, d, L] copies.
    The in-place adds touch only this function's own fresh buffer, which no autograd node has saved.
    """
    length, width = x.shape[1], weight.shape[-1]
    taps = weight.unsqueeze(1).unsqueeze(1)  # [K, 1, 1, d, W]
    if bias is None:
        out = x * taps[..., width - 1]
    else:
        out = torch.addcmul(bias.unsqueeze(1).unsqueeze(1), x, taps[..., width - 1])
    for shift in range(1, min(width, length)):
        out[:, shift:].addcmul_(x[:, :-shift], taps[..., width - 1 - shift])
    return F.silu(out)


# Elements per time chunk of the scan's backward buffers: small enough to be reused while still in cache
# and to keep the backward's memory far below the L x B x d x N of all states.
_CHUNK_NUMEL = 1 << 20


class _SelectiveScan(torch.autograd.Function):
    """Time-major selective scan without the D term; what training runs.

    u, delta [L, K, B, d]; A [K, 1, N, d]; Bm, Cm [L, K, B, N] -> y [L, K, B, d] with
    h_t = exp(delta_t A) h_{t-1} + delta_t u_t B_t (h_{-1} = 0) and y_t = C_t . h_t.

    States are laid out [K, B, N, d] (channels innermost), so the C contraction is a row-vector times
    matrix product per sequence, ~4x faster than with N innermost. The forward walks the steps with
    state-sized buffers only (a few in-place ops per step on data that stays in cache); materialising
    all L states or all exp(delta A) was slower on 2 cores. Like mamba_ssm's kernel it keeps only its
    inputs, plus the state at each chunk boundary when a gradient is needed. The backward goes through
    the chunks last to first: it rebuilds the chunk's states from its boundary state, runs the adjoint
    recurrence g_t = C_t dy_t + a_{t+1} g_{t+1} backwards through it, and reduces the chunk's
    gradients with a few vectorised ops, reusing the same chunk buffers.

    Under CPU autocast its inputs are cast to float32 and autocast is off inside (the state accumulates
    over every step, and mamba_ssm's kernels keep it in float32 too), so its `out=` buffers match its
    inputs; without autocast the decorators change nothing.
    """

    @staticmethod
    @torch.amp.custom_fwd(device_type="cpu", cast_inputs=torch.float32)
    def forward(  # type: ignore[override]
        ctx, u: Tensor, delta: Tensor, A: Tensor, Bm: Tensor, Cm: Tensor, for_backward: bool
    ) -> Tensor:
        length = u.shape[0]
        dx = (delta * u).unsqueeze(-2)  # [L, K, B, 1, d]
        b_cols, c_rows = Bm.unsqueeze(-1), Cm.unsqueeze(-2)  # [L, K, B, N, 1], [L, K, B, 1, N]
        y = u.new_empty(dx.shape)
        h = torch.mul(b_cols[0], dx[0])
        h_next, decay = torch.empty_like(h), torch.empty_like(h)
        chunk = max(1, _CHUNK_NUMEL // h.numel())
        # h_{t-1} at each chunk start t > 0, which the backward rebuilds its chunk's states from.
        boundaries = u.new_empty(((length - 1) // chunk if for_backward else 0,) + h.shape)
        torch.matmul(c_rows[0], h, out=y[0])
        for t in range(1, length):
            if for_backward and t % chunk == 0:
                boundaries[t // chunk - 1].copy_(h)
            torch.mul(delta[t].unsqueeze(-2), A, out=decay).exp_()
            torch.mul(b_cols[t], dx[t], out=h_next)
            h_next.addcmul_(decay, h)
            h, h_next = h_next, h
            torch.matmul(c_rows[t], h, out=y[t])
        ctx.chunk = chunk
        ctx.save_for_backward(u, delta, A, Bm, Cm, boundaries)
        return y.squeeze(-2)

    @staticmethod
    @torch.autograd.function.once_differentiable
    @torch.amp.custom_bwd(device_type="cpu")
    def backward(  # type: ignore[override]
        ctx, grad_y: Tensor
    ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor, None]:
        u, delta, A, Bm, Cm, boundaries = ctx.saved_tensors
        length, chunk = u.shape[0], ctx.chunk
        grad_y = grad_y.contiguous()
        dx = delta * u
        grad_dx, grad_delta_via_decay = torch.empty_like(u), torch.empty_like(u)
        grad_B, grad_C = torch.empty_like(Bm), torch.empty_like(Cm)
        grad_A = torch.zeros_like(A)
        step_shape = Bm.shape[1:] + u.shape[-1:]  # [K, B, N, d]
        states, decay, adj = (u.new_empty((min(chunk, length),) + step_shape) for _ in range(3))
        carry = u.new_empty(step_shape)  # a_{t0} g_{t0}, handed to the last step of the previous chunk

        for start in reversed(range(0, length, chunk)):
            stop = min(length, start + chunk)
            n = stop - start
            h_before = boundaries[start // chunk - 1] if start else None  # h_{start-1}
            s, a, g = states[:n], decay[:n], adj[:n]
            torch.mul(delta[start:stop].unsqueeze(-2), A, out=a).exp_()
            torch.mul(Bm[start:stop].unsqueeze(-1), dx[start:stop].unsqueeze(-2), out=s)
            if h_before is not None:
                s[0].addcmul_(a[0], h_before)
            for i in range(1, n):
                s[i].addcmul_(a[i], s[i - 1])
            torch.mul(Cm[start:stop].unsqueeze(-1), grad_y[start:stop].unsqueeze(-2), out=g)
            if stop < length:
                g[n - 1].add_(carry)
            for i in range(n - 2, -1, -1):
                g[i].addcmul_(a[i + 1], g[i + 1])
            if start:
                torch.mul(a[0], g[0], out=carry)

            torch.matmul(s, grad_y[start:stop].unsqueeze(-1), out=grad_C[start:stop].unsqueeze(-1))
            torch.matmul(Bm[start:stop].unsqueeze(-2), g, out=grad_dx[start:stop].unsqueeze(-2))
            torch.matmul(g, dx[start:stop].unsqueeze(-1), out=grad_B[start:stop].unsqueeze(-1))
            # dL/d(delta_t A) = g_t a_t h_{t-1}, built in the decay buffer.
            q = a.mul_(g)
            q[1:].mul_(s[:-1])
            if h_before is None:
                q[0].zero_()
            else:
                q[0].mul_(h_before)
            torch.sum(torch.mul(q, A, out=g), dim=-2, out=grad_delta_via_decay[start:stop])
            # Summed one dim at a time: one sum over the non-adjacent dims (0, 2) is ~10x slower.
            grad_A += q.mul_(delta[start:stop].unsqueeze(-2)).sum(0).sum(1, keepdim=True)

        return grad_dx * delta, torch.addcmul(grad_delta_via_decay, grad_dx, u), grad_A, grad_B, grad_C, None


def _selective_scan(u: Tensor, delta: Tensor, A: Tensor, Bm: Tensor, Cm: Tensor, D: Tensor) -> Tensor:
    """y_t = C_t . h_t + D u_t with h_t = exp(delta_t A) h_{t-1} + delta_t B_t u_t, h_{-1} = 0.

    u, delta [K, L, B, d]; A [K, d, N]; Bm, Cm [K, L, B, N]; D [K, d] -> y [K, L, B, d], run
    time-major so that every step of the recurrence reads contiguous memory. Computed in A's precision,
    at least float32 (under bf16 autocast the projections feeding it are bfloat16, A is float32); for
    inputs already in that precision the casts are no-ops.
    """
    for_backward = torch.is_grad_enabled() and any(t.requires_grad for t in (u, delta, A, Bm, Cm))
    dtype = torch.promote_types(A.dtype, torch.float32)
    u_t = u.transpose(0, 1).to(dtype).contiguous()
    y = _SelectiveScan.apply(
        u_t,
        delta.transpose(0, 1).to(dtype).contiguous(),
        A.transpose(1, 2).unsqueeze(1).to(dtype).contiguous(),
        Bm.transpose(0, 1).to(dtype).contiguous(),
        Cm.transpose(0, 1).to(dtype).contiguous(),
        for_backward,
    )
    return torch.addcmul(y, u_t, D.unsqueeze(1).to(dtype)).transpose(0, 1)


def _selective_scan_cuda(
    scan_fn: ScanFn, u: Tensor, delta: Tensor, A: Tensor, Bm: Tensor, Cm: Tensor, D: Tensor
) -> Tensor:
    """Same contract as `_selective_scan`, one mamba_ssm kernel call per direction (its layout [B, d, L])."""
    outs = []
    for k in range(u.shape[0]):
        out = scan_fn(
            u[k].permute(1, 2, 0).contiguous(),
            delta[k].permute(1, 2, 0).contiguous(),
            A[k].float().contiguous(),
            Bm[k].permute(1, 2, 0).contiguous(),
            Cm[k].permute(1, 2, 0).contiguous(),
            D[k].float(),
            z=None,
            delta_bias=None,
            delta_softplus=False,
        )
        outs.append(out.permute(2, 0, 1))  # [B, d, L] -> [L, B, d]
    return torch.stack(outs)


def _causal_conv_silu_cuda(conv_fn: ConvFn, x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """Same contract as `_causal_conv_silu`, one causal_conv1d kernel call per direction."""
    outs = []
    for k in range(x.shape[0]):
        out = conv_fn(
            x[k].permute(1, 2, 0).contiguous(),
            weight[k].contiguous(),
            None if bias is None else bias[k].contiguous(),
            activation="silu",
        )
        outs.append(out.permute(2, 0, 1))
    return torch.stack(outs)


class Mamba(nn.Module):
    """Selective SSM block with `mamba_ssm.Mamba`'s parameters; `bidirectional` adds the Polaris fork's
    backward direction, combined as in the fork: out_proj((y_fwd + flip(y_bwd(flip(x)))) * silu(z)),
    each y including its own D skip term, with x and z from the one shared in_proj."""

    def __init__(
        self,
        d_model: int,
        d_state: int = 16,
        d_conv: int = 4,
        expand: int = 2,
        dt_rank: int | str = "auto",
        dt_min: float = 0.001,
        dt_max: float = 0.1,
        dt_init_floor: float = 1e-4,
        conv_bias: bool = True,
        bias: bool = False,
        bidirectional: bool = False,
    ) -> None:
        super().__init__()
        self.d_model = d_model
        self.d_state = d_state
        self.d_conv = d_conv
        self.expand = expand
        self.d_inner = int(expand * d_model)
        self.dt_rank = math.ceil(d_model / 16) if dt_rank == "auto" else int(dt_rank)
        self.bidirectional = bidirectional
        dt_range = (dt_min, dt_max, dt_init_floor)

        self.in_proj = nn.Linear(d_model, 2 * self.d_inner, bias=bias)
        self.conv1d, self.x_proj, self.dt_proj = self._direction_modules(conv_bias, dt_range)
        self.A_log = nn.Parameter(self._a_log_init())
        self.D = nn.Parameter(torch.ones(self.d_inner))
        if bidirectional:
            self.A_b_log = nn.Parameter(self._a_log_init())
            self.conv1d_b, self.x_proj_b, self.dt_proj_b = self._direction_modules(conv_bias, dt_range)
            self.D_b = nn.Parameter(torch.ones(self.d_inner))
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=bias)
        for p in (self.A_log, self.D) + ((self.A_b_log, self.D_b) if bidirectional else ()):
            p._no_weight_decay = True  # mamba_ssm's marker, read by optimiser-group builders

    def _direction_modules(
        self, conv_bias: bool, dt_range: Tuple[float, float, float]
    ) -> Tuple[nn.Conv1d, nn.Linear, nn.Linear]:
        """conv1d, x_proj, dt_proj of one scan direction, initialised as mamba_ssm does.

        dt_proj's bias is the inverse softplus of a step size drawn log-uniformly in [dt_min, dt_max]
        (floored), so that softplus(bias) starts in that range; its weight is uniform(+-dt_rank^-0.5).
        The fork leaves dt_proj_b at nn.Linear's default; the same recipe is used for both here.
        """
        dt_min, dt_max, dt_init_floor = dt_range
        conv = nn.Conv1d(
            self.d_inner, self.d_inner, self.d_conv, groups=self.d_inner, padding=self.d_conv - 1, bias=conv_bias
        )
        x_proj = nn.Linear(self.d_inner, self.dt_rank + 2 * self.d_state, bias=False)
        dt_proj = nn.Linear(self.dt_rank, self.d_inner, bias=True)
        std = self.dt_rank**-0.5
        nn.init.uniform_(dt_proj.weight, -std, std)
        log_dt = torch.rand(self.d_inner) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)
        dt = torch.exp(log_dt).clamp(min=dt_init_floor)
        with torch.no_grad():
            dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))
        dt_proj.bias._no_reinit = True  # mamba_ssm's marker: its weight init must keep this bias
        return conv, x_proj, dt_proj

    def _a_log_init(self) -> Tensor:
        """S4D-real initialisation: A = -(1, ..., d_state) for every channel."""
        return torch.log(torch.arange(1, self.d_state + 1, dtype=torch.float32)).repeat(self.d_inner, 1)

    def directions(self) -> List[Tuple[nn.Conv1d, nn.Linear, nn.Linear, Tensor, Tensor]]:
        """(conv1d, x_proj, dt_proj, A_log, D) of each scan direction, forward first."""
        dirs = [(self.conv1d, self.x_proj, self.dt_proj, self.A_log, self.D)]
        if self.bidirectional:
            dirs.append((self.conv1d_b, self.x_proj_b, self.dt_proj_b, self.A_b_log, self.D_b))
        return dirs

    def forward(self, hidden_states: Tensor, valid: Optional[Tensor] = None, steps: Optional[Tensor] = None) -> Tensor:
        """hidden_states [B, L, d_model], valid bool [B, L] or None -> [B, L, d_model] (0 at invalid steps);
        with `steps` (long [B]), only each sequence's output at its step steps[b]: [B, d_model]. The scan
        still runs through every step, but the output projection only for those.

        Works time-major ([L, B, ...]) inside, with the K scan directions stacked in front ([K, L, B, ...],
        the backward one time-reversed), so both directions share every op and the scan loop.
        """
        convs, x_projs, dt_projs, a_logs, skips = zip(*self.directions())
        both = self.bidirectional

        def per_direction(t: Tensor) -> Tensor:
            return torch.stack([t, t.flip(0)]) if both else t.unsqueeze(0)

        invalid = None if valid is None else ~valid.to(torch.bool).transpose(0, 1).unsqueeze(-1)  # [L, B, 1]
        xz = F.linear(hidden_states.transpose(0, 1), self.in_proj.weight, self.in_proj.bias)  # [L, B, 2d]
        x, z = xz.chunk(2, dim=-1)
        if invalid is not None:
            x = x.masked_fill(invalid, 0.0)

        conv_w = _stack_directions([conv.weight.squeeze(1) for conv in convs])  # [K, d, W]
        conv_b = None if self.conv1d.bias is None else _stack_directions([conv.bias for conv in convs])
        scan_fn, conv_fn = _kernels_for(hidden_states)
        if conv_fn is None:
            u = _causal_conv_silu(per_direction(x), conv_w, conv_b)  # [K, L, B, d]
        else:
            u = _causal_conv_silu_cuda(conv_fn, per_direction(x), conv_w, conv_b)

        # x_proj and dt_proj of all directions as batched matmuls over [K, L * B, features].
        n_dir, length, batch, d_inner = u.shape
        x_dbl = torch.bmm(u.reshape(n_dir, -1, d_inner), _stack_directions([lin.weight.t() for lin in x_projs]))
        dt, Bm, Cm = x_dbl.split([self.dt_rank, self.d_state, self.d_state], dim=-1)
        dt_w = _stack_directions([lin.weight.t() for lin in dt_projs])
        dt_b = _stack_directions([lin.bias for lin in dt_projs]).unsqueeze(1)
        delta = F.softplus(torch.baddbmm(dt_b, dt, dt_w)).view(n_dir, length, batch, d_inner)
        if invalid is not None:
            delta = delta.masked_fill(per_direction(invalid), 0.0)
        Bm = Bm.reshape(n_dir, length, batch, self.d_state)
        Cm = Cm.reshape(n_dir, length, batch, self.d_state)
        A = -torch.exp(_stack_directions(a_logs))
        D = _stack_directions(skips)

        if scan_fn is None:
            y = _selective_scan(u, delta, A, Bm, Cm, D)
        else:
            y = _selective_scan_cuda(scan_fn, u, delta, A, Bm, Cm, D)
        y = y[0] + y[1].flip(0) if both else y[0]  # [L, B, d]
        y = y * F.silu(z)
        if invalid is not None:
            y = y.masked_fill(invalid, 0.0)
        if steps is not None:
            return F.linear(_at_steps(y, steps), self.out_proj.weight, self.out_proj.bias)
        return F.linear(y, self.out_proj.weight, self.out_proj.bias).transpose(0, 1).contiguous()


def _at_steps(time_major: Tensor, steps: Tensor) -> Tensor:
    """[L, B, ...] -> [B, ...]: sequence b at its step steps[b]."""
    return time_major[steps, torch.arange(time_major.shape[1], device=time_major.device)]


class RMSNorm(nn.Module):
    """Root-mean-square norm with a learned scale `weight` (no bias), as mamba_ssm's RMSNorm."""

    def __init__(self, d: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(d))

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class MambaLayer(nn.Module):
    """Pre-norm residual block x + mixer(norm(x)); names as mamba_ssm's Block (`norm`, `mixer`).

    At invalid steps the mixer output is 0, so the residual stream there is the input unchanged.
    """

    def __init__(
        self, d_model: int, d_state: int = 16, d_conv: int = 4, expand: int = 2, bidirectional: bool = False
    ) -> None:
        super().__init__()
        self.mixer = Mamba(d_model, d_state=d_state, d_conv=d_conv, expand=expand, bidirectional=bidirectional)
        self.norm = RMSNorm(d_model)

    def forward(self, x: Tensor, valid: Optional[Tensor] = None, steps: Optional[Tensor] = None) -> Tensor:
        """x [B, L, d_model] -> [B, L, d_model], or with `steps` (long [B]) [B, d_model] at those steps."""
        mixed = self.mixer(self.norm(x), valid, steps)
        if steps is None:
            return x + mixed
        return _at_steps(x.transpose(0, 1), steps) + mixed


class MambaEncoder(nn.Module):
    """Stack of `MambaLayer`s and a final RMSNorm (`layers.{i}.*`, `norm_f.weight`).

    The residual stream is zeroed at invalid steps on entry and stays zero (each mixer outputs 0
    there), so outputs at invalid steps are 0 and leading invalid steps change nothing downstream.
    """

    def __init__(
        self,
        d_model: int,
        num_layers: int = 3,
        d_state: int = 16,
        d_conv: int = 4,
        expand: int = 2,
        bidirectional: bool = False,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            MambaLayer(d_model, d_state=d_state, d_conv=d_conv, expand=expand, bidirectional=bidirectional)
            for _ in range(num_layers)
        )
        self.norm_f = RMSNorm(d_model)

    def forward(self, x: Tensor, valid: Optional[Tensor] = None, steps: Optional[Tensor] = None) -> Tensor:
        """x [B, L, d_model], valid bool [B, L] or None -> [B, L, d_model]; with `steps` (long [B]) only
        the output at step steps[b] of each sequence, [B, d_model], which spares the last layer's output
        projection and the final norm at every other step."""
        if valid is not None:
            x = x.masked_fill(~valid.to(torch.bool).unsqueeze(-1), 0.0)
        if steps is not None and not len(self.layers):
            x = _at_steps(x.transpose(0, 1), steps)
        for index, layer in enumerate(self.layers):
            x = layer(x, valid, steps if index == len(self.layers) - 1 else None)
        return self.norm_f(x)
