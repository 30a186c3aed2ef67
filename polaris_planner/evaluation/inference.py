"""Run the network on samples and hand back plain numpy modes (proposal and refined) per sample."""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import numpy as np
import torch

from polaris_planner.contract import PolarisSample, collate
from polaris_planner.kernels.engine import InferenceEngine


@dataclass
class SceneModes:
    """The network's ego output for one sample, ego frame: (K, F, 2) positions, (K,) probabilities."""

    proposal_xy: np.ndarray
    proposal_prob: np.ndarray
    refined_xy: np.ndarray
    refined_prob: np.ndarray


@torch.no_grad()
def predict_modes(model: torch.nn.Module, samples: Sequence[PolarisSample], batch_size: int = 16) -> List[SceneModes]:
    """Proposal (first stage) and refined (last stage) ego modes with probabilities, in sample order."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    engine = InferenceEngine(model)
    out: List[SceneModes] = []
    try:
        for start in range(0, len(samples), batch_size):
            batch = collate(samples[start : start + batch_size]).to(device)
            output = engine(batch)
            first, last = output.stages[0], output.stages[-1]
            tensors = [first.cartesian, first.probabilities, last.cartesian, last.probabilities]
            proposal_xy, proposal_prob, refined_xy, refined_prob = (t.float().cpu().numpy() for t in tensors)
            for i in range(batch.batch_size):
                out.append(SceneModes(proposal_xy[i], proposal_prob[i], refined_xy[i], refined_prob[i]))
    finally:
        model.train(was_training)
    return out

