"""Checkpoint round trips and every error case the planner, evaluate and demo report."""

from __future__ import annotations

import pytest
import torch

from polaris_planner import checkpoints as ck
from polaris_planner.contract import CONTRACT_VERSION
from polaris_planner.evaluation.metrics import ForecastMetricConfig, OpenLoopConfig

# Any two dataclasses stand in for the network and feature configs here: the format is generic.
MODEL_CFG = OpenLoopConfig(horizons_s=(2.0, 4.0), miss_thresholds_m=(1.0, 3.0))
FEATURE_CFG = ForecastMetricConfig(ks=(1, 3))


def _weights() -> dict:
    torch.manual_seed(0)
    return {"layer.weight": torch.randn(3, 4), "layer.bias": torch.randn(3), "steps": torch.tensor(7)}


@pytest.mark.parametrize("half", [False, True])
def test_round_trip(tmp_path, half):
    path = ck.save_checkpoint(tmp_path / "a.pt", _weights(), MODEL_CFG, FEATURE_CFG, {"trained_on": "x"}, half)
    loaded = ck.load_checkpoint(path)
    assert loaded.model_config == MODEL_CFG
    assert loaded.feature_config == FEATURE_CFG
    assert loaded.contract_version == CONTRACT_VERSION
    assert loaded.metadata == {"trained_on": "x"}
    for name, tensor in _weights().items():
        assert loaded.state_dict[name].dtype == (torch.float32 if tensor.is_floating_point() else tensor.dtype)
        torch.testing.assert_close(loaded.state_dict[name].to(tensor.dtype), tensor, atol=1e-3 if half else 0, rtol=1e-3 if half else 0)
    stored = torch.load(path, weights_only=True)["weights"]["layer.weight"]
    assert stored.dtype == (torch.float16 if half else torch.float32)


def test_lightning_form_strips_the_module_prefix(tmp_path):
    payload = ck.checkpoint_entries(MODEL_CFG, FEATURE_CFG)
    payload["state_dict"] = {"model.layer.weight": torch.ones(2), "other.x": torch.zeros(1)}
    payload["epoch"] = 3
    torch.save(payload, tmp_path / "last.ckpt")
    loaded = ck.load_checkpoint(tmp_path / "last.ckpt")
    assert list(loaded.state_dict) == ["layer.weight"]


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(ck.CheckpointError, match="not found: .*nothing.pt"):
        ck.load_checkpoint(tmp_path / "nothing.pt")


def test_directory_is_rejected(tmp_path):
    with pytest.raises(ck.CheckpointError, match="not a file"):
        ck.load_checkpoint(tmp_path)


def test_corrupt_file(tmp_path):
    good = ck.save_checkpoint(tmp_path / "good.pt", _weights(), MODEL_CFG, FEATURE_CFG)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(good.read_bytes()[:100])
    with pytest.raises(ck.CheckpointError, match="bad.pt is corrupt"):
        ck.load_checkpoint(bad)
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("hello")
    with pytest.raises(ck.CheckpointError, match="corrupt"):
        ck.load_checkpoint(garbage)


def test_foreign_torch_file(tmp_path):
    torch.save({"state_dict": _weights()}, tmp_path / "foreign.pt")
    with pytest.raises(ck.CheckpointError, match="not a Polaris checkpoint"):
        ck.load_checkpoint(tmp_path / "foreign.pt")


def test_other_contract_version(tmp_path):
    path = ck.save_checkpoint(tmp_path / "old.pt", _weights(), MODEL_CFG, FEATURE_CFG)
    payload = torch.load(path, weights_only=True)
    payload["contract_version"] = CONTRACT_VERSION + 1
    torch.save(payload, path)
    with pytest.raises(ck.CheckpointError, match=f"input-contract version {CONTRACT_VERSION + 1}"):
        ck.load_checkpoint(path)


def test_unknown_config_field_and_class(tmp_path):
    path = ck.save_checkpoint(tmp_path / "cfg.pt", _weights(), MODEL_CFG, FEATURE_CFG)
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["fields"]["new_knob"] = 1
    torch.save(payload, path)
    with pytest.raises(ck.CheckpointError, match="no field.*new_knob"):
        ck.load_checkpoint(path)
    payload["model_config"] = {"class": "polaris_planner.nowhere:Config", "fields": {}}
    torch.save(payload, path)
    with pytest.raises(ck.CheckpointError, match="cannot be imported"):
        ck.load_checkpoint(path)


def test_no_weights(tmp_path):
    torch.save(ck.checkpoint_entries(MODEL_CFG, FEATURE_CFG), tmp_path / "empty.pt")
    with pytest.raises(ck.CheckpointError, match="holds no weights"):
        ck.load_checkpoint(tmp_path / "empty.pt")


def test_export_halves_a_training_checkpoint(tmp_path):
    payload = ck.checkpoint_entries(MODEL_CFG, FEATURE_CFG, {"trained_on": "procedural"})
    payload["state_dict"] = {f"model.{k}": v for k, v in _weights().items()}
    torch.save(payload, tmp_path / "train.ckpt")
    out = ck.export_checkpoint(tmp_path / "train.ckpt", tmp_path / "ship.pt")
    loaded = ck.load_checkpoint(out)
    assert loaded.metadata["trained_on"] == "procedural"
    assert torch.load(out, weights_only=True)["weights_dtype"] == "float16"


def test_network_round_trip_and_mismatched_weights(tmp_path):
    from polaris_planner.contract import collate
    from polaris_planner.model.polaris import Polaris
    from tests.synthetic import handful, tiny_checkpoint, tiny_model_config

    path = tiny_checkpoint(tmp_path / "tiny.pt")
    model, loaded = ck.load_model(path)
    torch.manual_seed(0)
    reference = Polaris(tiny_model_config()).eval()  # tiny_checkpoint saved this very initialisation
    batch = collate(handful(2))
    with torch.no_grad():
        torch.testing.assert_close(model(batch).final.cartesian, reference(batch).final.cartesian)
    other = tiny_model_config(hidden_dim=8)
    ck.save_checkpoint(tmp_path / "bad.pt", loaded.state_dict, other, loaded.feature_config)
    with pytest.raises(ck.CheckpointError, match="bad.pt: weights do not fit the recorded network config"):
        ck.load_model(tmp_path / "bad.pt")
