"""Dead output heads are found, reported and can be replaced by a copy of a live refinement stage."""

from __future__ import annotations

import logging

import pytest
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from polaris_planner.contract import collate
from polaris_planner.model.polaris import Polaris
from polaris_planner.training.head_health import HeadActivityMonitor, HiddenUnitRecorder, output_head_layers
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig
from tests.synthetic import FEATURES, handful, tiny_model_config


def _network(**overrides) -> Polaris:
    torch.manual_seed(0)
    return Polaris(tiny_model_config(**{"refinement_stages": 2, **overrides})).eval()


def _kill(layer: torch.nn.Linear) -> None:
    """Switch every hidden unit off for any input, as in the collapsed theta head."""
    with torch.no_grad():
        layer.bias.fill_(-1e4)


def _live(model: Polaris) -> dict:
    recorder = HiddenUnitRecorder(output_head_layers(model))
    with torch.no_grad():
        model(collate(handful(8)))
    recorder.close()
    return recorder.live_fractions()


def test_every_output_head_is_watched_by_a_readable_name():
    polar = output_head_layers(_network())
    assert list(polar) == [f"{stage}/{part}" for stage in ("proposal", "refine1", "refine2")
                           for part in ("r", "theta", "score")] + ["agents/future"]
    cartesian = output_head_layers(_network(coordinates="cartesian", relation_coordinates="cartesian"))
    assert "refine2/x" in cartesian and "refine2/y" in cartesian and "refine2/theta" not in cartesian


def test_a_dead_head_has_no_live_units_and_the_others_do():
    model = _network()
    _kill(output_head_layers(model)["refine2/theta"])
    fractions = _live(model)
    assert fractions["refine2/theta"] == 0.0
    assert all(0.0 < fraction <= 1.0 for name, fraction in fractions.items() if name != "refine2/theta")


def test_the_recorder_keeps_the_peak_over_batches_and_stops_after_close():
    model = _network()
    layer = output_head_layers(model)["proposal/theta"]
    recorder = HiddenUnitRecorder({"proposal/theta": layer})
    with torch.no_grad():
        first = layer(torch.ones(2, layer.in_features))
        second = layer(-torch.ones(2, layer.in_features))
    assert torch.equal(recorder.peaks["proposal/theta"], torch.maximum(first.amax(0), second.amax(0)))
    recorder.close()
    with torch.no_grad():
        layer(100 * torch.ones(1, layer.in_features))
    assert torch.equal(recorder.peaks["proposal/theta"], torch.maximum(first.amax(0), second.amax(0)))


def test_validation_logs_live_fractions_and_warns_about_dead_heads(tmp_path, caplog):
    torch.manual_seed(0)  # the other heads' liveness on a random init must not depend on the tests run before
    module = PolarisLightningModule(tiny_model_config(refinement_stages=2), FEATURES, OptimConfig())
    _kill(output_head_layers(module.model)["refine2/theta"])
    monitor = HeadActivityMonitor()
    trainer = pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                         enable_model_summary=False, callbacks=[monitor], default_root_dir=tmp_path)
    loader = DataLoader(handful(8), batch_size=4, collate_fn=collate)
    with caplog.at_level(logging.WARNING, logger="polaris_planner.training.head_health"):
        trainer.validate(module, loader, verbose=False)
    assert monitor.dead_heads == ["refine2/theta"]
    assert "dead output head(s) refine2/theta" in caplog.text and "--reseed-stage" in caplog.text
    assert float(trainer.callback_metrics["val/live_units/refine2/theta"]) == 0.0
    assert float(trainer.callback_metrics["val/live_units/refine1/theta"]) > 0.0
    # The hooks are gone after validation: a training forward pass records nothing.
    assert not any(layer._forward_hooks for layer in output_head_layers(module.model).values())


def test_reseeding_copies_the_stage_before_and_revives_its_head():
    model = _network()
    _kill(output_head_layers(model)["refine2/theta"])
    model.reseed_refinement_stage(2)
    first, second = model.refinements[0].state_dict(), model.refinements[1].state_dict()
    assert first.keys() == second.keys() and all(torch.equal(first[k], second[k]) for k in first)
    assert second["head.coordinate_heads.1.0.bias"].data_ptr() != first["head.coordinate_heads.1.0.bias"].data_ptr()
    assert _live(model)["refine2/theta"] > 0.0


@pytest.mark.parametrize("stages, stage", [(2, 1), (2, 3), (1, 2)])
def test_reseeding_needs_a_stage_before_it(stages, stage):
    with pytest.raises(ValueError, match="must be in 2.."):
        _network(refinement_stages=stages).reseed_refinement_stage(stage)
