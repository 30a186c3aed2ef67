"""Feature cache for devkit-free training: compute samples once, read them every epoch.

Layout of a cache folder:
  config.json                written first: cache format, CONTRACT_VERSION, FeatureConfig, sampling
  samples/<scenario>/NNNNN.npz  one sample per file (the contract's fields), written atomically
  samples/<scenario>/done.json  written after all samples of that scenario: a resumed build skips it
  index.json                 written last: every sample file with its scenario and step, plus failures

A dataset only opens a cache with an index.json whose contract version and feature config match what
the caller expects. Augmentation is never cached: `CachedSampleDataset` draws it per item.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing
import os
import tempfile
import time
import zipfile
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Set

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from polaris_planner.contract import (
    CONTRACT_VERSION,
    ContractError,
    PolarisSample,
    TrafficLightState,
    collate,
    sample_from_dict,
)
from polaris_planner.features.augment import augment_sample
from polaris_planner.features.builder import build_sample
from polaris_planner.features.config import AugmentationConfig, FeatureConfig
from polaris_planner.features.from_scenario import snapshot_from_scenario
from polaris_planner.model.inputs import standing_route_light
from polaris_planner.scene.schema import Scenario
from polaris_planner.scene.storage import load_scenario

logger = logging.getLogger(__name__)

CACHE_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
INDEX_FILE = "index.json"
DONE_FILE = "done.json"
SAMPLES_DIR = "samples"

ScenarioLoader = Callable[[Path], Scenario]
# What reading a damaged or foreign sample file raises (ContractError is a ValueError).
_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


class CacheError(RuntimeError):
    """A cache folder cannot be used as asked; the message names the folder and the reason."""


@dataclass(frozen=True)
class SamplingConfig:
    """Which steps of a scenario become samples: every `stride` steps among those with a full history
    and future, or (when `samples_per_scenario` is set) that many steps spread evenly over them.

    With `light_stride`, also every `light_stride` steps at which the ego stands (below
    `standing_speed`) before a light that governs its route (`model.inputs.route_light_ahead`). Those
    are the moments at which a plan must follow the light, and they are rare: at one sample a second,
    0.8 % of the generated training frames stand within 12 m of a stop line at green, the frames right
    after a light turned green at which the expert starts."""

    stride: int = 10  # ours: one sample per second of log
    samples_per_scenario: Optional[int] = None
    light_stride: Optional[int] = None  # ours: None = no extra samples at lights
    standing_speed: float = 0.3  # m/s: the ego stands below this (ours)

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ValueError(f"SamplingConfig.stride must be >= 1, got {self.stride}")
        if self.samples_per_scenario is not None and self.samples_per_scenario < 1:
            raise ValueError(f"SamplingConfig.samples_per_scenario must be >= 1, got {self.samples_per_scenario}")
        if self.light_stride is not None and self.light_stride < 1:
            raise ValueError(f"SamplingConfig.light_stride must be >= 1 or None, got {self.light_stride}")
        if self.standing_speed <= 0:
            raise ValueError(f"SamplingConfig.standing_speed must be > 0, got {self.standing_speed}")

    def steps(self, num_steps: int, config: FeatureConfig) -> List[int]:
        first, last = config.history_steps, num_steps - 1 - config.future_steps
        if last < first:
            return []
        if self.samples_per_scenario is not None:
            return sorted({int(s) for s in np.linspace(first, last, self.samples_per_scenario).round()})
        return list(range(first, last + 1, self.stride))

    def light_candidate_steps(self, num_steps: int, config: FeatureConfig) -> List[int]:
        """Steps to test for an ego standing at a light: every `light_stride` steps, the regular ones
        left out (empty without `light_stride`)."""
        if self.light_stride is None:
            return []
        first, last = config.history_steps, num_steps - 1 - config.future_steps
        regular = set(self.steps(num_steps, config))
        return [step for step in range(first, last + 1, self.light_stride) if step not in regular]

    def stands_at_light(self, sample: PolarisSample) -> bool:
        """The ego stands and a light with a known state governs its route ahead."""
        return standing_route_light(sample, self.standing_speed) not in (None, TrafficLightState.UNKNOWN)


@dataclass
class CacheSummary:
    """What a `build_cache` call did."""

    out_dir: Path
    num_scenarios: int
    num_samples: int
    num_reused_scenarios: int
    seconds: float
    failures: List[Dict[str, str]] = field(default_factory=list)

    @property
    def scenarios_per_second(self) -> float:
        return self.num_scenarios / self.seconds if self.seconds > 0 else float("inf")

    @property
    def samples_per_second(self) -> float:
        return self.num_samples / self.seconds if self.seconds > 0 else float("inf")


def load_scenario_file(path: Path) -> Scenario:
    """Default loader: the project's scenario file format. Training needs only history and future,
    so logs too short to simulate (e.g. converted forecasting data) are accepted."""
    return load_scenario(path, require_simulation_length=False)


def _header(config: FeatureConfig, sampling: SamplingConfig) -> Dict[str, Any]:
    return {
        "cache_format": CACHE_FORMAT_VERSION,
        "contract_version": CONTRACT_VERSION,
        "feature_config": config.to_dict(),
        "sampling": asdict(sampling),
    }


def _write_json(path: Path, content: Any) -> None:
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(descriptor, "w") as handle:
        json.dump(content, handle, indent=1)
    os.replace(temporary, path)


def _scenario_dir_name(path: Path) -> str:
    """Stable and unique per scenario file (two folders may hold files with the same name)."""
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    return f"{path.name.split('.')[0]}-{digest}"


def _save_sample(path: Path, sample: PolarisSample, compress: bool) -> None:
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(descriptor, "wb") as handle:
        (np.savez_compressed if compress else np.savez)(handle, **sample.as_dict())
    os.replace(temporary, path)


@dataclass(frozen=True)
class _Task:
    scenario_path: str
    out_dir: str
    config: FeatureConfig
    sampling: SamplingConfig
    loader: ScenarioLoader
    compress: bool


def _cache_scenario(task: _Task) -> Dict[str, Any]:
    """Worker: all samples of one scenario, or the reason it failed. Never raises on bad data."""
    path = Path(task.scenario_path)
    folder = Path(task.out_dir) / SAMPLES_DIR / _scenario_dir_name(path)
    done = folder / DONE_FILE
    if done.is_file():
        try:
            return {"path": str(path), "entries": json.loads(done.read_text())["entries"], "reused": True}
        except (OSError, ValueError, KeyError):
            logger.warning("rebuilding %s: its %s is unreadable", folder, DONE_FILE)
    try:
        scenario = task.loader(path)
        steps = task.sampling.steps(scenario.num_steps, task.config)
        if not steps:
            raise ValueError(f"{scenario.num_steps} steps leave no step with {task.config.history_steps} "
                             f"history and {task.config.future_steps} future steps")
        folder.mkdir(parents=True, exist_ok=True)
        entries = []
        at_lights = task.sampling.light_candidate_steps(scenario.num_steps, task.config)
        for step in sorted(steps + at_lights):
            snapshot = snapshot_from_scenario(scenario, step, task.config.history_steps, task.config.future_steps)
            extra = step not in steps
            # a moving ego is no extra sample: skip its feature building (the speed is frame-independent)
            if extra and float(np.linalg.norm(snapshot.ego.velocity[-1])) >= task.sampling.standing_speed:
                continue
            sample = build_sample(snapshot, task.config)
            if extra and not task.sampling.stands_at_light(sample):
                continue
            name = folder / f"{step:05d}.npz"
            _save_sample(name, sample, task.compress)
            entries.append({"file": str(name.relative_to(task.out_dir)), "scenario": str(path),
                            "token": scenario.metadata.token, "step": step})
        _write_json(done, {"entries": entries})
        return {"path": str(path), "entries": entries, "reused": False}
    except Exception as error:  # a bad scenario is reported and skipped, it must not stop the cache
        return {"path": str(path), "error": f"{type(error).__name__}: {error}"}


def _check_header(out_dir: Path, expected: Dict[str, Any]) -> None:
    config_path = out_dir / CONFIG_FILE
    if not config_path.exists():
        return
    try:
        found = json.loads(config_path.read_text())
    except (OSError, ValueError) as error:
        raise CacheError(f"cache {out_dir}: unreadable {CONFIG_FILE} ({error})") from error
    if found != expected:
        raise CacheError(f"cache {out_dir} was built with different settings: {_describe(found, expected)}; "
                         "use another folder or delete it")


def _describe(found: Dict[str, Any], expected: Dict[str, Any]) -> str:
    parts = []
    for key in sorted(set(found) | set(expected)):
        if isinstance(found.get(key), dict) and isinstance(expected.get(key), dict):
            inner = found[key], expected[key]
            parts += [f"{key}.{k}: cache {inner[0].get(k)!r} vs requested {inner[1].get(k)!r}"
                      for k in sorted(set(inner[0]) | set(inner[1])) if inner[0].get(k) != inner[1].get(k)]
        elif found.get(key) != expected.get(key):
            parts.append(f"{key}: cache {found.get(key)!r} vs requested {expected.get(key)!r}")
    return "; ".join(parts)


def build_cache(
    scenario_paths: Iterable[os.PathLike | str],
    out_dir: os.PathLike | str,
    config: FeatureConfig = FeatureConfig(),
    sampling: SamplingConfig = SamplingConfig(),
    *,
    workers: int = 1,
    loader: ScenarioLoader = load_scenario_file,
    compress: bool = True,
    progress: bool = True,
) -> CacheSummary:
    """Cache the samples of every scenario file into `out_dir` (resumable: finished scenarios are kept).

    Scenarios that fail to load or build are logged with their path, listed in the index, and skipped.
    `loader` must be picklable (a module-level function) when `workers > 1`.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    started = time.perf_counter()
    out = Path(out_dir)
    paths = [Path(p) for p in scenario_paths]
    header = _header(config, sampling)
    out.mkdir(parents=True, exist_ok=True)
    _check_header(out, header)
    _write_json(out / CONFIG_FILE, header)
    tasks = [_Task(str(p), str(out), config, sampling, loader, compress) for p in paths]
    results: List[Dict[str, Any]] = []
    bar = tqdm(total=len(tasks), desc="caching features", unit="scenario", disable=not progress)
    if workers == 1:
        for task in tasks:
            results.append(_cache_scenario(task))
            bar.update()
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            for future in as_completed([pool.submit(_cache_scenario, task) for task in tasks]):
                results.append(future.result())
                bar.update()
    bar.close()
    results.sort(key=lambda r: r["path"])
    failures = [{"path": r["path"], "error": r["error"]} for r in results if "error" in r]
    for failure in failures:
        logger.error("skipped scenario %s: %s", failure["path"], failure["error"])
    entries = [e for r in results if "entries" in r for e in r["entries"]]
    _write_json(out / INDEX_FILE, {**header, "entries": entries, "failed": failures})
    summary = CacheSummary(out, len(paths) - len(failures), len(entries),
                           sum(1 for r in results if r.get("reused")), time.perf_counter() - started, failures)
    logger.info("cached %d samples from %d scenarios in %.1f s (%.1f scenarios/s), %d failed",
                summary.num_samples, summary.num_scenarios, summary.seconds, summary.scenarios_per_second,
                len(failures))
    return summary


def read_index(cache_dir: os.PathLike | str) -> Dict[str, Any]:
    """The index of a finished cache; CacheError when missing, unreadable, or of another version."""
    path = Path(cache_dir) / INDEX_FILE
    if not path.is_file():
        raise CacheError(f"cache {cache_dir} has no {INDEX_FILE}: it is missing or incomplete "
                         "(run build_cache on it to finish)")
    try:
        index = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise CacheError(f"cache {cache_dir}: unreadable {INDEX_FILE} ({error})") from error
    if index.get("cache_format") != CACHE_FORMAT_VERSION:
        raise CacheError(f"cache {cache_dir}: format {index.get('cache_format')!r}, "
                         f"this code reads {CACHE_FORMAT_VERSION}")
    if index.get("contract_version") != CONTRACT_VERSION:
        raise CacheError(f"cache {cache_dir}: built for input contract {index.get('contract_version')!r}, "
                         f"this code uses {CONTRACT_VERSION}; rebuild the cache")
    return index


class CachedSampleDataset(Dataset):
    """Samples of a finished cache, optionally re-augmented on every read (fresh draws per epoch).

    Use with `torch.utils.data.DataLoader(dataset, collate_fn=CachedSampleDataset.collate_fn)`.
    A damaged sample file is logged with its path and replaced by the next readable sample.
    """

    collate_fn = staticmethod(collate)

    def __init__(self, cache_dir: os.PathLike | str, expected_config: Optional[FeatureConfig] = None,
                 augmentation: Optional[AugmentationConfig] = None) -> None:
        self.cache_dir = Path(cache_dir)
        index = read_index(self.cache_dir)
        try:
            self.config = FeatureConfig.from_dict(index["feature_config"])
        except (KeyError, TypeError, ValueError) as error:
            raise CacheError(f"cache {cache_dir}: bad feature_config in {INDEX_FILE} ({error})") from error
        if expected_config is not None and expected_config != self.config:
            differences = ", ".join(f"{k}: cache {a!r} vs expected {b!r}"
                                    for k, (a, b) in self.config.differences(expected_config).items())
            raise CacheError(f"cache {cache_dir} was built with another feature config ({differences})")
        self.entries: List[Dict[str, Any]] = list(index["entries"])
        self.augmentation = augmentation
        self.bad_files: Set[str] = set()

    def __len__(self) -> int:
        return len(self.entries)

    def read(self, item: int) -> PolarisSample:
        """The stored sample `item`, unaugmented; raises on a damaged file."""
        path = self.cache_dir / self.entries[item]["file"]
        with np.load(path, allow_pickle=False) as archive:
            sample = sample_from_dict({name: archive[name] for name in archive.files})
        dims = sample.dims()
        expected = {"T": self.config.history_length, "F": self.config.future_steps, "P": self.config.points_per_element}
        wrong = {k: dims[k] for k in expected if dims[k] != expected[k]}
        if wrong:
            raise ContractError(f"dimensions {wrong} differ from the cache's config {expected}")
        return sample

    def __getitem__(self, item: int) -> PolarisSample:
        count = len(self.entries)
        for offset in range(count):
            position = (item + offset) % count
            name = self.entries[position]["file"]
            if name in self.bad_files:
                continue
            try:
                sample = self.read(position)
            except _READ_ERRORS as error:
                self.bad_files.add(name)
                logger.error("skipping damaged cache entry %s: %s", self.cache_dir / name, error)
                continue
            if self.augmentation is not None and self.augmentation.enabled:
                # torch's generator is seeded per worker and per epoch by the DataLoader.
                seed = int(torch.randint(0, 2**62, (1,)).item())
                sample = augment_sample(sample, self.augmentation, np.random.default_rng(seed))
            return sample
        raise CacheError(f"cache {self.cache_dir}: no readable sample left ({len(self.bad_files)} damaged)")

