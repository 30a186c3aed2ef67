"""Where a scenario's data comes from: a scenario file or the procedural generator (type + seed).

A source is a tiny frozen dataclass, so scenarios, maps and planners that hold one pickle in a few
bytes (simulation logs, Ray workers, nuBoard) and reload the data on first use. Loaded scenarios are
kept in a small per-process cache so that a scenario, its map and every unpickled copy share one load.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional, Union

from polaris_planner.nuplan.map.factory import map_key
from polaris_planner.scene import load_scenario
from polaris_planner.scene.schema import MapData, Scenario

# Loaded scenarios kept per process (a 25 s scenario is ~1 MB): enough for one simulation worker's
# scenario plus nuBoard's open tabs, small enough for thousands of scenarios per run.
CACHE_SIZE = 16


@dataclass(frozen=True)
class ScenarioFile:
    """A `.polaris.npz` scenario file."""

    path: str
    require_simulation_length: bool = True

    def load(self) -> Scenario:
        return load_scenario(self.path, require_simulation_length=self.require_simulation_length)

    def load_map_data(self) -> MapData:
        return cached_scenario(self).map

    def map_key(self) -> str:
        return scenario_map_key(cached_scenario(self))

    def describe(self) -> str:
        return self.path


@dataclass(frozen=True)
class GeneratedScenario:
    """A procedural scenario, regenerated bit-identically from its type and seed."""

    scenario_type: str
    seed: int

    def load(self) -> Scenario:
        from polaris_planner.worlds import generate_scenario  # deferred: only generated runs need the worlds

        return generate_scenario(self.scenario_type, self.seed)

    def load_map_data(self) -> MapData:
        return cached_scenario(self).map

    def map_key(self) -> str:
        return scenario_map_key(cached_scenario(self))

    def describe(self) -> str:
        return f"generated {self.scenario_type} (seed {self.seed})"


ScenarioSource = Union[ScenarioFile, GeneratedScenario]


def scenario_map_key(scenario: Scenario) -> str:
    """The key a scenario's map is served under (see `polaris_planner.nuplan.map.factory`)."""
    return map_key(scenario.metadata.map_name, scenario.metadata.token)


class _ScenarioCache:
    """A thread-safe LRU cache of loaded scenarios keyed by source."""

    def __init__(self, size: int):
        self._size = size
        self._items: "OrderedDict[ScenarioSource, Scenario]" = OrderedDict()
        self._lock = threading.Lock()

    def get(self, source: ScenarioSource) -> Optional[Scenario]:
        with self._lock:
            scenario = self._items.get(source)
            if scenario is not None:
                self._items.move_to_end(source)
            return scenario

    def put(self, source: ScenarioSource, scenario: Scenario) -> None:
        with self._lock:
            self._items[source] = scenario
            self._items.move_to_end(source)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


_CACHE = _ScenarioCache(CACHE_SIZE)


def cached_scenario(source: ScenarioSource) -> Scenario:
    """The scenario of `source`, loaded (or generated) at most once while it stays in the cache."""
    scenario = _CACHE.get(source)
    if scenario is None:
        scenario = source.load()
        _CACHE.put(source, scenario)
    return scenario


def remember_scenario(source: ScenarioSource, scenario: Scenario) -> None:
    """Put an already loaded scenario into the cache (the builder generates before it filters)."""
    _CACHE.put(source, scenario)
