"""Feature caching (`py_func=cache`) through the devkit's own caching, timed: scenarios per second.

Single-node runs build the scenarios here and hand them to the devkit's `cache_scenarios` through its
worker pool (exactly what its `cache_data` does), so the number of scenarios and the wall time are
known and reported. Multi-node runs (NUM_NODES > 1) go through `cache_data` unchanged, which
partitions the scenarios between nodes; only the wall time is reported then.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from omegaconf import DictConfig

from nuplan.planning.script.builders.scenario_building_builder import build_scenario_builder
from nuplan.planning.training.experiments.cache_metadata_entry import save_cache_metadata
from nuplan.planning.training.experiments.caching import build_scenarios_from_config, cache_data, cache_scenarios
from nuplan.planning.utils.multithreading.worker_pool import WorkerPool
from nuplan.planning.utils.multithreading.worker_utils import worker_map

logger = logging.getLogger(__name__)


@dataclass
class CacheSummary:
    """One caching run: scenarios handed to the builders, features and targets stored or failed."""

    scenarios: Optional[int]  # None when the devkit partitioned them between nodes
    stored: int
    failed: int
    seconds: float

    @property
    def scenarios_per_second(self) -> Optional[float]:
        return self.scenarios / self.seconds if self.scenarios is not None and self.seconds > 0 else None

    def describe(self) -> str:
        if self.scenarios is None:
            return f"feature caching took {self.seconds:.1f} s on this node"
        return (f"cached {self.scenarios} scenarios in {self.seconds:.1f} s "
                f"({self.scenarios_per_second:.2f} scenarios/s); {self.stored} features and targets stored or reused, "
                f"{self.failed} failed")


def run_caching(cfg: DictConfig, worker: WorkerPool) -> CacheSummary:
    """`py_func=cache`: cache features, log the summary (with the speed) and return it."""
    if cfg.cache.cache_path is None:
        raise ValueError("py_func=cache needs cache.cache_path")
    if int(os.environ.get("NUM_NODES", 1)) > 1 and cfg.distribute_by_scenario:
        started = time.perf_counter()
        cache_data(cfg=cfg, worker=worker)
        summary = CacheSummary(None, 0, 0, time.perf_counter() - started)
    else:
        scenarios = build_scenarios_from_config(cfg, build_scenario_builder(cfg), worker)
        logger.info("caching the features of %d scenarios into %s", len(scenarios), cfg.cache.cache_path)
        started = time.perf_counter()
        results = worker_map(worker, cache_scenarios, [{"scenario": scenario, "cfg": cfg} for scenario in scenarios])
        seconds = time.perf_counter() - started
        entries = [entry for result in results for entry in result.cache_metadata if entry is not None]
        save_cache_metadata(entries, Path(cfg.cache.cache_path), int(os.environ.get("NODE_RANK", 0)))
        summary = CacheSummary(len(scenarios), sum(r.successes for r in results), sum(r.failures for r in results),
                               seconds)
    logger.info("%s", summary.describe())
    return summary
