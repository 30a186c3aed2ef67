"""Dead output heads: catch a head whose hidden layer has switched off.

Every output of Polaris (r and theta per stage, the mode scores, the other agents' futures) comes from
a Linear -> GELU -> Linear MLP on unnormalised mode features. When every hidden unit's pre-activation
is negative for every input, the head outputs a constant and almost no gradient reaches it, so no
amount of further training brings it back. That happened to the last refinement stage's theta head
(docs/training.md): it kept predicting straight ahead and the averaged metrics hid it. This module
measures, on the validation inputs, which hidden units ever switch on, logs the live fraction per head
(`val/live_units/<head>`) and warns when a head has none left.
"""

from __future__ import annotations

import logging
from typing import Any, Dict, List, Mapping

import pytorch_lightning as pl
import torch
import torch.nn as nn

from polaris_planner.model.polaris import Polaris

logger = logging.getLogger(__name__)

LIVE_UNITS_PREFIX = "val/live_units"


def output_head_layers(model: Polaris) -> Dict[str, nn.Linear]:
    """The hidden (first) Linear of every output MLP, by a readable name such as 'refine2/theta'."""
    coordinates = ("r", "theta") if model.config.coordinates == "polar" else ("x", "y")
    heads = [("proposal", model.decoder.head)]
    heads += [(f"refine{i + 1}", stage.head) for i, stage in enumerate(model.refinements)]
    layers: Dict[str, nn.Linear] = {}
    for stage, head in heads:
        for name, coordinate_head in zip(coordinates, head.coordinate_heads):
            layers[f"{stage}/{name}"] = coordinate_head[0]
        layers[f"{stage}/score"] = head.score[0]
    layers["agents/future"] = model.agent_head.mlp[0]
    return layers


class HiddenUnitRecorder:
    """Forward hooks that keep, per hidden unit of each head, the largest pre-activation seen."""

    def __init__(self, layers: Mapping[str, nn.Linear]) -> None:
        self.peaks: Dict[str, torch.Tensor] = {}
        self._handles = [layer.register_forward_hook(self._hook(name)) for name, layer in layers.items()]

    def _hook(self, name: str):
        def record(module: nn.Module, inputs: Any, output: torch.Tensor) -> None:
            peak = output.detach().reshape(-1, output.shape[-1]).amax(dim=0)
            previous = self.peaks.get(name)
            self.peaks[name] = peak if previous is None else torch.maximum(previous, peak)
        return record

    def live_fractions(self) -> Dict[str, float]:
        """Per head: the fraction of hidden units that were positive for at least one input."""
        return {name: float((peak > 0).float().mean()) for name, peak in self.peaks.items()}

    def close(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []


class HeadActivityMonitor(pl.Callback):
    """During validation, record which hidden units of each output head switch on; log the live
    fraction per head and warn about heads with no live unit (kept in `dead_heads`)."""

    def __init__(self) -> None:
        self.dead_heads: List[str] = []
        self._recorder: HiddenUnitRecorder | None = None

    def on_validation_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._recorder = HiddenUnitRecorder(output_head_layers(pl_module.model))

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._recorder is None:
            return
        fractions = self._recorder.live_fractions()
        self._recorder.close()
        self._recorder = None
        if not fractions:  # no validation batch ran
            return
        for name, fraction in fractions.items():
            pl_module.log(f"{LIVE_UNITS_PREFIX}/{name}", fraction, on_epoch=True, sync_dist=True)
        self.dead_heads = [name for name, fraction in fractions.items() if fraction == 0.0]
        if self.dead_heads:
            logger.warning(
                "dead output head(s) %s: no hidden unit switched on for any validation input, so each outputs a "
                "constant and gets almost no gradient; further training will not revive it. For a refinement "
                "stage, start a new run from these weights with --reseed-stage (docs/training.md)",
                ", ".join(self.dead_heads),
            )
