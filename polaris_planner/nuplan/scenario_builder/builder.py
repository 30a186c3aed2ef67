"""`PolarisScenarioBuilder`: the devkit's AbstractScenarioBuilder over procedural scenarios.

Two sources, one behaviour:
- `path=DIR`: the `.polaris.npz` files under DIR (written by `polaris-planner generate` or converters),
  indexed by their headers only;
- `path=None`: scenarios generated on the fly, `generate_per_type` of each type from `seed`, from the
  generator's own stream (`scenario_jobs`), so on-the-fly scenarios are exactly the files that
  `polaris-planner generate --num <per_type x types> --seed <seed>` writes.
Generation runs on the devkit worker passed to `get_scenarios` (sequential, thread pool or Ray).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Type, Union

from nuplan.common.actor_state.vehicle_parameters import VehicleParameters
from nuplan.common.maps.abstract_map_factory import AbstractMapFactory
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.scenario_builder.abstract_scenario_builder import AbstractScenarioBuilder, RepartitionStrategy
from nuplan.planning.scenario_builder.nuplan_db.nuplan_scenario_filter_utils import scenario_dict_to_list
from nuplan.planning.scenario_builder.scenario_filter import ScenarioFilter
from nuplan.planning.utils.multithreading.worker_pool import WorkerPool
from nuplan.planning.utils.multithreading.worker_utils import worker_map

from polaris_planner.nuplan.map.factory import PolarisMapFactory, map_key
from polaris_planner.nuplan.scenario_builder.filtering import (
    ScenarioDict,
    apply_filters,
    check_supported,
    explain_empty,
    select_by_header,
    wanted_tokens,
)
from polaris_planner.nuplan.scenario_builder.perturbation import PerturbedStartScenario, StartPerturbation
from polaris_planner.nuplan.scenario_builder.scenario import (
    DEFAULT_MIN_EXPERT_FUTURE,
    DEFAULT_SCENARIO_DURATION,
    PolarisScenario,
    ScenarioHeader,
    SimulationSpan,
)
from polaris_planner.nuplan.scenario_builder.source import (
    GeneratedScenario,
    ScenarioFile,
    ScenarioSource,
    remember_scenario,
)
from polaris_planner.scene import ScenarioInfo, list_scenarios
from polaris_planner.scene.schema import Scenario
from polaris_planner.time_sampling import DT, US_PER_S

logger = logging.getLogger(__name__)

Candidate = Tuple[ScenarioSource, ScenarioHeader]


def _generate(recipes: List[GeneratedScenario]) -> List[Tuple[GeneratedScenario, Optional[Scenario], str]]:
    """Worker task: generate each recipe; a type/seed without a valid scenario is reported, not raised."""
    from polaris_planner.worlds import GenerationError

    results = []
    for recipe in recipes:
        try:
            results.append((recipe, recipe.load(), ""))
        except GenerationError as error:
            results.append((recipe, None, str(error)))
    return results


def _file_header(info: ScenarioInfo) -> ScenarioHeader:
    """Header of a file; iteration 0's time is the nominal one (the index does not read timestamps)."""
    start_us = info.start_timestamp_us + round(info.start_index * DT * US_PER_S)
    return ScenarioHeader(info.token, info.scenario_type, info.log_name, info.map_name, start_us)


class PolarisScenarioBuilder(AbstractScenarioBuilder):
    """Synthetic scenarios from a folder of scenario files, or generated from a seed."""

    def __init__(
        self,
        path: Optional[Union[str, Path]] = None,
        seed: int = 0,
        generate_per_type: int = 2,
        generate_types: Optional[Sequence[str]] = None,
        vehicle_parameters: Optional[VehicleParameters] = None,
        use_file_vehicle: bool = True,
        skip_invalid_files: bool = False,
        scenario_duration: float = DEFAULT_SCENARIO_DURATION,
        min_expert_future: float = DEFAULT_MIN_EXPERT_FUTURE,
        start_perturbation: Optional[Dict[str, float]] = None,
    ):
        """
        :param path: folder of scenario files (searched recursively); None generates scenarios instead.
        :param seed: seed of the generated stream (ignored with a path).
        :param generate_per_type: generated scenarios per type (ignored with a path).
        :param generate_types: types to generate, None for every type the generator supports.
        :param vehicle_parameters: the ego vehicle the devkit configures; nuBoard draws with it.
        :param use_file_vehicle: True simulates each log's own recorded ego geometry (the faithful
            choice); False applies `vehicle_parameters` to every scenario, as NuPlanScenarioBuilder does.
        :param skip_invalid_files: log and skip unreadable files instead of raising.
        :param scenario_duration: [s] simulated span from the scenario start, like the devkit's scenario
            mapping (15 s); shorter spans make quick checks. A shorter log is simulated for what it holds.
        :param min_expert_future: [s] log kept after the last simulated step of a short log (the
            devkit's log replay samples the expert every 0.5 s).
        :param start_perturbation: StartPerturbation fields (lateral, heading, speed, seed): start every
            scenario from a seeded random ego state off the log (recovery tests); None starts on it.
        """
        span = SimulationSpan(float(scenario_duration), float(min_expert_future))
        if path is None and generate_per_type < 1:
            raise ValueError(f"generate_per_type must be >= 1, got {generate_per_type}")
        if not use_file_vehicle and vehicle_parameters is None:
            raise ValueError("use_file_vehicle=False needs vehicle_parameters")
        self._path = None if path is None else str(path)
        self._seed = int(seed)
        self._generate_per_type = int(generate_per_type)
        self._generate_types = list(generate_types) if generate_types is not None else None
        self._vehicle_parameters = vehicle_parameters
        self._use_file_vehicle = use_file_vehicle
        self._skip_invalid_files = skip_invalid_files
        self._span = span
        self._map_sources: Dict[str, ScenarioSource] = {}
        self._perturbation = None if start_perturbation is None else StartPerturbation(**start_perturbation)

    @classmethod
    def get_scenario_type(cls) -> Type[AbstractScenario]:
        return PolarisScenario

    @property
    def repartition_strategy(self) -> RepartitionStrategy:
        """Every node builds the same list and takes its share (file-disk repartitioning reads nuPlan dbs)."""
        return RepartitionStrategy.INLINE

    def get_map_factory(self) -> AbstractMapFactory:
        if self._path is not None and not self._map_sources:
            for source, header in self._file_candidates():
                self._map_sources[map_key(header.map_name, header.token)] = source
        return PolarisMapFactory(self._map_sources)

    # ---- candidates ---------------------------------------------------------------------------------
    def _file_candidates(self) -> List[Candidate]:
        folder = Path(self._path)
        if not folder.is_dir():
            raise NotADirectoryError(f"scenario_builder.path={self._path}: no such folder")
        infos = list_scenarios(folder, skip_invalid=self._skip_invalid_files, progress=True)
        short = [info for info in infos if not self._simulatable(info)]
        if short:
            logger.warning(
                "skipping %d scenario files that cannot be simulated (< 2 s of history, or no step after the start "
                "with %.1f s of log after it; e.g. %s)", len(short), self._span.min_expert_future, short[0].path
            )
        skipped = {info.path for info in short}
        return [(ScenarioFile(str(info.path)), _file_header(info)) for info in infos if info.path not in skipped]

    def _simulatable(self, info: ScenarioInfo) -> bool:
        """2 s of history and at least one step to simulate within the span."""
        return info.simulatable and self._span.iterations(info.num_steps, info.start_index) >= 2

    def _recipes(self, scenario_filter: ScenarioFilter) -> List[GeneratedScenario]:
        """The generated stream, cut down by type and token before anything is generated."""
        from polaris_planner.worlds import supported_types
        from polaris_planner.worlds.generator import scenario_jobs, scenario_token

        available = supported_types()
        types = self._generate_types if self._generate_types is not None else available
        unknown = [t for t in types if t not in available]
        if unknown:
            raise ValueError(f"generate_types {unknown} are not generated; supported: {available}")
        jobs = scenario_jobs(self._generate_per_type * len(types), self._seed, types)
        stream = [GeneratedScenario(scenario_type, seed) for scenario_type, seed in jobs]
        types_wanted = set(scenario_filter.scenario_types) if scenario_filter.scenario_types is not None else None
        tokens = wanted_tokens(scenario_filter)
        return [
            recipe
            for recipe in stream
            if (types_wanted is None or recipe.scenario_type in types_wanted)
            and (tokens is None or scenario_token(recipe.scenario_type, recipe.seed) in tokens)
        ]

    def _generated_candidates(self, scenario_filter: ScenarioFilter, worker: WorkerPool) -> List[Candidate]:
        recipes = self._recipes(scenario_filter)
        if not recipes:
            return []
        logger.info("generating %d synthetic scenarios (seed %d)", len(recipes), self._seed)
        results = worker_map(worker, _generate, recipes)
        candidates = []
        for recipe, scenario, problem in results:
            if scenario is None:
                logger.warning("no scenario for %s: %s", recipe.describe(), problem)
                continue
            remember_scenario(recipe, scenario)
            candidates.append((recipe, ScenarioHeader.of(scenario)))
        return candidates

    # ---- AbstractScenarioBuilder --------------------------------------------------------------------
    def get_scenarios(self, scenario_filter: ScenarioFilter, worker: WorkerPool) -> List[AbstractScenario]:
        check_supported(scenario_filter)
        candidates = self._file_candidates() if self._path is not None else self._generated_candidates(scenario_filter, worker)
        for source, header in candidates:
            self._map_sources[map_key(header.map_name, header.token)] = source
        selected = select_by_header(candidates, lambda c: c[1], scenario_filter)
        if not selected:
            logger.warning("no synthetic scenario passes the filter: %s", explain_empty([c[1] for c in candidates], scenario_filter))
            return []
        vehicle = None if self._use_file_vehicle else self._vehicle_parameters
        scenario_dict: ScenarioDict = {}
        for source, header in selected:
            scenario = PolarisScenario(
                source,
                header,
                vehicle,
                single_frame=bool(scenario_filter.expand_scenarios),
                span=self._span,
            ) if self._perturbation is None else PerturbedStartScenario(
                source,
                header,
                vehicle,
                single_frame=bool(scenario_filter.expand_scenarios),
                span=self._span,
                perturbation=self._perturbation,
            )
            scenario_dict.setdefault(header.scenario_type, []).append(scenario)
        scenario_dict = apply_filters(scenario_dict, scenario_filter)
        scenarios = scenario_dict_to_list(scenario_dict, shuffle=scenario_filter.shuffle)
        logger.info("built %d synthetic scenarios from %d candidates", len(scenarios), len(candidates))
        return scenarios

