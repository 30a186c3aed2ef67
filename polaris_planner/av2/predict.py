"""Run a network over an AV2 cache; turn its outputs into challenge predictions and leaderboard metrics.

Single agent: the focal sample's last-stage modes, rotated and shifted back to global coordinates.
Multi agent: every scored actor's own sample gives its modes (see `joint` for how worlds are formed).
Metrics are computed in global coordinates for the multi-agent worlds (actors come from different
frames) and in the focal frame for the single agent (the metrics are invariant to the frame).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Sequence, Tuple

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from polaris_planner.av2.convert import PUBLISHED_METADATA_KEY, build_published_model
from polaris_planner.av2.dataset import Av2Dataset, LoaderConfig, collate_with_meta
from polaris_planner.av2.features import Av2FeatureConfig, Av2SampleMeta
from polaris_planner.av2.joint import joint_worlds
from polaris_planner.av2.metrics import forecast_metrics, multi_agent_metrics
from polaris_planner.av2.submission import ScenarioPrediction
from polaris_planner.checkpoints import CheckpointError, load_checkpoint
from polaris_planner.geometry.polar import from_local_frame
from polaris_planner.kernels.engine import InferenceEngine
from polaris_planner.model.polaris import Polaris


@dataclass
class CentrePrediction:
    """The network's modes for a sample's centre agent, in that sample's frame."""

    meta: Av2SampleMeta
    modes: np.ndarray  # (K, F, 2)
    probabilities: np.ndarray  # (K,)
    target: np.ndarray  # (F, 2) ground truth (zeros where not observed, e.g. the test split)
    target_valid: np.ndarray  # (F,)

    @property
    def is_focal(self) -> bool:
        return self.meta.center_track_id == self.meta.focal_track_id

    def global_modes(self) -> np.ndarray:
        return from_local_frame(self.modes, self.meta.origin)

    def global_target(self) -> np.ndarray:
        return from_local_frame(self.target, self.meta.origin)


@torch.no_grad()
def predict(
    model: torch.nn.Module, dataset: Av2Dataset, loader: LoaderConfig = LoaderConfig(), progress: bool = True,
) -> Iterator[CentrePrediction]:
    """Last-stage modes for every sample of `dataset` (built with_meta=True), in dataset order."""
    if not dataset.with_meta:
        raise ValueError("predict needs an Av2Dataset made with with_meta=True")
    device = next(model.parameters()).device
    engine = InferenceEngine(model)
    was_training = model.training
    model.eval()
    batches = DataLoader(dataset, batch_size=loader.batch_size, shuffle=False, num_workers=loader.num_workers,
                         collate_fn=collate_with_meta)
    try:
        for batch, metas in tqdm(batches, desc="av2 predict", unit="batch", disable=not progress):
            final = engine(batch.to(device)).final
            modes = final.cartesian.float().cpu().numpy()
            probs = final.probabilities.double().cpu().numpy()
            target = batch.target_xy[:, 0].numpy()
            valid = batch.target_valid[:, 0].numpy()
            for i, meta in enumerate(metas):
                yield CentrePrediction(meta, modes[i], probs[i], target[i], valid[i])
    finally:
        model.train(was_training)


def single_agent_predictions(predictions: Iterable[CentrePrediction]) -> List[ScenarioPrediction]:
    """One prediction per scenario for its focal track, global coordinates."""
    out = []
    for p in predictions:
        if p.is_focal:
            out.append(ScenarioPrediction(p.meta.scenario_id, [p.meta.center_track_id],
                                          p.global_modes()[:, None], p.probabilities))
    return out


def _by_scenario(predictions: Iterable[CentrePrediction]) -> Dict[str, List[CentrePrediction]]:
    """Scenario -> its centres' predictions, focal first (the order of the multi-agent tracks)."""
    grouped: Dict[str, List[CentrePrediction]] = defaultdict(list)
    for p in predictions:
        grouped[p.meta.scenario_id].append(p)
    return {s: sorted(group, key=lambda p: not p.is_focal) for s, group in grouped.items()}


def multi_agent_predictions(predictions: Iterable[CentrePrediction]) -> List[ScenarioPrediction]:
    """K joint worlds per scenario over its scored actors (each predicted from its own frame)."""
    out = []
    for scenario_id, group in _by_scenario(predictions).items():
        worlds, probs = joint_worlds([p.global_modes() for p in group], [p.probabilities for p in group])
        out.append(ScenarioPrediction(scenario_id, [p.meta.center_track_id for p in group], worlds, probs))
    return out


def single_agent_metrics(predictions: Sequence[CentrePrediction]) -> Dict[str, float]:
    """minADE/minFDE (k = 1, 6), MR and brier-minFDE over the focal samples with ground truth."""
    focal = [p for p in predictions if p.is_focal and p.target_valid.any()]
    if not focal:
        raise ValueError("no focal sample has ground truth (is this the test split?)")
    return forecast_metrics(
        np.stack([p.modes for p in focal]), np.stack([p.probabilities for p in focal]),
        np.stack([p.target for p in focal]), np.stack([p.target_valid for p in focal]),
    )


def multi_agent_scores(predictions: Sequence[CentrePrediction]) -> Dict[str, float]:
    """avgMinADE/avgMinFDE/actorMR/avgBrierMinFDE over scenarios, worlds as in `multi_agent_predictions`."""
    groups = [g for g in _by_scenario(predictions).values() if all(p.target_valid.any() for p in g)]
    if not groups:
        raise ValueError("no scenario has ground truth for its scored actors (is this the test split?)")
    s, m = len(groups), max(len(g) for g in groups)
    k, f = groups[0][0].modes.shape[:2]
    worlds = np.zeros((s, k, m, f, 2))
    world_p = np.zeros((s, k))
    gt = np.zeros((s, m, f, 2))
    gt_valid = np.zeros((s, m, f), dtype=bool)
    actors = np.zeros((s, m), dtype=bool)
    for i, group in enumerate(groups):
        joint, probs = joint_worlds([p.global_modes() for p in group], [p.probabilities for p in group])
        worlds[i, :, : len(group)] = joint
        world_p[i] = probs
        for j, p in enumerate(group):
            gt[i, j] = p.global_target()
            gt_valid[i, j] = p.target_valid
            actors[i, j] = True
    return multi_agent_metrics(worlds, world_p, gt, actors, gt_valid)


def load_av2_model(path: Path | str, device: str | torch.device = "cpu") -> Tuple[torch.nn.Module, Av2FeatureConfig]:
    """A checkpoint trained on (or converted for) AV2 features -> network in eval mode, its features."""
    checkpoint = load_checkpoint(path)
    if not isinstance(checkpoint.feature_config, Av2FeatureConfig):
        raise CheckpointError(
            f"{path} was trained on {type(checkpoint.feature_config).__name__} inputs, not Argoverse 2 features"
        )
    published = bool(checkpoint.metadata.get(PUBLISHED_METADATA_KEY))
    model = build_published_model(checkpoint.model_config) if published else Polaris(checkpoint.model_config)
    try:
        model.load_state_dict(checkpoint.state_dict, strict=True)
    except RuntimeError as error:
        raise CheckpointError(f"{path}: weights do not fit the recorded network config: {error}") from None
    return model.eval().to(device), checkpoint.feature_config
