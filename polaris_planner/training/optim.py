"""Optimiser and learning-rate schedule: AdamW, linear warm-up then cosine decay, gradient clipping.

The schedule is a pure function of the optimiser step, so Lightning, the devkit-free trainer and the
tests share one definition (paper: lr 1e-3, weight decay 1e-2, 10 warm-up epochs of 80).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, List, Sequence, Tuple

import torch
import torch.nn as nn
from torch.optim.lr_scheduler import LambdaLR

# Module types whose weights are decayed, plus attention input projections; everything else (biases,
# norms, embeddings, Mamba's A_log and D) is not: the usual convention for transformers and SSMs.
_DECAYED = (nn.Linear, nn.Conv1d)

# Lightning precisions the CPU trainers are tested with. bf16-mixed runs the forward pass and the objective
# under CPU bfloat16 autocast (matmuls in bfloat16, the Mamba scan and reductions in float32); weights,
# gradients and the optimiser stay float32, so checkpoints are the same either way.
TRAINING_PRECISIONS = ("32-true", "bf16-mixed")


@dataclass
class OptimConfig:
    """Optimiser hyperparameters (paper defaults); step counts come from the trainer."""

    lr: float = 1e-3
    weight_decay: float = 1e-2
    betas: Tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 1000
    total_steps: int = 100_000
    min_lr_ratio: float = 0.0  # final lr as a fraction of lr
    grad_clip_norm: float = 5.0
    # Top-level parts of the network to train (e.g. ("decoder", "refinements", "agent_head")); the rest
    # stays frozen. Empty: train everything. Fine-tuning the heads on a trained scene encoder skips the
    # encoder's backward pass, the bulk of a step's cost.
    trainable: Tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.warmup_steps < 0 or self.total_steps < 1:
            raise ValueError(f"need warmup_steps >= 0 and total_steps >= 1, got {self.warmup_steps}, {self.total_steps}")
        if self.warmup_steps > self.total_steps:
            raise ValueError(f"warmup_steps {self.warmup_steps} exceeds total_steps {self.total_steps}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
        if self.grad_clip_norm <= 0:
            raise ValueError(f"grad_clip_norm must be > 0, got {self.grad_clip_norm}")
        self.trainable = tuple(self.trainable)

    @classmethod
    def from_epochs(cls, epochs: int, warmup_epochs: int, steps_per_epoch: int, **kwargs) -> "OptimConfig":
        """Step counts from an epoch budget (the paper: 80 epochs, 10 of warm-up)."""
        return cls(warmup_steps=warmup_epochs * steps_per_epoch, total_steps=epochs * steps_per_epoch, **kwargs)


def lr_factor(step: int, config: OptimConfig) -> float:
    """Multiplier of the base lr at optimiser step `step` (0-based): linear ramp from 1/warmup to 1 over
    the warm-up, then half a cosine down to min_lr_ratio at total_steps, constant after."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    decay_steps = max(config.total_steps - config.warmup_steps, 1)
    progress = min((step - config.warmup_steps) / decay_steps, 1.0)
    cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
    return config.min_lr_ratio + (1.0 - config.min_lr_ratio) * cosine


def restrict_trainable(model: nn.Module, trainable: Sequence[str]) -> None:
    """Freeze every top-level child of `model` not named in `trainable` (empty: leave all trainable)."""
    if not trainable:
        return
    children = [name for name, _ in model.named_children()]
    unknown = sorted(set(trainable) - set(children))
    if unknown:
        raise ValueError(f"unknown trainable part(s) {', '.join(unknown)}; the network has {', '.join(children)}")
    direct = [name for name, _ in model.named_parameters(recurse=False)]
    if direct:
        raise ValueError(f"{type(model).__name__} has parameters outside its parts ({', '.join(direct)}): "
                         "they cannot be frozen by part")
    for name, child in model.named_children():
        child.requires_grad_(name in trainable)


def parameter_groups(model: nn.Module, weight_decay: float) -> List[dict]:
    """Two AdamW groups: weight matrices of linear, convolution and attention layers decayed, all else not."""
    decayed = {id(m.weight) for m in model.modules() if isinstance(m, _DECAYED)}
    decayed |= {id(m.in_proj_weight) for m in model.modules() if isinstance(m, nn.MultiheadAttention)}
    decay: List[nn.Parameter] = []
    no_decay: List[nn.Parameter] = []
    for param in model.parameters():
        if param.requires_grad:
            (decay if id(param) in decayed else no_decay).append(param)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def build_optimizer(model: nn.Module, config: OptimConfig) -> torch.optim.AdamW:
    return torch.optim.AdamW(parameter_groups(model, config.weight_decay), lr=config.lr, betas=config.betas)


def build_scheduler(optimizer: torch.optim.Optimizer, config: OptimConfig) -> LambdaLR:
    """Per-step scheduler (call `step()` after every optimiser step)."""
    return LambdaLR(optimizer, lambda step: lr_factor(step, config))


def clip_gradients(parameters: Iterable[nn.Parameter], config: OptimConfig) -> torch.Tensor:
    """Clip the global gradient norm to `grad_clip_norm`; returns the norm before clipping (for logging)."""
    return torch.nn.utils.clip_grad_norm_(list(parameters), config.grad_clip_norm)
