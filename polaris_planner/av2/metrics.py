"""Argoverse 2 leaderboard metrics: single-agent (re-exported) and multi-agent (multi-world).

Single agent (one focal track per scenario): minADE/minFDE at k = 1 and 6, MR (minFDE > 2 m) and
brier-minFDE live in `polaris_planner.evaluation.metrics` (one implementation for every front door):
the best of the k most probable modes is the one with the lowest endpoint error, minADE is that
mode's ADE, brier-minFDE adds (1 - p)^2 of that mode.

Multi agent (the 'multi-world' challenge): a prediction is K joint worlds, each one trajectory for every
scored actor (tracks SCORED_TRACK and FOCAL_TRACK) with one probability per world. Per scenario the best
world is the one with the lowest mean FDE over its actors (the organisers' definition, for every
multi-world metric alike); then
  avgMinFDE = that mean FDE,  avgMinADE = the mean ADE of the same world,
  avgBrierMinFDE = avgMinFDE + (1 - p_world)^2,
  actorMR = missed actors (FDE > 2 m in the best world) / all scored actors, pooled over the data set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np
import torch

from polaris_planner.evaluation.metrics import ForecastMetricConfig, forecast_errors, forecast_metrics

__all__ = [
    "ForecastMetricConfig",
    "MultiAgentErrors",
    "forecast_errors",
    "forecast_metrics",
    "multi_agent_errors",
    "multi_agent_metrics",
]

MISS_THRESHOLD_M = 2.0


@dataclass
class MultiAgentErrors:
    """Per-scenario results; S scenarios padded to M actors."""

    avg_min_ade: np.ndarray  # (S,)
    avg_min_fde: np.ndarray  # (S,)
    avg_brier_min_fde: np.ndarray  # (S,)
    missed: np.ndarray  # (S, M) bool, actors missed in the best world (False for padding)
    actors: np.ndarray  # (S, M) bool, the scored actors
    best_world: np.ndarray  # (S,) int


def _np(value: np.ndarray | torch.Tensor, dtype=np.float64) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=dtype)


def multi_agent_errors(
    worlds_xy: np.ndarray | torch.Tensor,
    world_probabilities: np.ndarray | torch.Tensor,
    gt_xy: np.ndarray | torch.Tensor,
    actors: np.ndarray | torch.Tensor,
    gt_valid: Optional[np.ndarray | torch.Tensor] = None,
    miss_threshold_m: float = MISS_THRESHOLD_M,
) -> MultiAgentErrors:
    """worlds_xy (S, K, M, F, 2), world_probabilities (S, K) normalised per scenario, gt_xy (S, M, F, 2),
    actors (S, M) bool (scored actors; False pads), gt_valid (S, M, F) optional: an actor's FDE is taken
    at its last valid step and its ADE over its valid steps (scored actors are fully observed in AV2)."""
    pred, gt = _np(worlds_xy), _np(gt_xy)
    probs = _np(world_probabilities)
    actor_mask = _np(actors, bool)
    if pred.ndim != 5 or pred.shape[-1] != 2:
        raise ValueError(f"worlds must be (S, K, M, F, 2), got shape {pred.shape}")
    s, k, m, f, _ = pred.shape
    if gt.shape != (s, m, f, 2):
        raise ValueError(f"ground truth must be (S, M, F, 2) = {(s, m, f, 2)}, got shape {gt.shape}")
    if actor_mask.shape != (s, m):
        raise ValueError(f"actors must be (S, M) = {(s, m)}, got shape {actor_mask.shape}")
    if probs.shape != (s, k):
        raise ValueError(f"world probabilities must be (S, K) = {(s, k)}, got shape {probs.shape}")
    if np.any(probs < 0) or not np.allclose(probs.sum(axis=1), 1.0, atol=1e-6):
        raise ValueError("world probabilities must be non-negative and sum to 1 per scenario")
    valid = np.ones((s, m, f), dtype=bool) if gt_valid is None else _np(gt_valid, bool)
    if valid.shape != (s, m, f):
        raise ValueError(f"gt_valid must be (S, M, F) = {(s, m, f)}, got shape {valid.shape}")
    valid = valid & actor_mask[..., None]
    counted = valid.any(axis=-1)  # actors with at least one observed future step
    if np.any(actor_mask & ~counted):
        raise ValueError("a scored actor has no valid future step; drop it before scoring")
    if np.any(~counted.any(axis=1)):
        raise ValueError("a scenario has no scored actor")

    dist = np.linalg.norm(pred - gt[:, None], axis=-1)  # (S, K, M, F)
    last = f - 1 - np.argmax(valid[..., ::-1], axis=-1)  # (S, M)
    fde = np.take_along_axis(dist, np.broadcast_to(last[:, None, :, None], (s, k, m, 1)), axis=-1)[..., 0]
    steps = valid[:, None].astype(np.float64)
    ade = (dist * steps).sum(-1) / np.maximum(steps.sum(-1), 1.0)  # (S, K, M)
    weights = counted[:, None].astype(np.float64)
    count = weights.sum(-1)
    world_fde = (fde * weights).sum(-1) / count  # (S, K)
    world_ade = (ade * weights).sum(-1) / count
    best = np.argmin(world_fde, axis=1)
    rows = np.arange(s)
    best_fde = world_fde[rows, best]
    return MultiAgentErrors(
        avg_min_ade=world_ade[rows, best],
        avg_min_fde=best_fde,
        avg_brier_min_fde=best_fde + (1.0 - probs[rows, best]) ** 2,
        missed=(fde[rows, best] > miss_threshold_m) & counted,
        actors=counted,
        best_world=best,
    )


def multi_agent_metrics(
    worlds_xy: np.ndarray | torch.Tensor,
    world_probabilities: np.ndarray | torch.Tensor,
    gt_xy: np.ndarray | torch.Tensor,
    actors: np.ndarray | torch.Tensor,
    gt_valid: Optional[np.ndarray | torch.Tensor] = None,
    miss_threshold_m: float = MISS_THRESHOLD_M,
) -> Dict[str, float]:
    """Data-set values avgMinADE{K}, avgMinFDE{K}, actorMR{K}, avgBrierMinFDE{K} (K = worlds per scenario)."""
    errors = multi_agent_errors(worlds_xy, world_probabilities, gt_xy, actors, gt_valid, miss_threshold_m)
    k = int(np.shape(worlds_xy)[1])
    return {
        f"avgMinADE{k}": float(errors.avg_min_ade.mean()),
        f"avgMinFDE{k}": float(errors.avg_min_fde.mean()),
        f"actorMR{k}": float(errors.missed.sum() / errors.actors.sum()),
        f"avgBrierMinFDE{k}": float(errors.avg_brier_min_fde.mean()),
    }
