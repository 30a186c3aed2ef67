"""polaris_planner.kernels: building and loading the compiled ops, the switch, the fallback when they
cannot be built, and the inference products (oneDNN / few-rows / F.linear) and GELU."""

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
from tests.kernels.conftest import OPS, needs_kernels

COMPILER = shutil.which(os.environ.get("CXX", "c++"))  # the compiler torch.utils.cpp_extension calls


@pytest.mark.skipif(COMPILER is None, reason="no C++ compiler here: the kernels cannot be built, the PyTorch path runs")
def test_the_kernels_build_wherever_a_compiler_exists():
    """A compile error must fail the suite, not turn the kernel tests into skips."""
    if os.environ.get(kernels.SWITCH, "1").strip().lower() in ("0", "false", "off", "no"):
        pytest.skip(f"{kernels.SWITCH} turns the kernels off in this run")
    assert OPS is not None, f"{COMPILER} exists but the fused CPU kernels did not build: see the warning logged above"


def test_inference_only_without_gradient_and_for_float32_cpu() -> None:
    x = torch.zeros(2)
    assert not kernels.inference_allowed(x)  # autograd is recording
    with torch.no_grad():
        assert not kernels.inference_allowed(x.double())
        assert kernels.inference_allowed(x)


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
def test_gelu_matches_torch() -> None:
    x = torch.linspace(-12.0, 12.0, 3003).view(3, 1001)[:, ::2]  # tails, zero and a strided view
    with torch.inference_mode():
        got = kernels.inference_gelu(x)
    torch.testing.assert_close(got, F.gelu(x), rtol=1e-5, atol=1e-6)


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
