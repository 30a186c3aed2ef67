"""Tests for the pure-PyTorch Mamba: exactness against a plain time loop, masking, state-dict
compatibility with mamba_ssm and the Polaris fork, and the hand-written backward."""

from __future__ import annotations

import importlib.util
import math
from typing import Dict, Optional

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.model import mamba
from polaris_planner.model.mamba import Mamba, MambaEncoder, MambaLayer, RMSNorm, _SelectiveScan

D_MODEL, D_STATE = 16, 8


def _perturb(module: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Add noise to every parameter, so that no test passes thanks to D = 1 or identical directions."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return module


def _make(bidirectional: bool, seed: int = 0) -> Mamba:
    torch.manual_seed(seed)
    return _perturb(Mamba(D_MODEL, d_state=D_STATE, bidirectional=bidirectional), seed)


def _inputs(batch: int, length: int, seed: int = 1) -> Tensor:
    return torch.randn(batch, length, D_MODEL, generator=torch.Generator().manual_seed(seed))


def _mask(batch: int, length: int) -> Tensor:
    """Leading, trailing and interior gaps, one fully valid row and one fully invalid row."""
    valid = torch.ones(batch, length, dtype=torch.bool)
    valid[0, :3] = False
    valid[1, -2:] = False
    valid[2, 2:4] = False
    valid[2, 6] = False
    valid[4] = False
    return valid


# ---------------------------------------------------------------------------------------------------
# Straightforward reference: plain loops over time, in whatever dtype the parameters have.
# ---------------------------------------------------------------------------------------------------


def _ref_direction(x: Tensor, valid: Tensor, p: Dict[str, Tensor], sfx: str, d_state: int) -> Tensor:
    """One scan direction on x [B, L, d] (already zero at invalid steps); returns C.h + D*u."""
    batch, length, d_inner = x.shape
    conv_w, conv_b = p[f"conv1d{sfx}.weight"][:, 0], p[f"conv1d{sfx}.bias"]
    width = conv_w.shape[-1]
    A = -torch.exp(p["A_b_log" if sfx else "A_log"])
    D = p[f"D{sfx}"]
    h = x.new_zeros(batch, d_inner, d_state)
    ys = []
    for t in range(length):
        pre = conv_b.expand(batch, d_inner)
        for k in range(width):
            s = t - (width - 1) + k
            if s >= 0:
                pre = pre + conv_w[:, k] * x[:, s]
        u = F.silu(pre)
        x_dbl = u @ p[f"x_proj{sfx}.weight"].t()
        dt_rank = x_dbl.shape[-1] - 2 * d_state
        dt, b, c = x_dbl[:, :dt_rank], x_dbl[:, dt_rank : dt_rank + d_state], x_dbl[:, dt_rank + d_state :]
        delta = F.softplus(dt @ p[f"dt_proj{sfx}.weight"].t() + p[f"dt_proj{sfx}.bias"])
        delta = delta * valid[:, t, None]
        h = torch.exp(delta[:, :, None] * A) * h + delta[:, :, None] * b[:, None, :] * u[:, :, None]
        ys.append((h * c[:, None, :]).sum(-1) + D * u)
    return torch.stack(ys, dim=1)


def _ref_mamba(p: Dict[str, Tensor], hidden: Tensor, valid: Optional[Tensor], d_state: int) -> Tensor:
    """The Polaris fork's rule: out_proj((y_fwd + flip(y_bwd(flip x))) * silu(z)); 0 at invalid steps."""
    if valid is None:
        valid = torch.ones(hidden.shape[:2], dtype=torch.bool)
    vf = valid.to(hidden.dtype)
    x, z = (hidden @ p["in_proj.weight"].t()).chunk(2, dim=-1)
    x = x * vf[..., None]
    y = _ref_direction(x, vf, p, "", d_state)
    if "A_b_log" in p:
        y = y + _ref_direction(x.flip(1), vf.flip(1), p, "_b", d_state).flip(1)
    y = y * F.silu(z) * vf[..., None]
    return y @ p["out_proj.weight"].t()


def _ref_encoder(enc: MambaEncoder, x: Tensor, valid: Tensor) -> Tensor:
    vf = valid.to(x.dtype)[..., None]
    x = x * vf
    for layer in enc.layers:
        p = dict(layer.mixer.named_parameters())
        normed = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-5) * layer.norm.weight
        x = x + _ref_mamba(p, normed, valid, layer.mixer.d_state)
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-5) * enc.norm_f.weight


# ---------------------------------------------------------------------------------------------------
# (a) exactness against the reference
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("length", [1, 9])
def test_matches_sequential_reference(bidirectional: bool, masked: bool, length: int) -> None:
    m = _make(bidirectional)
    x = _inputs(5, length)
    valid = _mask(5, 9)[:, :length] if masked else None
    p64 = {k: v.double() for k, v in m.state_dict().items()}
    expected = _ref_mamba(p64, x.double(), valid, D_STATE)
    got32 = m(x, valid).detach()  # autograd recording: the pure-PyTorch scan
    with torch.no_grad():
        got_inference = m(x, valid)  # the compiled CPU scan where it is available
        got64 = m.double()(x.double(), valid)  # float64 always takes the PyTorch path
    assert got32.shape == got_inference.shape == x.shape
    torch.testing.assert_close(got32.double(), expected, rtol=0, atol=1e-5)
    # Its own float32 rounding order (fused multiply-adds, vector exp): within a few ulp of the above
    # at these output scales (|y| up to ~30).
    torch.testing.assert_close(got_inference.double(), expected, rtol=0, atol=2e-5)
    torch.testing.assert_close(got64, expected, rtol=0, atol=1e-11)


def test_all_valid_mask_equals_no_mask() -> None:
    m = _make(True)
    x = _inputs(3, 7)
    with torch.no_grad():
        torch.testing.assert_close(m(x, torch.ones(3, 7, dtype=torch.bool)), m(x), rtol=0, atol=0)


def test_encoder_matches_reference() -> None:
    torch.manual_seed(0)
    enc = _perturb(MambaEncoder(D_MODEL, num_layers=2, d_state=D_STATE, bidirectional=True)).double()
    x, valid = _inputs(5, 9).double(), _mask(5, 9)
    with torch.no_grad():
        torch.testing.assert_close(enc(x, valid), _ref_encoder(enc, x, valid), rtol=0, atol=1e-11)


# ---------------------------------------------------------------------------------------------------
# (b) masking: leading invalid steps are as if cut off; invalid outputs are 0
# ---------------------------------------------------------------------------------------------------


def _garbage_before(x: Tensor, k: int) -> Tensor:
    """x with huge values at its first k steps: anything leaking would show."""
    x = x.clone()
    x[:, :k] = 1e3 * torch.randn(x.shape[0], k, x.shape[2], generator=torch.Generator().manual_seed(5))
    return x


@pytest.mark.parametrize("bidirectional", [False, True])
def test_leading_invalid_steps_equal_cut_sequence(bidirectional: bool) -> None:
    m, k, length = _make(bidirectional), 4, 11
    x = _garbage_before(_inputs(2, length), k)
    valid = torch.ones(2, length, dtype=torch.bool)
    valid[:, :k] = False
    with torch.no_grad():
        out = m(x, valid)
        cut = m(x[:, k:])
    torch.testing.assert_close(out[:, k:], cut, rtol=0, atol=1e-5)
    assert torch.equal(out[:, :k], torch.zeros_like(out[:, :k]))


@pytest.mark.parametrize("bidirectional", [False, True])
def test_trailing_invalid_steps_equal_cut_sequence(bidirectional: bool) -> None:
    """Matters for the backward direction, which meets the padding first."""
    m, k, length = _make(bidirectional), 3, 10
    x = _garbage_before(_inputs(2, length).flip(1), k).flip(1)
    valid = torch.ones(2, length, dtype=torch.bool)
    valid[:, length - k :] = False
    with torch.no_grad():
        out = m(x, valid)
        cut = m(x[:, : length - k])
    torch.testing.assert_close(out[:, : length - k], cut, rtol=0, atol=1e-5)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_encoder_leading_invalid_steps_equal_cut_sequence(bidirectional: bool) -> None:
    torch.manual_seed(0)
    enc = _perturb(MambaEncoder(D_MODEL, num_layers=3, d_state=D_STATE, bidirectional=bidirectional))
    k, length = 5, 12
    x = _garbage_before(_inputs(3, length), k)
    valid = torch.ones(3, length, dtype=torch.bool)
    valid[:, :k] = False
    with torch.no_grad():
        out = enc(x, valid)
        cut = enc(x[:, k:], torch.ones(3, length - k, dtype=torch.bool))
    torch.testing.assert_close(out[:, k:], cut, rtol=0, atol=1e-5)
    assert torch.equal(out[:, :k], torch.zeros_like(out[:, :k]))


@pytest.mark.parametrize("bidirectional", [False, True])
def test_encoder_output_at_given_steps_equals_the_full_output_there(bidirectional: bool) -> None:
    torch.manual_seed(0)
    enc = _perturb(MambaEncoder(D_MODEL, num_layers=2, d_state=D_STATE, bidirectional=bidirectional))
    x, valid = _inputs(5, 9), _mask(5, 9)
    steps = torch.tensor([8, 0, 5, 3, 2])  # also an invalid step (row 4 has none valid)
    full = enc(x, valid)
    picked = enc(x, valid, steps=steps)
    assert picked.shape == (5, D_MODEL)
    torch.testing.assert_close(picked, full[torch.arange(5), steps], rtol=1e-6, atol=1e-6)


def test_layer_passes_input_through_at_invalid_steps() -> None:
    torch.manual_seed(0)
    layer = MambaLayer(D_MODEL, d_state=D_STATE)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        out = layer(x, valid)
    torch.testing.assert_close(out[~valid], x[~valid], rtol=0, atol=0)


def test_fully_invalid_row_is_zero_and_finite() -> None:
    m = _make(True)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        out = m(x, valid)
    assert torch.isfinite(out).all()
    assert torch.equal(out[4], torch.zeros_like(out[4]))


# ---------------------------------------------------------------------------------------------------
# (c) parameter names, shapes and initialisation as mamba_ssm.Mamba / the Polaris fork
# ---------------------------------------------------------------------------------------------------

# mamba_ssm.Mamba(d_model=128) (d_inner 256, dt_rank 8, d_state 16, d_conv 4), written out by hand.
MAMBA_SSM_128 = {
    "A_log": (256, 16),
    "D": (256,),
    "in_proj.weight": (512, 128),
    "conv1d.weight": (256, 1, 4),
    "conv1d.bias": (256,),
    "x_proj.weight": (40, 256),
    "dt_proj.weight": (256, 8),
    "dt_proj.bias": (256,),
    "out_proj.weight": (128, 256),
}
# Extra backward-direction weights of the fork vendored in LogosRoboticsGroup/Polaris.
POLARIS_BACKWARD_128 = {
    "A_b_log": (256, 16),
    "D_b": (256,),
    "conv1d_b.weight": (256, 1, 4),
    "conv1d_b.bias": (256,),
    "x_proj_b.weight": (40, 256),
    "dt_proj_b.weight": (256, 8),
    "dt_proj_b.bias": (256,),
}


def _shapes(module: torch.nn.Module) -> Dict[str, tuple]:
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


def test_parameter_names_and_shapes_match_mamba_ssm() -> None:
    assert _shapes(Mamba(128)) == MAMBA_SSM_128
    assert _shapes(Mamba(128, bidirectional=True)) == {**MAMBA_SSM_128, **POLARIS_BACKWARD_128}
    assert {k: tuple(v.shape) for k, v in Mamba(128).named_parameters()} == MAMBA_SSM_128


def test_backward_weights_account_for_the_released_parameter_count() -> None:
    """The release has 4,489,763 parameters with (accidentally) bidirectional blocks, 4,435,235 without:
    54,528 = 3 blocks x the backward weights of one."""
    extra = sum(p.numel() for p in Mamba(128, bidirectional=True).parameters()) - sum(
        p.numel() for p in Mamba(128).parameters()
    )
    assert 3 * extra == 4_489_763 - 4_435_235


def test_encoder_names_follow_mamba_ssm_block() -> None:
    names = set(MambaEncoder(128, num_layers=3).state_dict())
    expected = {f"layers.{i}.mixer.{k}" for i in range(3) for k in MAMBA_SSM_128}
    expected |= {f"layers.{i}.norm.weight" for i in range(3)} | {"norm_f.weight"}
    assert names == expected
    assert _shapes(RMSNorm(128)) == {"weight": (128,)}


@pytest.mark.parametrize("bidirectional", [False, True])
def test_strict_state_dict_round_trip(bidirectional: bool) -> None:
    src = _make(bidirectional, seed=3)
    dst = Mamba(D_MODEL, d_state=D_STATE, bidirectional=bidirectional)
    dst.load_state_dict(src.state_dict(), strict=True)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        assert torch.equal(dst(x, valid), src(x, valid))
    with pytest.raises(RuntimeError):
        Mamba(D_MODEL, d_state=D_STATE, bidirectional=not bidirectional).load_state_dict(
            src.state_dict(), strict=True
        )


@pytest.mark.parametrize("suffix", ["", "_b"])
def test_initialisation_recipe(suffix: str) -> None:
    dt_min, dt_max, floor = 0.001, 0.1, 1e-4
    torch.manual_seed(0)
    m = Mamba(128, bidirectional=True, dt_min=dt_min, dt_max=dt_max, dt_init_floor=floor)
    a_log = getattr(m, f"A{suffix}_log")
    torch.testing.assert_close(a_log, torch.log(torch.arange(1.0, 17.0)).expand(256, 16))
    assert torch.equal(getattr(m, f"D{suffix}"), torch.ones(256))
    dt_proj = getattr(m, f"dt_proj{suffix}")
    dt = F.softplus(dt_proj.bias.detach())
    assert dt.min() >= max(dt_min, floor) * (1 - 1e-4) and dt.max() <= dt_max * (1 + 1e-4)
    assert dt.max() / dt.min() > 10  # log-uniform spread, not a constant
    assert dt_proj.weight.abs().max() <= 8**-0.5
    assert getattr(dt_proj.bias, "_no_reinit", False)
    assert m.in_proj.bias is None and m.out_proj.bias is None and m.x_proj.bias is None


# ---------------------------------------------------------------------------------------------------
# (d) against mamba_ssm itself, where it and CUDA exist
# ---------------------------------------------------------------------------------------------------

_HAS_MAMBA_SSM = importlib.util.find_spec("mamba_ssm") is not None
_needs_mamba_ssm_cuda = pytest.mark.skipif(
    not (_HAS_MAMBA_SSM and torch.cuda.is_available()),
    reason="mamba_ssm comparison needs the mamba_ssm package and a CUDA device "
    f"(mamba_ssm importable: {_HAS_MAMBA_SSM}, CUDA available: {torch.cuda.is_available()})",
)


@_needs_mamba_ssm_cuda
def test_state_dict_and_outputs_match_mamba_ssm() -> None:
    from mamba_ssm import Mamba as MambaSSM

    torch.manual_seed(0)
    theirs = MambaSSM(d_model=64).cuda()
    ours = Mamba(64).cuda()
    ours.load_state_dict(theirs.state_dict(), strict=True)
    x = torch.randn(4, 21, 64, device="cuda")
    with torch.no_grad():
        torch.testing.assert_close(ours(x), theirs(x), rtol=1e-4, atol=1e-4)
        _perturb(ours)
        theirs.load_state_dict(ours.state_dict(), strict=True)
        torch.testing.assert_close(ours(x), theirs(x), rtol=1e-4, atol=1e-4)


@_needs_mamba_ssm_cuda
@pytest.mark.parametrize("bidirectional", [False, True])
def test_cuda_masks_like_the_cpu(bidirectional: bool) -> None:
    m = _make(bidirectional)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        cpu = m(x, valid)
        gpu = m.cuda()(x.cuda(), valid.cuda()).cpu()
    torch.testing.assert_close(gpu, cpu, rtol=1e-4, atol=1e-4)


def _fake_selective_scan_fn(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Tensor,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
) -> Tensor:
    """mamba_ssm's selective_scan_fn contract (u, delta [b, d, L]; A [d, N]; B, C [b, N, L]; D [d]),
    restricted to how Mamba calls it: delta already final, no gate."""
    assert z is None and delta_bias is None and not delta_softplus
    assert A.dtype == torch.float32 and D.dtype == torch.float32
    h = u.new_zeros(u.shape[0], u.shape[1], A.shape[1])
    ys = []
    for t in range(u.shape[2]):
        h = torch.exp(delta[:, :, t, None] * A) * h + (delta[:, :, t] * u[:, :, t])[..., None] * B[:, None, :, t]
        ys.append((h * C[:, None, :, t]).sum(-1))
    return torch.stack(ys, dim=-1) + D[:, None] * u


def _fake_causal_conv1d_fn(x: Tensor, weight: Tensor, bias: Optional[Tensor], activation: str) -> Tensor:
    """causal_conv1d_fn's contract: x [b, d, L], weight [d, W], bias [d]."""
    assert activation == "silu"
    width = weight.shape[-1]
    out = F.conv1d(x, weight[:, None, :], bias, padding=width - 1, groups=x.shape[1])[..., : x.shape[-1]]
    return F.silu(out)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_cuda_kernel_path_layouts_on_cpu(bidirectional: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The CUDA branch (layout changes, per-direction kernel calls, pre-masked delta) run on CPU with
    stand-ins that follow the kernels' documented contracts: it must equal the PyTorch scan."""
    m = _make(bidirectional)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        expected = m(x, valid)
        monkeypatch.setattr(mamba, "_kernels_for", lambda _: (_fake_selective_scan_fn, _fake_causal_conv1d_fn))
        got = m(x, valid)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------------------------------
# (e) gradients; (f) no-grad forward == autograd forward, hand-written backward == autograd
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bidirectional", [False, True])
def test_gradients_reach_every_parameter(bidirectional: bool) -> None:
    torch.manual_seed(0)
    enc = MambaEncoder(D_MODEL, num_layers=2, d_state=D_STATE, bidirectional=bidirectional)
    x = _inputs(5, 9).requires_grad_()
    enc(x, _mask(5, 9)).square().sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    assert x.grad is not None and torch.isfinite(x.grad).all()


@pytest.mark.parametrize("bidirectional", [False, True])
def test_no_grad_forward_equals_autograd_forward(bidirectional: bool) -> None:
    m = _make(bidirectional)
    x, valid = _inputs(5, 9), _mask(5, 9)
    with torch.no_grad():
        fast = m(x, valid)
    with torch.inference_mode():
        inference = m(x, valid)
    graph = m(x.requires_grad_(), valid)
    assert graph.requires_grad
    assert torch.equal(inference, fast)
    assert torch.equal(fast, graph.detach())  # the same ops; only the state kept for the backward differs


@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize("one_step_chunks", [False, True])
def test_backward_matches_autograd_through_reference(
    bidirectional: bool, one_step_chunks: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if one_step_chunks:
        monkeypatch.setattr(mamba, "_CHUNK_NUMEL", 1)
    m = _make(bidirectional).double()
    x = _inputs(5, 9).double()
    valid = _mask(5, 9)
    weight = torch.randn(5, 9, D_MODEL, generator=torch.Generator().manual_seed(7), dtype=torch.float64)

    def grads(fn) -> Dict[str, Tensor]:
        m.zero_grad()
        xx = x.clone().requires_grad_()
        (fn(xx) * weight).sum().backward()
        return {"input": xx.grad, **{k: p.grad.clone() for k, p in m.named_parameters()}}

    ours = grads(lambda xx: m(xx, valid))
    ref = grads(lambda xx: _ref_mamba(dict(m.named_parameters()), xx, valid, D_STATE))
    for name in ref:
        torch.testing.assert_close(ours[name], ref[name], rtol=1e-9, atol=1e-10, msg=name)


@pytest.mark.parametrize("chunk_steps", [1, 2, 3, 7])
def test_selective_scan_gradcheck(chunk_steps: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The hand-written backward, through every chunking of the time axis (7 steps: one chunk)."""
    gen = torch.Generator().manual_seed(0)
    length, k, b, d, n = 7, 2, 3, 4, 3
    monkeypatch.setattr(mamba, "_CHUNK_NUMEL", chunk_steps * k * b * n * d)

    def rand(*shape: int) -> Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64)

    u, Bm, Cm = rand(length, k, b, d), rand(length, k, b, n), rand(length, k, b, n)
    delta = rand(length, k, b, d).abs() * 0.5
    delta[1, 0, 0] = 0.0  # a masked step
    A = -rand(k, 1, n, d).abs() * 2
    inputs = tuple(t.requires_grad_() for t in (u, delta, A, Bm, Cm))
    assert torch.autograd.gradcheck(lambda *t: _SelectiveScan.apply(*t, True), inputs)


def test_fp32_gradients_match_fp64() -> None:
    """The fp32 backward is as accurate as the fp32 forward (no cancellation in the adjoint)."""
    m32 = _make(True)
    m64 = _make(True).double()
    x, valid = _inputs(5, 9), _mask(5, 9)
    m32(x, valid).square().sum().backward()
    m64(x.double(), valid).square().sum().backward()
    for (name, p32), p64 in zip(m32.named_parameters(), m64.parameters()):
        scale = p64.grad.abs().max().item()
        assert (p32.grad.double() - p64.grad).abs().max().item() <= 1e-4 * max(scale, 1.0), name


def test_rmsnorm_formula() -> None:
    norm = RMSNorm(D_MODEL, eps=1e-5)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 1.5)
    x = _inputs(2, 3)
    expected = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-5) * norm.weight
    torch.testing.assert_close(norm(x), expected)
    assert math.isclose(norm.eps, 1e-5)
