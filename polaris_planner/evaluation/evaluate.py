"""Open-loop evaluation of Polaris and the two baselines on the same frames of held-out scenarios.

Every method yields, per frame, K ego-frame modes with probabilities (a baseline: one mode, p = 1)
and the headings of its top mode. Polaris is scored on its last stage ("polaris", what the planner
drives) and on its first ("polaris_proposal", to show what the refinement stages add). The same metric
code scores all of them:
- minADE1/minFDE1: the top-scoring mode (what the planner drives); minADE6/minFDE6, MR (2 m, over the
  6 modes) and brier_minFDE (6 modes). A method with fewer modes is scored on the modes it has, so a
  baseline's k=6 numbers equal its k=1 numbers.
- OLS: nuPlan's open-loop score of the top mode per frame, averaged over frames; OLS_scenario
  aggregates frames per scenario first, as the devkit does (see `metrics.open_loop_scores`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm import tqdm

from polaris_planner.evaluation.baselines import LaneGraph, constant_velocity, lane_following_from_snapshot
from polaris_planner.evaluation.frames import Frame, FrameConfig, iter_file_frames
from polaris_planner.evaluation.inference import SceneModes, predict_modes
from polaris_planner.evaluation.markdown import markdown_table
from polaris_planner.evaluation.metrics import (
    ForecastMetricConfig,
    OpenLoopConfig,
    forecast_errors,
    open_loop_errors,
    open_loop_scores,
)
from polaris_planner.features.config import FeatureConfig
from polaris_planner.geometry.paths import path_headings
from polaris_planner.time_sampling import DT

logger = logging.getLogger(__name__)

POLARIS = "polaris"
POLARIS_PROPOSAL = "polaris_proposal"  # the first stage's modes: shows what the refinement stages add
CONSTANT_VELOCITY = "constant_velocity"
LANE_FOLLOWING = "lane_following"
METRIC_KEYS = ("minFDE1", "minFDE6", "minADE1", "minADE6", "MR", "brier_minFDE", "OLS", "OLS_scenario")


@dataclass(frozen=True)
class EvaluationConfig:
    """Frames, batching and metric parameters of one evaluation run."""

    frames: FrameConfig = FrameConfig()
    batch_size: int = 16
    forecast: ForecastMetricConfig = ForecastMetricConfig()
    open_loop: OpenLoopConfig = OpenLoopConfig()


@dataclass
class FramePrediction:
    """One method at one frame: modes (K, F, 2), probabilities (K,), headings of the top mode (F,)."""

    xy: np.ndarray
    prob: np.ndarray
    top_heading: np.ndarray


def baseline_predictions(frames: Sequence[Frame], dt: float = DT) -> Dict[str, List[FramePrediction]]:
    """Constant velocity and lane following at every frame (one lane graph per map)."""
    graphs: Dict[int, LaneGraph] = {}
    out: Dict[str, List[FramePrediction]] = {CONSTANT_VELOCITY: [], LANE_FOLLOWING: []}
    for frame in frames:
        steps = frame.sample.target_xy.shape[1]
        xy, heading = constant_velocity(frame.sample, dt)
        out[CONSTANT_VELOCITY].append(FramePrediction(xy[None], np.ones(1), heading))
        key = id(frame.snapshot.map)
        if key not in graphs:
            graphs[key] = LaneGraph.from_snapshot_map(frame.snapshot.map)
        xy, heading = lane_following_from_snapshot(frame.snapshot, steps, dt, graphs[key])
        out[LANE_FOLLOWING].append(FramePrediction(xy[None], np.ones(1), heading))
    return out


def polaris_predictions(modes: Sequence[SceneModes], stage: str = "refined") -> List[FramePrediction]:
    """The "refined" (last-stage, what the planner drives) or "proposal" (first-stage) modes; the top
    mode's headings follow its path."""
    if stage not in ("refined", "proposal"):
        raise ValueError(f"stage must be 'refined' or 'proposal', got {stage!r}")
    out = []
    for m in modes:
        xy, prob = (m.refined_xy, m.refined_prob) if stage == "refined" else (m.proposal_xy, m.proposal_prob)
        out.append(FramePrediction(xy, prob, path_headings(xy[int(np.argmax(prob))])))
    return out


@dataclass
class MetricAccumulator:
    """Collects every method's predictions with the ground truth of the same frames, then scores."""

    config: EvaluationConfig = field(default_factory=EvaluationConfig)
    groups: List[str] = field(default_factory=list)
    gt_xy: List[np.ndarray] = field(default_factory=list)
    gt_heading: List[np.ndarray] = field(default_factory=list)
    gt_valid: List[np.ndarray] = field(default_factory=list)
    predictions: Dict[str, List[FramePrediction]] = field(default_factory=dict)

    def add(self, frames: Sequence[Frame], predictions: Dict[str, List[FramePrediction]]) -> None:
        """Add frames and, for each method, one prediction per frame (every method every time)."""
        if self.gt_xy and set(predictions) != set(self.predictions):
            raise ValueError(f"methods changed between batches: {sorted(self.predictions)} vs {sorted(predictions)}")
        for method, preds in predictions.items():
            if len(preds) != len(frames):
                raise ValueError(f"{method}: {len(preds)} predictions for {len(frames)} frames")
            self.predictions.setdefault(method, []).extend(preds)
        for frame in frames:
            self.groups.append(frame.scenario_token)
            self.gt_xy.append(frame.sample.target_xy[0].astype(np.float64))
            self.gt_heading.append(frame.sample.target_heading[0].astype(np.float64))
            self.gt_valid.append(frame.sample.target_valid[0].copy())

    @property
    def num_frames(self) -> int:
        return len(self.gt_xy)

    def report(self, num_scenarios: int) -> "EvaluationReport":
        """The summary with methods in a fixed order (Polaris first)."""
        metrics = self.summary()
        order = (POLARIS, POLARIS_PROPOSAL, CONSTANT_VELOCITY, LANE_FOLLOWING)
        ordered = {m: metrics[m] for m in order if m in metrics}
        return EvaluationReport(ordered, num_scenarios, self.num_frames)

    def summary(self) -> Dict[str, Dict[str, float]]:
        """Method -> metric name -> value (see the module docstring)."""
        if not self.gt_xy:
            raise ValueError("nothing to score: no frames were added")
        gt_xy, gt_heading, gt_valid = np.stack(self.gt_xy), np.stack(self.gt_heading), np.stack(self.gt_valid)
        return {method: self._score(preds, gt_xy, gt_heading, gt_valid) for method, preds in self.predictions.items()}

    def _score(self, preds: List[FramePrediction], gt_xy, gt_heading, gt_valid) -> Dict[str, float]:
        xy, prob = _stack_modes(preds)
        num_modes = xy.shape[1]
        cfg = self.config
        top = forecast_errors(xy, prob, gt_xy, 1, gt_valid, cfg.forecast.miss_threshold_m)
        multi = forecast_errors(xy, prob, gt_xy, min(max(cfg.forecast.ks), num_modes), gt_valid,
                                cfg.forecast.miss_threshold_m)
        top_xy = xy[np.arange(len(preds)), top.best_mode]
        top_heading = np.stack([p.top_heading for p in preds])
        errors = open_loop_errors(top_xy, top_heading, gt_xy, gt_heading, cfg.open_loop)
        return {
            "minFDE1": float(top.min_fde.mean()),
            "minFDE6": float(multi.min_fde.mean()),
            "minADE1": float(top.min_ade.mean()),
            "minADE6": float(multi.min_ade.mean()),
            "MR": float(multi.miss.mean()),
            "brier_minFDE": float(multi.brier_min_fde.mean()),
            "OLS": float(open_loop_scores(errors, None, cfg.open_loop)["OLS"].mean()),
            "OLS_scenario": float(open_loop_scores(errors, self.groups, cfg.open_loop)["OLS"].mean()),
        }


def _stack_modes(preds: Sequence[FramePrediction]) -> Tuple[np.ndarray, np.ndarray]:
    """Stack per-frame modes; all frames of one method must have the same mode count."""
    counts = {p.xy.shape[0] for p in preds}
    if len(counts) != 1:
        raise ValueError(f"one method produced different mode counts across frames: {sorted(counts)}")
    return np.stack([p.xy for p in preds]).astype(np.float64), np.stack([p.prob for p in preds]).astype(np.float64)


@dataclass
class EvaluationReport:
    """What `evaluate` prints: metrics per method and how much data they rest on."""

    metrics: Dict[str, Dict[str, float]]
    num_scenarios: int
    num_frames: int

    def as_json(self) -> Dict[str, Dict[str, float]]:
        return self.metrics


def predict_frames(
    frames: Sequence[Frame], model: Optional[torch.nn.Module], batch_size: int
) -> Tuple[Dict[str, List[FramePrediction]], Optional[List[SceneModes]]]:
    """Every method's prediction at every frame, and the network's raw modes (for plots)."""
    predictions = baseline_predictions(frames)
    if model is None:
        return predictions, None
    modes = predict_modes(model, [f.sample for f in frames], batch_size)
    predictions[POLARIS] = polaris_predictions(modes)
    predictions[POLARIS_PROPOSAL] = polaris_predictions(modes, "proposal")
    return predictions, modes


def evaluate_files(
    files: Sequence[Path],
    feature_config: FeatureConfig,
    model: Optional[torch.nn.Module] = None,
    config: EvaluationConfig = EvaluationConfig(),
) -> EvaluationReport:
    """Score the baselines (and Polaris when `model` is given) on every frame of every file."""
    accumulator = MetricAccumulator(config)
    scenarios = 0
    for _, frames in tqdm(iter_file_frames(files, feature_config, config.frames), total=len(files),
                          desc="evaluate", unit="scenario"):
        accumulator.add(frames, predict_frames(frames, model, config.batch_size)[0])
        scenarios += 1
    if not scenarios:
        raise ValueError("no scenario had a frame with a full future; nothing was evaluated")
    return accumulator.report(scenarios)


def format_markdown(metrics: Dict[str, Dict[str, float]]) -> str:
    """The docs' table: one row per method, one column per metric, two decimals."""
    rows = [[method, *(f"{values[k]:.2f}" for k in METRIC_KEYS)] for method, values in metrics.items()]
    return markdown_table(["method", *METRIC_KEYS], rows)


def format_table(metrics: Dict[str, Dict[str, float]]) -> str:
    """A fixed-width table: one row per method, one column per metric."""
    width = max([len("method")] + [len(m) for m in metrics]) + 2
    header = "method".ljust(width) + "".join(k.rjust(14) for k in METRIC_KEYS)
    rows = [header, "-" * len(header)]
    for method, values in metrics.items():
        rows.append(method.ljust(width) + "".join(f"{values[k]:14.3f}" for k in METRIC_KEYS))
    return "\n".join(rows)
