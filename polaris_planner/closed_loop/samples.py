"""A rollout's visited states turned into training scenarios labelled by the any-state expert.

Every `stride` rows of the rollout (the logs' own sampling rate by default), the state the ego
reached becomes one `worlds.labels.labelled_scenario`: its past as it drove it, the expert's plan
from there as its future.
"""

from __future__ import annotations

from pathlib import Path
from typing import List

import numpy as np

from polaris_planner.closed_loop.rollout import Rollout
from polaris_planner.scene.schema import Scenario
from polaris_planner.time_sampling import HISTORY_STEPS
from polaris_planner.scene.storage import SCENARIO_SUFFIX, save_scenario
from polaris_planner.worlds.expert import WorldExpert
from polaris_planner.worlds.labels import labelled_scenario


def driven_track(scenario: Scenario, rollout: Rollout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The log's ego pose, speed and acceleration with the rows the rollout drove replaced."""
    pose = scenario.ego.pose.astype(np.float64).copy()
    speed = scenario.ego.velocity[:, 0].astype(np.float64).copy()
    accel = scenario.ego.acceleration[:, 0].astype(np.float64).copy()
    rows = slice(rollout.start_row, rollout.start_row + rollout.steps + 1)
    pose[rows], speed[rows], accel[rows] = rollout.pose, rollout.speed, rollout.accel
    return pose, speed, accel


def labelled_rows(scenario: Scenario, rollout: Rollout, expert: WorldExpert, stride: int) -> List[int]:
    """The visited rows to label: every `stride` rows after the logged start, while the log still holds
    the expert's whole plan after them."""
    last = min(rollout.start_row + rollout.steps, scenario.num_steps - 1 - expert.horizon_steps)
    return list(range(rollout.start_row + stride, last + 1, stride))


def write_labelled_samples(scenario: Scenario, rollout: Rollout, expert: WorldExpert, stride: int, tag: str,
                           folder: Path) -> List[Path]:
    """Save one labelled scenario per visited row (`labelled_rows`) into `folder`; returns the files."""
    pose, speed, accel = driven_track(scenario, rollout)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for row in labelled_rows(scenario, rollout, expert, stride):
        past = slice(row - HISTORY_STEPS, row + 1)
        labelled = labelled_scenario(scenario, expert, row, pose[past], speed[past], accel[past], tag=tag)
        path = folder / f"{labelled.metadata.token}{SCENARIO_SUFFIX}"
        files.append(save_scenario(labelled, path, require_simulation_length=False))
    return files
