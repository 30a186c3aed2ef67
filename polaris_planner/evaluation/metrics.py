"""Open-loop trajectory metrics shared by `polaris-planner evaluate`, the Argoverse 2 commands and tests.

Two families:
- Forecasting (Argoverse 2 convention): minADE/minFDE over the k most probable modes, where minADE is
  the ADE of the mode with the lowest endpoint error (not the lowest ADE), miss rate (minFDE > 2 m) and
  brier-minFDE (minFDE + (1 - p)^2, p the probability of that same mode, normalised over the k modes).
- nuPlan's open-loop score (OLS): average/final L2 and heading errors at 3/5/8 s horizons compared at
  1 Hz, each turned into a score by a threshold, weighted, times a miss-rate multiplier.

Everything is numpy (torch tensors are accepted and converted) and per sample first, so callers can
aggregate per data set, per scenario or per scenario type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch

from polaris_planner.geometry.polar import wrap_angle
from polaris_planner.time_sampling import DT


def _np(x: np.ndarray | torch.Tensor, dtype=np.float64) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


# --------------------------------------------------------------------------------------------------
# Forecasting metrics (Argoverse 2 convention)


@dataclass(frozen=True)
class ForecastMetricConfig:
    """Which k to report and the endpoint distance that counts as a miss (Argoverse 2: 2 m)."""

    ks: Tuple[int, ...] = (1, 6)
    miss_threshold_m: float = 2.0


@dataclass
class ForecastErrors:
    """Per-sample errors for one k: arrays of shape (N,)."""

    min_ade: np.ndarray
    min_fde: np.ndarray
    miss: np.ndarray
    brier_min_fde: np.ndarray
    best_mode: np.ndarray  # index into the ORIGINAL mode order


def _displacements(
    pred_xy: np.ndarray, gt_xy: np.ndarray, gt_valid: Optional[np.ndarray]
) -> Tuple[np.ndarray, np.ndarray]:
    """(N, K, F) displacement errors and the (N, F) validity used for them."""
    if pred_xy.ndim != 4 or pred_xy.shape[-1] != 2:
        raise ValueError(f"predictions must be (N, K, F, 2), got shape {pred_xy.shape}")
    n, _, f, _ = pred_xy.shape
    if gt_xy.shape != (n, f, 2):
        raise ValueError(f"ground truth must be (N, F, 2) = {(n, f, 2)}, got shape {gt_xy.shape}")
    valid = np.ones((n, f), dtype=bool) if gt_valid is None else np.asarray(gt_valid, dtype=bool)
    if valid.shape != (n, f):
        raise ValueError(f"ground-truth validity must be (N, F) = {(n, f)}, got shape {valid.shape}")
    empty = np.flatnonzero(~valid.any(axis=1))
    if empty.size:
        raise ValueError(f"samples {empty[:10].tolist()} have no valid future step; drop them before scoring")
    return np.linalg.norm(pred_xy - gt_xy[:, None], axis=-1), valid


def forecast_errors(
    pred_xy: np.ndarray | torch.Tensor,
    probabilities: np.ndarray | torch.Tensor,
    gt_xy: np.ndarray | torch.Tensor,
    k: int,
    gt_valid: Optional[np.ndarray | torch.Tensor] = None,
    miss_threshold_m: float = 2.0,
) -> ForecastErrors:
    """Per-sample minADE_k, minFDE_k, miss and brier-minFDE_k.

    pred_xy (N, K, F, 2), probabilities (N, K) (any non-negative scores; only their order and their
    ratios among the top k matter), gt_xy (N, F, 2), gt_valid (N, F) optional. The top-k modes are the
    k most probable; the best mode is the one with the smallest error at the last valid step; ADE
    averages that mode's errors over the valid steps.
    """
    pred = _np(pred_xy)
    probs = _np(probabilities)
    dist, valid = _displacements(pred, _np(gt_xy), None if gt_valid is None else _np(gt_valid, bool))
    n, num_modes = pred.shape[:2]
    if probs.shape != (n, num_modes):
        raise ValueError(f"probabilities must be (N, K) = {(n, num_modes)}, got shape {probs.shape}")
    if not 1 <= k <= num_modes:
        raise ValueError(f"k must be in [1, {num_modes}], got {k}")
    if np.any(probs < 0) or not np.all(np.isfinite(probs)):
        raise ValueError("probabilities must be finite and non-negative (apply softmax to logits first)")
    top = np.argsort(-probs, axis=1, kind="stable")[:, :k]  # (N, k)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)  # last valid step per sample
    rows = np.arange(n)[:, None]
    fde = dist[rows, top, last[:, None]]  # (N, k)
    ade = (dist[rows, top] * valid[:, None]).sum(-1) / valid.sum(-1)[:, None]
    best = np.argmin(fde, axis=1)
    top_probs = probs[rows, top]
    norm = top_probs.sum(axis=1, keepdims=True)
    top_probs = np.where(norm > 0, top_probs / np.where(norm > 0, norm, 1.0), 1.0 / k)
    idx = np.arange(n)
    min_fde = fde[idx, best]
    return ForecastErrors(
        min_ade=ade[idx, best],
        min_fde=min_fde,
        miss=min_fde > miss_threshold_m,
        brier_min_fde=min_fde + (1.0 - top_probs[idx, best]) ** 2,
        best_mode=top[idx, best],
    )


def forecast_metrics(
    pred_xy: np.ndarray | torch.Tensor,
    probabilities: np.ndarray | torch.Tensor,
    gt_xy: np.ndarray | torch.Tensor,
    gt_valid: Optional[np.ndarray | torch.Tensor] = None,
    config: ForecastMetricConfig = ForecastMetricConfig(),
) -> Dict[str, float]:
    """Data-set means: minADE{k}, minFDE{k}, MR{k}, brier_minFDE{k} for every k in config.ks that the
    predictions have modes for."""
    num_modes = int(pred_xy.shape[1])
    out: Dict[str, float] = {}
    for k in config.ks:
        if k > num_modes:
            continue
        err = forecast_errors(pred_xy, probabilities, gt_xy, k, gt_valid, config.miss_threshold_m)
        out[f"minADE{k}"] = float(err.min_ade.mean())
        out[f"minFDE{k}"] = float(err.min_fde.mean())
        out[f"MR{k}"] = float(err.miss.mean())
        out[f"brier_minFDE{k}"] = float(err.brier_min_fde.mean())
    return out


# --------------------------------------------------------------------------------------------------
# nuPlan open-loop score


@dataclass(frozen=True)
class OpenLoopConfig:
    """The devkit's open-loop metric parameters (see shared/reference/nuplan_metrics.md)."""

    horizons_s: Tuple[float, ...] = (3.0, 5.0, 8.0)
    comparison_hz: float = 1.0
    dt: float = DT  # spacing of the trajectories handed in (10 Hz, first point one dt ahead)
    max_l2_error_m: float = 8.0
    max_heading_error_rad: float = 0.8
    miss_thresholds_m: Tuple[float, ...] = (6.0, 8.0, 16.0)  # one per horizon
    max_miss_rate: float = 0.3
    weight_avg_l2: float = 1.0
    weight_avg_heading: float = 2.0
    weight_final_l2: float = 1.0
    weight_final_heading: float = 2.0

    def __post_init__(self) -> None:
        if len(self.miss_thresholds_m) != len(self.horizons_s):
            raise ValueError("OpenLoopConfig needs one miss threshold per horizon")

    def comparison_indices(self, horizon_s: float) -> np.ndarray:
        """Future-array indices compared for one horizon: t = 1/hz, 2/hz, ..., horizon (t=0 excluded,
        its error is zero by construction)."""
        times = np.arange(1, int(round(horizon_s * self.comparison_hz)) + 1) / self.comparison_hz
        return np.round(times / self.dt).astype(int) - 1


@dataclass
class OpenLoopErrors:
    """Per-frame errors, shape (N, H) for H horizons; a frame is one planning call (one sample)."""

    avg_l2: np.ndarray
    final_l2: np.ndarray
    avg_heading: np.ndarray
    final_heading: np.ndarray
    max_l2: np.ndarray


def open_loop_errors(
    pred_xy: np.ndarray | torch.Tensor,
    pred_heading: np.ndarray | torch.Tensor,
    gt_xy: np.ndarray | torch.Tensor,
    gt_heading: np.ndarray | torch.Tensor,
    config: OpenLoopConfig = OpenLoopConfig(),
) -> OpenLoopErrors:
    """Errors of ONE planned trajectory per frame against the expert: pred/gt xy (N, F, 2), headings
    (N, F), sampled every `config.dt` starting one step after the current time."""
    pred, gt = _np(pred_xy), _np(gt_xy)
    ph, gh = _np(pred_heading), _np(gt_heading)
    if pred.ndim != 3 or pred.shape != gt.shape or pred.shape[-1] != 2:
        raise ValueError(f"planned and expert xy must both be (N, F, 2), got {pred.shape} and {gt.shape}")
    if ph.shape != pred.shape[:2] or gh.shape != pred.shape[:2]:
        raise ValueError(f"headings must be (N, F) = {pred.shape[:2]}, got {ph.shape} and {gh.shape}")
    dist = np.linalg.norm(pred - gt, axis=-1)
    head = np.abs(wrap_angle(ph - gh))
    columns: Dict[str, list] = {"avg_l2": [], "final_l2": [], "avg_heading": [], "final_heading": [], "max_l2": []}
    for horizon in config.horizons_s:
        idx = config.comparison_indices(horizon)
        if idx[-1] >= pred.shape[1]:
            raise ValueError(
                f"trajectories cover {pred.shape[1] * config.dt:.1f} s, the {horizon:.0f} s horizon needs more"
            )
        columns["avg_l2"].append(dist[:, idx].mean(1))
        columns["final_l2"].append(dist[:, idx[-1]])
        columns["avg_heading"].append(head[:, idx].mean(1))
        columns["final_heading"].append(head[:, idx[-1]])
        columns["max_l2"].append(dist[:, idx].max(1))
    return OpenLoopErrors(**{name: np.stack(cols, axis=1) for name, cols in columns.items()})


def open_loop_scores(
    errors: OpenLoopErrors,
    groups: Optional[Sequence[object]] = None,
    config: OpenLoopConfig = OpenLoopConfig(),
) -> Dict[str, np.ndarray]:
    """OLS per group, devkit-style: within a group (a scenario) errors are averaged over frames, then
    over horizons, then thresholded; the miss rate is the fraction of the group's frames whose maximum
    displacement exceeds the horizon's threshold, and the multiplier is 1 only if every horizon's miss
    rate is <= max_miss_rate. `groups=None` makes every frame its own group (the per-sample score).

    Returns arrays of shape (G,) in first-appearance order of the groups: "OLS" and its terms.
    """
    n = errors.avg_l2.shape[0]
    labels = list(range(n)) if groups is None else list(groups)
    if len(labels) != n:
        raise ValueError(f"{len(labels)} group labels for {n} frames")
    order: Dict[object, int] = {}
    ids = np.array([order.setdefault(label, len(order)) for label in labels], dtype=int)
    num_groups = len(order)
    counts = np.bincount(ids, minlength=num_groups).astype(np.float64)

    def group_mean(values: np.ndarray) -> np.ndarray:  # (N, H) -> (G, H)
        sums = np.zeros((num_groups, values.shape[1]))
        np.add.at(sums, ids, values)
        return sums / counts[:, None]

    def score(values: np.ndarray, threshold: float) -> np.ndarray:
        return np.maximum(0.0, 1.0 - group_mean(values).mean(axis=1) / threshold)

    terms = {
        "avg_l2_score": score(errors.avg_l2, config.max_l2_error_m),
        "avg_heading_score": score(errors.avg_heading, config.max_heading_error_rad),
        "final_l2_score": score(errors.final_l2, config.max_l2_error_m),
        "final_heading_score": score(errors.final_heading, config.max_heading_error_rad),
    }
    missed = errors.max_l2 > np.asarray(config.miss_thresholds_m)[None, :]
    miss_rate = group_mean(missed.astype(np.float64))  # (G, H)
    multiplier = np.all(miss_rate <= config.max_miss_rate, axis=1).astype(np.float64)
    weights = (config.weight_avg_l2, config.weight_avg_heading, config.weight_final_l2, config.weight_final_heading)
    weighted = sum(w * t for w, t in zip(weights, terms.values())) / sum(weights)
    return {"OLS": multiplier * weighted, "miss_multiplier": multiplier, **terms}
