"""The real scenario end to end: preprocess, forward through a small random network, metrics in the
focal frame against the raw table's ground truth, submission files and ensembling round trips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from polaris_planner.av2.cache import preprocess
from polaris_planner.av2.cli import main
from polaris_planner.av2.features import Av2FeatureConfig
from polaris_planner.av2.submission import read_submission
from polaris_planner.checkpoints import save_checkpoint
from polaris_planner.model.polaris import Polaris

from tests.av2.conftest import tiny_model_config


def _checkpoint(path: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    config = tiny_model_config()
    return save_checkpoint(path, Polaris(config).state_dict(), config, Av2FeatureConfig(), metadata={"trained_on": "nothing"})


def _run(capsys, *argv: str) -> dict:
    assert main(list(argv) + ["--json", "--quiet"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def cache(real_scenario_dir: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("av2") / "cache"
    summary = preprocess(real_scenario_dir.parent, out, centers="scored", progress=False)
    assert summary.scenarios == 1 and summary.samples == 2 and not summary.failures  # focal + 1 scored track
    again = preprocess(real_scenario_dir.parent, out, centers="scored", progress=False)
    assert again.scenarios == 0 and again.skipped == 1  # resumed: nothing to do
    return out


def test_eval_and_submission(cache: Path, real_scenario, tmp_path: Path, capsys):
    ckpt = _checkpoint(tmp_path / "a.pt", seed=0)
    metrics = _run(capsys, "av2", "eval", "--cache", str(cache), "--checkpoint", str(ckpt), "--multi-agent",
                   "--num-workers", "0")
    single, multi = metrics["single_agent"], metrics["multi_agent"]
    assert set(single) >= {"minADE1", "minFDE1", "minADE6", "minFDE6", "MR6", "brier_minFDE6"}
    assert set(multi) == {"avgMinADE6", "avgMinFDE6", "actorMR6", "avgBrierMinFDE6"}
    assert single["minFDE6"] <= single["minFDE1"]

    out = tmp_path / "single.parquet"
    _run(capsys, "av2", "submit", "--cache", str(cache), "--checkpoint", str(ckpt), "--out", str(out), "--num-workers", "0")
    prediction = read_submission(out)[real_scenario.scenario_id]
    assert prediction.track_ids == [real_scenario.focal_track_id]
    assert prediction.probabilities.sum() == pytest.approx(1.0)
    # Global trajectories in the file against the raw table's future of the focal track.
    tracks = real_scenario.tracks
    truth = tracks.position[real_scenario.focal_index, 50:110]
    fde = np.linalg.norm(prediction.trajectories[:, 0, -1] - truth[-1], axis=-1)
    assert fde.min() == pytest.approx(single["minFDE6"], rel=1e-4, abs=1e-4)
    best = int(np.argmax(prediction.probabilities))
    assert fde[best] == pytest.approx(single["minFDE1"], rel=1e-4, abs=1e-4)

    multi_out = tmp_path / "multi.parquet"
    _run(capsys, "av2", "submit", "--cache", str(cache), "--checkpoint", str(ckpt), "--out", str(multi_out),
         "--multi-agent", "--num-workers", "0")
    joint = read_submission(multi_out)[real_scenario.scenario_id]
    scored = [real_scenario.focal_track_id, "139344"]
    assert joint.track_ids == scored and joint.trajectories.shape == (6, 2, 60, 2)
    gt = np.stack([tracks.position[tracks.index(t), 50:110] for t in scored])
    world_fde = np.linalg.norm(joint.trajectories[:, :, -1] - gt[None, :, -1], axis=-1).mean(axis=1)
    assert world_fde.min() == pytest.approx(multi["avgMinFDE6"], rel=1e-4, abs=1e-4)


def test_ensemble_of_two_checkpoints(cache: Path, tmp_path: Path, capsys):
    files = []
    for seed in (1, 2):
        ckpt = _checkpoint(tmp_path / f"m{seed}.pt", seed)
        files.append(tmp_path / f"m{seed}.parquet")
        _run(capsys, "av2", "submit", "--cache", str(cache), "--checkpoint", str(ckpt), "--out", str(files[-1]),
             "--num-workers", "0")
    result = _run(capsys, "av2", "ensemble", "--inputs", *map(str, files), "--out", str(tmp_path / "ens.parquet"))
    (prediction,) = read_submission(result["submission"]).values()
    assert prediction.trajectories.shape == (6, 1, 60, 2)
    pooled = np.concatenate([next(iter(read_submission(f).values())).trajectories for f in files])
    # every ensembled world is a mean of pooled worlds: it lies inside their bounding box
    assert np.all(prediction.trajectories >= pooled.min(axis=0) - 1e-9)
    assert np.all(prediction.trajectories <= pooled.max(axis=0) + 1e-9)


def test_wrong_features_are_refused(cache: Path, tmp_path: Path, capsys):
    config = tiny_model_config()
    ckpt = save_checkpoint(tmp_path / "p.pt", Polaris(config).state_dict(), config, Av2FeatureConfig.published())
    assert main(["av2", "eval", "--cache", str(cache), "--checkpoint", str(ckpt), "--quiet", "--num-workers", "0"]) == 2
    assert "preprocessed with" in capsys.readouterr().err


def test_cache_settings_are_checked(real_scenario_dir: Path, cache: Path):
    from polaris_planner.av2.cache import Av2CacheError

    with pytest.raises(Av2CacheError, match="centers: 'scored' cached, 'focal' asked"):
        preprocess(real_scenario_dir.parent, cache, centers="focal", progress=False)
