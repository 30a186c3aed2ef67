"""Fused CPU kernels for inference, compiled on first use; the PyTorch code stays the reference.

At the nuPlan size on 2 cores, a forward pass with PyTorch ops spends most of its time on the relative
layers' pair tensors (113 x 113 pairs x 128 channels per layer, streamed through memory by a product
and then by each LayerNorm / GELU / attention step), on the PointNets' per-point tensors, and in Mamba,
whose scan PyTorch runs as five small ops per time step. `cpu_kernels.cpp` computes the pair work
query row by query row, the PointNets element by element and each Mamba mixer sequence by sequence,
products included, so that each block is finished while it is in cache (the scan with its state in
L1); `inference_linear` sends the remaining products to oneDNN or, over a few rows, to the kernels'
own loop. Only the inference engine (`engine.py`) calls them, where no gradient is recorded, on
float32 CPU tensors; the network's modules (`polaris_planner.model`) are plain PyTorch, what training
runs and what the tests compare the engine against. Measured speed: docs/network.md.

The source is compiled by `torch.utils.cpp_extension` (a C++ compiler with OpenMP and `ninja`
are needed: the `ninja` package is a dependency) for this machine's instruction set, once per
machine, into PyTorch's extension cache (`TORCH_EXTENSIONS_DIR`, by default
`~/.cache/torch_extensions`): about 25 s the first time, then a fraction of a second per
process. Where it cannot be built, a warning says why and the PyTorch modules run: results are the same
to float rounding, only slower. `POLARIS_CPU_KERNELS=0` in the environment turns the kernels off.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
from pathlib import Path
from typing import Any, Callable, Optional, Tuple

import torch

logger = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("cpu_kernels.cpp")
SWITCH = "POLARIS_CPU_KERNELS"
# -mrecip (x86 only): reciprocal estimates refined by a Newton step for the divisions in erf and SiLU,
# ~10 % off the row kernels; -ffast-math already permits the rounding it changes.
COMPILE_FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp") + (
    ("-mrecip",) if platform.machine().lower() in ("x86_64", "amd64") else ()
)
LINK_FLAGS = ("-fopenmp",)  # no -ffast-math here: it would link crtfastmath and flush denormals process-wide


def _cpu_signature() -> str:
    """What -march=native depends on: a build for one CPU must not be loaded on another that shares
    the extension cache (a home directory on a cluster)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [line for line in f if line.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() or platform.machine()


def _extension_name() -> str:
    digest = hashlib.sha1()
    for part in (SOURCE.read_bytes(), " ".join(COMPILE_FLAGS + LINK_FLAGS).encode(), _cpu_signature().encode(),
                 torch.__version__.encode()):
        digest.update(part)
    return f"polaris_cpu_{digest.hexdigest()[:12]}"


def _ninja_on_path() -> Optional[str]:
    """Directory holding the `ninja` package's executable, when the environment's bin is not on PATH."""
    try:
        import ninja
    except ImportError:
        return None
    return getattr(ninja, "BIN_DIR", None)


@functools.lru_cache(maxsize=None)
def cpu_kernels() -> Optional[Any]:
    """The compiled ops (`torch.ops.polaris_cpu`), or None when turned off or not buildable here."""
    if os.environ.get(SWITCH, "1").strip().lower() in ("0", "false", "off", "no"):
        logger.info("fused CPU kernels turned off by %s", SWITCH)
        return None
    name = _extension_name()
    path_before = os.environ.get("PATH", "")
    ninja_dir = _ninja_on_path()
    try:
        from torch.utils import cpp_extension

        if ninja_dir and ninja_dir not in path_before.split(os.pathsep):
            os.environ["PATH"] = os.pathsep.join([ninja_dir, path_before])
        logger.info("loading fused CPU kernels %s (compiled on first use on this machine, ~25 s)", name)
        cpp_extension.load(
            name=name,
            sources=[str(SOURCE)],
            extra_cflags=list(COMPILE_FLAGS),
            extra_ldflags=list(LINK_FLAGS),
            is_python_module=False,
            verbose=False,
        )
    except Exception as error:  # no compiler, no ninja, no OpenMP, an unsupported platform
        lines = str(error).strip().splitlines()
        logger.warning(
            "fused CPU kernels unavailable (%s: %s); running the PyTorch implementation, which is slower. "
            "Set %s=0 to skip this attempt.", type(error).__name__, lines[-1] if lines else "", SWITCH,
        )
        return None
    finally:
        if path_before:
            os.environ["PATH"] = path_before
        else:
            os.environ.pop("PATH", None)
    return torch.ops.polaris_cpu


@functools.lru_cache(maxsize=None)
def _onednn_linear() -> Optional[Any]:
    """PyTorch's oneDNN linear (`torch.ops.mkldnn._linear_pointwise`, the op TorchInductor lowers
    linear layers to on CPU), if this build has it and it agrees with F.linear on a probe."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        op = torch.ops.mkldnn._linear_pointwise
        generator = torch.Generator().manual_seed(0)  # the global random stream stays untouched
        probe, weight, bias = (torch.randn(shape, generator=generator) for shape in ((3, 5, 4), (6, 4), (6,)))
        with torch.no_grad():
            plain = op(probe, weight, bias, "none", [], "")
            with_gelu = op(probe, weight, bias, "gelu", [], "none")
            expected = torch.nn.functional.linear(probe, weight, bias)
        if not (torch.allclose(plain, expected, atol=1e-5) and
                torch.allclose(with_gelu, torch.nn.functional.gelu(expected), atol=1e-5)):
            raise RuntimeError("its results differ from F.linear")
    except Exception as error:  # an older or newer PyTorch without this op or signature
        logger.info("oneDNN linear unavailable (%s); inference uses F.linear", error)
        return None
    return op


# When oneDNN's product pays: from ONEDNN_MIN_MACS multiply-adds (rows x in x out), or from
# ONEDNN_MIN_OUTPUTS output values (256 KB), where adding the bias (and GELU) inside the product saves
# F.linear's bias copy (and a separate GELU pass) over an output that no longer sits in cache. Below
# both, its ~20-30 us larger call overhead exceeds what it saves. Measured on this project's 2-core AMD
# machines (time ratio oneDNN / F.linear): 6 x 128 -> 256 2.0, 113 x 128 -> 256 1.14,
# 128 x 128 -> 512 0.99, 693 x 256 -> 128 0.68, 693 x 128 -> 512 0.67, 1600 x 128 -> 512 0.68;
# 6441 x 5 -> 128 with GELU, caches flushed, 0.95.
ONEDNN_MIN_MACS = 8 * 2**20
ONEDNN_MIN_OUTPUTS = 2**16
# Products over at most this many rows (the decoder's and refinements' mode queries) take the kernels'
# `few_rows_linear`, which streams each weight row once instead of packing the weights as a GEMM library
# does. Measured on this project's 2-core AMD machines (time ratio against F.linear, weights in cache /
# after a large product has evicted them): 6 x 128 -> 512 0.64 / 0.61, 6 x 512 -> 128 0.48 / 0.58,
# 6 x 128 -> 128 0.67 / 0.52, 12 x 128 -> 512 1.16 / 0.67, 33 x 128 -> 512 1.29 / 1.0.
FEW_ROWS_MAX = 8


def inference_gelu(x: torch.Tensor) -> torch.Tensor:
    """Exact GELU for inference on CPU: the compiled kernel's where built, which skips the ~10-20 us
    that PyTorch's oneDNN GELU spends setting up each call (most of the network's GELUs act on a few
    hundred values)."""
    kernels = cpu_kernels()
    return torch.nn.functional.gelu(x) if kernels is None else kernels.gelu(x=x.contiguous())


def inference_linear(x: torch.Tensor, weight: torch.Tensor, bias: Optional[torch.Tensor] = None,
                     apply_gelu: bool = False) -> torch.Tensor:
    """F.linear (then exact GELU when `apply_gelu`) for inference on CPU. Products over a few rows run in
    the kernels' `few_rows_linear` (`FEW_ROWS_MAX`); large ones go through oneDNN where available: it ran
    them 30 % faster than MKL's on this project's 2-core machines, the bias is added inside the product
    instead of copied into the output first, and the GELU is applied while the output is still in
    cache. Only for float32 CPU tensors without a gradient to record (`inference_allowed`)."""
    kernels = cpu_kernels()
    in_features, out_features = weight.shape[1], weight.shape[0]
    rows = x.numel() // max(in_features, 1)
    if kernels is not None and rows <= FEW_ROWS_MAX and in_features % 16 == 0 and out_features % 8 == 0:
        bias = None if bias is None else bias.contiguous()
        return kernels.few_rows_linear(x=x.contiguous(), weight=weight.contiguous(), bias=bias, apply_gelu=apply_gelu)
    large = x.numel() * out_features >= ONEDNN_MIN_MACS or rows * out_features >= ONEDNN_MIN_OUTPUTS
    op = _onednn_linear() if large else None
    if op is None:
        out = torch.nn.functional.linear(x, weight, bias)
        return inference_gelu(out) if apply_gelu else out
    x, weight = x.contiguous(), weight.contiguous()
    if apply_gelu:
        return op(x, weight, bias, "gelu", [], "none")
    return op(x, weight, bias, "none", [], "")


_DERIVED_WEIGHTS = "_polaris_kernel_weights"


def derived_weights(module: torch.nn.Module, build: Callable[[], Tuple[Any, ...]]) -> Tuple[Any, ...]:
    """Weights that the kernels take in another form than the module's parameters (transposed, folded),
    built by `build` once and kept on the module until one of its parameters changes: in place (an
    optimiser step, a state-dict load) or by a move to another device or dtype. Rebuilding them on
    every forward cost ~1 ms at the nuPlan size (each 128 x 512 transpose alone ~60 us)."""
    key = tuple((p.data_ptr(), p._version) for p in module.parameters())
    cached = module.__dict__.get(_DERIVED_WEIGHTS)
    if cached is None or cached[0] != key:
        with torch.inference_mode(False), torch.no_grad():
            cached = (key, build())
        module.__dict__[_DERIVED_WEIGHTS] = cached  # not a parameter or buffer: never in a state dict
    return cached[1]


def inference_allowed(*tensors: torch.Tensor) -> bool:
    """Whether the compiled kernels may replace the PyTorch ops on these tensors: no gradient is being
    recorded and all are float32 CPU tensors."""
    if torch.is_grad_enabled():
        return False
    return all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
