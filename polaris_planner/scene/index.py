"""A fast index over a folder of scenario files, reading only each file's small header.json.

The devkit adapter and scenario filters call this on thousands of files, so it never decompresses
arrays: opening a zip reads its central directory at the end of the file plus the one small member.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Union

from tqdm import tqdm

from polaris_planner.scene.errors import ScenarioFormatError
from polaris_planner.scene.storage import SCENARIO_SUFFIX, read_header
from polaris_planner.scene.validation import DEFAULT_LIMITS, ValidationLimits, is_simulatable
from polaris_planner.time_sampling import DT

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScenarioInfo:
    """What filters need about one file, without loading it."""

    path: Path
    token: str
    scenario_type: str
    log_name: str
    map_name: str
    source: str
    seed: Optional[int]
    num_steps: int
    start_index: int
    start_timestamp_us: int
    num_tracks: int
    num_lanes: int
    simulatable: bool  # long enough for closed-loop simulation plus open-loop scoring

    @property
    def duration_s(self) -> float:
        return (self.num_steps - 1) * DT


def read_info(path: Union[str, os.PathLike], limits: ValidationLimits = DEFAULT_LIMITS) -> ScenarioInfo:
    """The index entry of one file (ScenarioFormatError when its header is unreadable)."""
    path = Path(path)
    header = read_header(path)
    metadata, counts = header["metadata"], header["counts"]
    return ScenarioInfo(
        path=path,
        token=metadata["token"],
        scenario_type=metadata["scenario_type"],
        log_name=metadata["log_name"],
        map_name=metadata["map_name"],
        source=metadata["source"],
        seed=metadata["seed"],
        num_steps=counts["steps"],
        start_index=header["start_index"],
        start_timestamp_us=header["start_timestamp_us"],
        num_tracks=counts["tracks"],
        num_lanes=counts["lanes"],
        simulatable=is_simulatable(counts["steps"], header["start_index"], limits),
    )


def list_scenarios(
    directory: Union[str, os.PathLike],
    *,
    recursive: bool = True,
    skip_invalid: bool = False,
    progress: bool = False,
    limits: ValidationLimits = DEFAULT_LIMITS,
) -> List[ScenarioInfo]:
    """Index every *.polaris.npz under `directory`, sorted by path.

    A file with an unreadable header raises ScenarioFormatError, or with skip_invalid=True is logged and
    left out. Two files with the same token raise: a token must name one scenario.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise NotADirectoryError(f"scenario folder {directory} does not exist")
    pattern = f"**/*{SCENARIO_SUFFIX}" if recursive else f"*{SCENARIO_SUFFIX}"
    paths = sorted(directory.glob(pattern))
    infos: List[ScenarioInfo] = []
    by_token: Dict[str, Path] = {}
    for path in tqdm(paths, desc="indexing scenarios", unit="file", disable=not progress):
        try:
            info = read_info(path, limits)
        except ScenarioFormatError as error:
            if not skip_invalid:
                raise
            logger.warning("skipping %s", error)
            continue
        if info.token in by_token:
            raise ScenarioFormatError([f"token {info.token!r} is also used by {by_token[info.token]}"], str(path))
        by_token[info.token] = path
        infos.append(info)
    return infos
