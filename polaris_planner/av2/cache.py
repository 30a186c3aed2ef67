"""Preprocess AV2 scenario folders into a cache of contract samples, in parallel, resumable.

Layout of a cache folder:
  config.json                       written first: cache format, CONTRACT_VERSION, Av2FeatureConfig, centres
  samples/<scenario>.npz            the sample in the focal agent's frame: contract fields + "meta"
                                    (JSON of Av2SampleMeta), written atomically and LAST for its scenario
  samples/<scenario>__<track>.npz   with centers="scored": one sample per other scored track, in its frame
  index.json                        written at the end of a run: every sample of every complete scenario,
                                    and the scenarios that failed in that run, with the reason

A scenario is complete when its focal file exists, so an interrupted preprocess of the 250k-scenario
data set resumes where it stopped (scenario folders are named by their id, as AV2 ships them). The
scored samples are what the multi-agent evaluation and submission need.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Literal, Optional, Sequence, Tuple

import numpy as np
from tqdm import tqdm

from polaris_planner.av2.features import Av2FeatureConfig, Av2SampleMeta, build_sample, scored_track_ids
from polaris_planner.av2.reader import Av2FormatError, find_scenarios, read_scenario
from polaris_planner.checkpoints import config_from_dict, config_to_dict
from polaris_planner.contract import CONTRACT_VERSION, PolarisSample, sample_from_dict

logger = logging.getLogger(__name__)

CACHE_FORMAT = "polaris-av2-cache"
CACHE_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
INDEX_FILE = "index.json"
SAMPLES_DIR = "samples"
META_KEY = "meta"
SEPARATOR = "__"  # between scenario id and track id in sample file names

Centers = Literal["focal", "scored"]


class Av2CacheError(RuntimeError):
    """A cache folder cannot be used as asked; the message names the folder and the reason."""


@dataclass
class PreprocessSummary:
    scenarios: int  # scenarios processed in this run (skipped ones not counted)
    skipped: int  # already in the cache
    samples: int
    failures: List[Dict[str, str]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def scenarios_per_second(self) -> float:
        return self.scenarios / self.seconds if self.seconds > 0 else 0.0


def sample_file_name(scenario_id: str, track_id: Optional[str] = None) -> str:
    """File of the focal sample (track_id None) or of another centre's sample."""
    return f"{scenario_id}.npz" if track_id is None else f"{scenario_id}{SEPARATOR}{track_id}.npz"


def save_sample(path: Path, sample: PolarisSample, meta: Av2SampleMeta) -> None:
    """Write one sample atomically (a crash never leaves a half file under the final name)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez_compressed(handle, **sample.as_dict(), **{META_KEY: np.array(json.dumps(meta.to_dict()))})
    os.replace(tmp, path)


def load_sample(path: Path) -> Tuple[PolarisSample, Av2SampleMeta]:
    """Read one sample file; Av2CacheError naming the file when it is damaged or foreign."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files if name != META_KEY}
            meta = Av2SampleMeta.from_dict(json.loads(str(data[META_KEY])))
        return sample_from_dict(arrays), meta
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        raise Av2CacheError(f"{path}: unreadable cache sample ({type(error).__name__}: {error})") from None


@dataclass(frozen=True)
class _Task:
    scenario_dir: str
    samples_dir: str
    config: Av2FeatureConfig
    centers: Centers


def _process(task: _Task) -> Dict[str, Any]:
    """One scenario -> its sample files; returns the centres it had to skip, or the failure (never raises)."""
    try:
        scenario = read_scenario(task.scenario_dir)
        others = scored_track_ids(scenario)[1:] if task.centers == "scored" else []
        skipped_centres = []
        for track_id in others:
            try:
                sample, meta = build_sample(scenario, task.config, center_track_id=track_id)
            except ValueError as error:  # e.g. a scored track not observed at the current step
                skipped_centres.append(f"{scenario.scenario_id}/{track_id}: {error}")
                continue
            save_sample(Path(task.samples_dir) / sample_file_name(scenario.scenario_id, track_id), sample, meta)
        sample, meta = build_sample(scenario, task.config)
        save_sample(Path(task.samples_dir) / sample_file_name(scenario.scenario_id), sample, meta)
        return {"skipped_centres": skipped_centres}
    except (Av2FormatError, ValueError, KeyError, OSError) as error:
        return {"failure": {"scenario": task.scenario_dir, "error": f"{type(error).__name__}: {error}"}}


def _header(config: Av2FeatureConfig, centers: Centers) -> Dict[str, Any]:
    return {
        "format": CACHE_FORMAT,
        "format_version": CACHE_FORMAT_VERSION,
        "contract_version": CONTRACT_VERSION,
        "feature_config": config_to_dict(config),
        "centers": centers,
    }


def _differences(found: Dict[str, Any], wanted: Dict[str, Any]) -> str:
    """'key: cached -> asked' for the header entries (and feature fields) that differ."""
    flat_found = {**found, **found.get("feature_config", {}).get("fields", {})}
    flat_wanted = {**wanted, **wanted["feature_config"]["fields"]}
    keys = [k for k in flat_wanted if k != "feature_config" and flat_found.get(k) != flat_wanted[k]]
    return ", ".join(f"{k}: {flat_found.get(k)!r} cached, {flat_wanted[k]!r} asked" for k in keys) or "format"


def _write_json(path: Path, content: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(content, indent=1))
    os.replace(tmp, path)


def preprocess(
    raw_root: Path | str,
    cache_dir: Path | str,
    config: Av2FeatureConfig = Av2FeatureConfig(),
    centers: Centers = "focal",
    workers: int = 0,
    limit: Optional[int] = None,
    progress: bool = True,
) -> PreprocessSummary:
    """Build (or resume) the cache of every scenario folder below `raw_root`.

    workers = 0 runs in this process; otherwise a pool of that many processes. `limit` takes only the
    first scenarios (sorted), for trials.
    """
    if centers not in ("focal", "scored"):
        raise ValueError(f"centers must be 'focal' or 'scored', got {centers!r}")
    cache = Path(cache_dir)
    samples_dir = cache / SAMPLES_DIR
    samples_dir.mkdir(parents=True, exist_ok=True)
    header = _header(config, centers)
    config_path = cache / CONFIG_FILE
    if config_path.exists():
        found = json.loads(config_path.read_text())
        if found != header:
            raise Av2CacheError(f"{cache} holds a cache made with other settings ({_differences(found, header)}); "
                                "use a new folder")
    else:
        _write_json(config_path, header)

    scenario_dirs = find_scenarios(raw_root)[:limit]
    existing = set(os.listdir(samples_dir))
    todo = [folder for folder in scenario_dirs if sample_file_name(folder.name) not in existing]
    tasks = [_Task(str(folder), str(samples_dir), config, centers) for folder in todo]
    failures: List[Dict[str, str]] = []
    start = time.perf_counter()
    for result in tqdm(_run(tasks, workers), total=len(tasks), desc="av2 preprocess", unit="scenario",
                       disable=not progress):
        if "failure" in result:
            failures.append(result["failure"])
        for message in result.get("skipped_centres", []):
            logger.warning("skipped a scored centre: %s", message)
    seconds = time.perf_counter() - start
    entries = _index_entries(samples_dir)
    _write_json(cache / INDEX_FILE, {"samples": entries, "failures": failures})
    summary = PreprocessSummary(scenarios=len(tasks) - len(failures), skipped=len(scenario_dirs) - len(tasks),
                                samples=len(entries), failures=failures, seconds=seconds)
    logger.info("preprocessed %d scenarios in %.1f s (%.1f scenarios/s), %d failed, %d already cached",
                summary.scenarios, seconds, summary.scenarios_per_second, len(failures), summary.skipped)
    return summary


def _run(tasks: Sequence[_Task], workers: int) -> Iterator[Dict[str, Any]]:
    if workers <= 0:
        yield from map(_process, tasks)
        return
    # spawn: workers start clean (no inherited torch/BLAS thread state), the same on every platform
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers) as pool:
        yield from pool.imap_unordered(_process, tasks, chunksize=8)


def _index_entries(samples_dir: Path) -> List[Dict[str, Any]]:
    """Every sample file of every complete scenario (focal file present), focal samples first."""
    names = [n for n in os.listdir(samples_dir) if n.endswith(".npz")]
    present = set(names)
    entries = []
    for name in names:
        stem = name[: -len(".npz")]
        scenario_id = stem.split(SEPARATOR, 1)[0]
        if sample_file_name(scenario_id) in present:
            entries.append({"scenario_id": scenario_id, "focal": SEPARATOR not in stem, "file": name})
    entries.sort(key=lambda e: (e["scenario_id"], not e["focal"], e["file"]))
    return entries


def read_cache_header(cache_dir: Path | str) -> Tuple[Av2FeatureConfig, Centers]:
    """The feature config and centres a cache was made with; Av2CacheError when it is not one."""
    path = Path(cache_dir) / CONFIG_FILE
    if not path.is_file():
        raise Av2CacheError(f"{cache_dir}: no {CONFIG_FILE}; run `polaris-planner av2 preprocess` first")
    header = json.loads(path.read_text())
    if header.get("format") != CACHE_FORMAT:
        raise Av2CacheError(f"{cache_dir}: not an AV2 cache (format {header.get('format')!r})")
    if header.get("contract_version") != CONTRACT_VERSION:
        raise Av2CacheError(
            f"{cache_dir}: made for input-contract version {header.get('contract_version')}, this code uses "
            f"{CONTRACT_VERSION}; preprocess again"
        )
    return config_from_dict(header["feature_config"]), header["centers"]


def read_cache_index(cache_dir: Path | str) -> Dict[str, Any]:
    path = Path(cache_dir) / INDEX_FILE
    if not path.is_file():
        raise Av2CacheError(f"{cache_dir}: no {INDEX_FILE}; the preprocess did not finish (run it again to resume)")
    return json.loads(path.read_text())

