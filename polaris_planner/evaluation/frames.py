"""Which moments of which scenario files are scored, and their snapshots and samples.

Open-loop evaluation plans at several moments of each scenario, like the devkit's open-loop challenge
(every `frame_interval_s` of the simulated part, each with a full expert future). The list of files and
the train/validation split by scenario live here too, so `train` and `evaluate` agree on them.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, List, Sequence, Tuple

from polaris_planner.contract import PolarisSample
from polaris_planner.features.builder import build_sample
from polaris_planner.features.config import FeatureConfig
from polaris_planner.features.from_scenario import snapshot_from_scenario
from polaris_planner.features.snapshot import SceneSnapshot
from polaris_planner.scene.schema import Scenario
from polaris_planner.scene.storage import SCENARIO_SUFFIX, load_scenario
from polaris_planner.time_sampling import DT

logger = logging.getLogger(__name__)


def scenario_files(folder: str | Path) -> List[Path]:
    """Scenario files (`*.polaris.npz`) below `folder`, sorted; a clear error when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"scenario folder not found: {folder}")
    files = sorted(p for p in folder.rglob(f"*{SCENARIO_SUFFIX}") if p.is_file())
    if not files:
        raise FileNotFoundError(f"no scenario files (*{SCENARIO_SUFFIX}) in {folder}; create some with polaris-planner generate")
    return files


def split_by_scenario(files: Sequence[Path], val_fraction: float, seed: int = 0) -> Tuple[List[Path], List[Path]]:
    """Deterministic train/validation split by file NAME (a hash, so adding files never moves old
    ones across the split); every frame of a scenario lands on the same side."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    train, val = [], []
    for path in files:
        digest = hashlib.sha256(f"{seed}:{Path(path).name}".encode()).digest()
        (val if int.from_bytes(digest[:8], "big") / 2**64 < val_fraction else train).append(Path(path))
    if val_fraction > 0 and not val and len(train) > 1:  # tiny folders: still hold one scenario out
        val.append(train.pop())
    return train, val


@dataclass(frozen=True)
class FrameConfig:
    """Moments scored per scenario: from the first simulated step, every `frame_interval_s`, while a
    full future of the feature config's length exists; at most `max_frames_per_scenario` (0 = all)."""

    frame_interval_s: float = 1.0
    max_frames_per_scenario: int = 0

    def __post_init__(self) -> None:
        if self.frame_interval_s < DT:
            raise ValueError(f"frame_interval_s must be >= {DT} s, got {self.frame_interval_s}")
        if self.max_frames_per_scenario < 0:
            raise ValueError(f"max_frames_per_scenario must be >= 0, got {self.max_frames_per_scenario}")


def frame_indices(scenario: Scenario, future_steps: int, config: FrameConfig = FrameConfig()) -> List[int]:
    """Step indices to plan at; empty when the log has no step with a full future."""
    stride = max(1, int(round(config.frame_interval_s / DT)))
    last = scenario.num_steps - 1 - future_steps
    indices = list(range(scenario.start_index, last + 1, stride))
    if config.max_frames_per_scenario:
        indices = indices[: config.max_frames_per_scenario]
    return indices


@dataclass
class Frame:
    """One scored moment: where it comes from, the snapshot (for map-based baselines) and the sample."""

    scenario_token: str
    scenario_type: str
    index: int
    snapshot: SceneSnapshot
    sample: PolarisSample


def scenario_frames(scenario: Scenario, feature_config: FeatureConfig, config: FrameConfig = FrameConfig()) -> List[Frame]:
    """Snapshots and samples at every scored step of one scenario."""
    frames = []
    for index in frame_indices(scenario, feature_config.future_steps, config):
        snapshot = snapshot_from_scenario(scenario, index, feature_config.history_steps, feature_config.future_steps)
        frames.append(Frame(scenario.metadata.token, scenario.metadata.scenario_type, index, snapshot,
                            build_sample(snapshot, feature_config)))
    return frames


def iter_file_frames(
    files: Sequence[Path], feature_config: FeatureConfig, config: FrameConfig = FrameConfig()
) -> Iterator[Tuple[Scenario, List[Frame]]]:
    """(scenario, its frames) per file, loading one file at a time; files without a full future are
    skipped with a warning."""
    for path in files:
        scenario = load_scenario(path, require_simulation_length=False)
        frames = scenario_frames(scenario, feature_config, config)
        if not frames:
            logger.warning("%s: no step with a full %d-step future, skipped", path, feature_config.future_steps)
            continue
        yield scenario, frames
