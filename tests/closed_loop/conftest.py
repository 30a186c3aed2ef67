"""Generated worlds and a tiny network shared by the closed-loop tests (generation is the slow part)."""

from __future__ import annotations

from pathlib import Path

import pytest

from polaris_planner.checkpoints import load_model
from polaris_planner.scene.storage import save_scenario
from tests.synthetic import tiny_checkpoint
from tests.worlds.conftest import generated

TRAIN_WORLDS = (("following_lane_with_lead", 0), ("starting_left_turn", 0))
VAL_WORLDS = (("stationary_in_traffic", 0),)


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "tiny.pt")


@pytest.fixture(scope="session")
def tiny_network(tiny_weights):
    return load_model(tiny_weights)


def write_worlds(folder: Path, worlds) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for kind, seed in worlds:
        scenario = generated(kind, seed)
        save_scenario(scenario, folder / f"{kind}_{seed}.polaris.npz")
    return folder


@pytest.fixture(scope="session")
def world_folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("worlds")
    return write_worlds(root / "train", TRAIN_WORLDS), write_worlds(root / "val", VAL_WORLDS)
