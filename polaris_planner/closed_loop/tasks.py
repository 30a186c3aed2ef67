"""Rollout tasks as worker processes run them: drive, score and label one scenario, record the result.

Kept apart from the loop (which imports the trainer, slow to import) so that a spawned worker
imports only what a rollout needs.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm import tqdm

from polaris_planner.checkpoints import PolarisCheckpoint, load_model
from polaris_planner.closed_loop.rollout import Rollout, RolloutConfig, drive
from polaris_planner.closed_loop.samples import write_labelled_samples
from polaris_planner.closed_loop.score import rollout_score
from polaris_planner.features.cache import load_scenario_file
from polaris_planner.worlds.expert import WorldExpert


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_json(path: Path, content: Any) -> None:
    """Atomically (a reader or a kill never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(descriptor, "w") as handle:
        json.dump(content, handle, indent=1)
    os.replace(temporary, path)


def read_json(path: Path) -> Optional[Any]:
    return json.loads(path.read_text()) if path.is_file() else None


# --------------------------------------------------------------------------------------- rollouts


@dataclass(frozen=True)
class RolloutTask:
    """One scenario driven by one set of weights; labelled into `samples_dir` when given."""

    scenario: Path
    weights: Path
    record: Path  # the JSON record of the finished rollout
    rollout: RolloutConfig
    seed: Tuple[int, ...]
    samples_dir: Optional[Path] = None
    label_stride: int = 10
    tag: str = "dagger"


@functools.lru_cache(maxsize=2)
def _network(weights: str) -> Tuple[torch.nn.Module, PolarisCheckpoint]:
    """One network per weights file in a worker process (each task of an iteration uses the same)."""
    return load_model(weights)


def run_rollout(task: RolloutTask) -> Dict[str, Any]:
    """Drive, score and (optionally) label one scenario; the record is also written to `task.record`."""
    started = time.perf_counter()
    scenario = load_scenario_file(task.scenario)
    model, checkpoint = _network(str(task.weights))
    expert = WorldExpert(scenario) if task.rollout.expert_probability > 0 or task.samples_dir else None
    token_seed = int(hashlib.sha256(scenario.metadata.token.encode()).hexdigest()[:8], 16)
    rollout: Rollout = drive(scenario, model, checkpoint.feature_config, task.rollout,
                             np.random.default_rng([*task.seed, token_seed]), expert)
    driven = time.perf_counter()
    files: List[Path] = []
    if task.samples_dir is not None:
        files = write_labelled_samples(scenario, rollout, expert, task.label_stride, task.tag, task.samples_dir)
    record = {
        "scenario": str(task.scenario), "token": scenario.metadata.token, "scenario_type": scenario.metadata.scenario_type,
        "steps": rollout.steps, "end": rollout.end, "expert_steps": int(rollout.expert_driven.sum()),
        "fallback_steps": rollout.fallback_steps, "score": rollout_score(scenario, rollout),
        "samples": [str(f) for f in files], "drive_s": driven - started, "label_s": time.perf_counter() - driven,
    }
    write_json(task.record, record)
    return record


def _worker_init() -> None:
    torch.set_num_threads(1)


def run_rollouts(tasks: Sequence[RolloutTask], workers: int, progress: bool, desc: str) -> List[Dict[str, Any]]:
    """Every task's record, in task order; tasks whose record exists already are not run again."""
    records: Dict[int, Dict[str, Any]] = {}
    todo = []
    for index, task in enumerate(tasks):
        done = read_json(task.record)
        if done is not None:
            records[index] = done
        else:
            todo.append(index)
    with tqdm(total=len(tasks), initial=len(records), desc=desc, unit="scenario", disable=not progress) as bar:
        if workers == 0:
            for index in todo:
                records[index] = run_rollout(tasks[index])
                bar.update()
        elif todo:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_worker_init) as pool:
                futures = {pool.submit(run_rollout, tasks[index]): index for index in todo}
                for future in as_completed(futures):
                    records[futures[future]] = future.result()
                    bar.update()
    return [records[i] for i in range(len(tasks))]
