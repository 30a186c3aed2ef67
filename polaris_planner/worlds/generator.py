"""Public entry points: one scenario of a type from a seed, or a deterministic stream of many.

An attempt builds the type's plan from a sub-seed, simulates 25 s jointly, exports the log to global
coordinates and puts it through the sanity checks and the type's behaviour test. A failing attempt
is discarded and the next sub-seed tried, so nothing that fails a check is ever returned.
"""

from __future__ import annotations

import hashlib
import math
import logging
from multiprocessing import get_context
from typing import Iterator, List, Optional, Sequence, Tuple

import numpy as np

from polaris_planner.scene.schema import Scenario, ScenarioMetadata
from polaris_planner.time_sampling import FUTURE_STEPS, HISTORY_STEPS, SIMULATION_STEPS
from polaris_planner.worlds.behaviours import behaviour_problems
from polaris_planner.worlds.checks import check_scenario
from polaris_planner.worlds.config import WorldConfig
from polaris_planner.worlds.export import export_scenario
from polaris_planner.worlds.mapbuild import MapBuildError
from polaris_planner.worlds.observation import observe
from polaris_planner.worlds.scenarios import BUILDERS, PlanError
from polaris_planner.worlds.simulation import Simulation

logger = logging.getLogger(__name__)

SCENARIO_TYPES: Tuple[str, ...] = (
    "following_lane_with_lead",
    "stopping_with_lead",
    "starting_left_turn",
    "starting_right_turn",
    "starting_straight_traffic_light_intersection_traversal",
    "changing_lane",
    "high_lateral_acceleration",
    "high_magnitude_speed",
    "low_magnitude_speed",
    "near_multiple_vehicles",
    "stationary_in_traffic",
    "behind_long_vehicle",
    "waiting_for_pedestrian_to_cross",
    "traversing_pickup_dropoff",
)
TOTAL_STEPS = HISTORY_STEPS + SIMULATION_STEPS + FUTURE_STEPS + 1
REALISM_STREAM = 27  # the realism properties' own random streams: [seed, type, attempt, this, property]


class GenerationError(RuntimeError):
    """No attempt produced a scenario that passed every check."""


def supported_types() -> List[str]:
    """Scenario types this generator can build (nuPlan's 14 challenge types)."""
    return [t for t in SCENARIO_TYPES if t in BUILDERS]


def scenario_token(scenario_type: str, seed: int) -> str:
    """A 16-hex-digit token, like nuPlan's, that depends only on the type and the seed."""
    return hashlib.sha256(f"{scenario_type}:{seed}".encode()).hexdigest()[:16]


def _check_request(scenario_type: str, seed: int) -> None:
    if scenario_type not in BUILDERS:
        raise ValueError(f"unknown scenario type {scenario_type!r}; supported: {', '.join(supported_types())}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def attempt_scenario(scenario_type: str, seed: int, attempt: int, config: Optional[WorldConfig] = None) -> Scenario:
    """The `attempt`-th try at a scenario of `scenario_type` from `seed`, as built, before any check:
    what `generate_scenario` puts through the checks (tests use it to see what the filter rejects).
    Raises MapBuildError or PlanError when the attempt cannot be built."""
    _check_request(scenario_type, seed)
    config = config or WorldConfig()
    rng = np.random.default_rng([int(seed), list(BUILDERS).index(scenario_type), attempt])
    return _attempt(scenario_type, int(seed), rng, config)


def generate_scenario(scenario_type: str, seed: int, config: Optional[WorldConfig] = None) -> Scenario:
    """A scenario of `scenario_type` from `seed`: the same inputs always give bit-identical arrays."""
    _check_request(scenario_type, seed)
    config = config or WorldConfig()
    problems: List[str] = []
    for attempt in range(config.max_attempts):
        try:
            scenario = attempt_scenario(scenario_type, seed, attempt, config)
        except (MapBuildError, PlanError) as error:
            problems = [str(error)]
            logger.debug("%s seed %d attempt %d: %s", scenario_type, seed, attempt, error)
            continue
        problems = check_scenario(scenario, config) + behaviour_problems(scenario, config)
        if not problems:
            # recorded-log properties change what is observed of the checked world, never the world
            if not config.realism.enabled:
                return scenario
            return observe(scenario, config, (int(seed), list(BUILDERS).index(scenario_type), attempt, REALISM_STREAM))
        logger.debug("%s seed %d attempt %d rejected: %s", scenario_type, seed, attempt, problems)
    raise GenerationError(
        f"no valid {scenario_type} scenario for seed {seed} in {config.max_attempts} attempts; last problems: {problems}"
    )


def _attempt(scenario_type: str, seed: int, rng: np.random.Generator, config: WorldConfig) -> Scenario:
    plan = BUILDERS[scenario_type](rng, config)
    topo = plan.topology
    simulation = Simulation(topo.world, plan.cast, topo.crossings, plan.signal_plan, config, TOTAL_STEPS)
    log = simulation.run()
    ego_path = simulation.vehicles[0].path
    goal_xy, goal_tangent = ego_path.sample(np.array(ego_path.end))
    goal = np.array([goal_xy[0], goal_xy[1], math.atan2(goal_tangent[1], goal_tangent[0])])
    token = scenario_token(scenario_type, seed)
    metadata = ScenarioMetadata(
        token=token,
        scenario_type=scenario_type,
        log_name=f"polaris-worlds.{topo.name}.{seed:010d}",
        map_name=f"polaris-worlds.{topo.name}.{token[:8]}",
        seed=seed,
    )
    return export_scenario(topo, plan.cast, log, metadata, HISTORY_STEPS, goal, config, rng)


def scenario_seed(seed: int, index: int) -> int:
    """Seed of the `index`-th scenario of a stream started from `seed`."""
    return int.from_bytes(hashlib.sha256(f"{seed}/{index}".encode()).digest()[:4], "little")


def scenario_jobs(num: int, seed: int, types: Optional[Sequence[str]] = None) -> List[Tuple[str, int]]:
    """(type, seed) of the scenarios of a stream: `num` of them cycling through `types` (default: all)."""
    types = list(types) if types else supported_types()
    for scenario_type in types:
        _check_request(scenario_type, 0)
    if num < 0:
        raise ValueError(f"num must be >= 0, got {num}")
    return [(types[i % len(types)], scenario_seed(seed, i)) for i in range(num)]


def _job(args: Tuple[str, int, Optional[WorldConfig]]) -> Scenario:
    scenario_type, seed, config = args
    return generate_scenario(scenario_type, seed, config)


def generate_scenarios(
    num: int,
    seed: int,
    types: Optional[Sequence[str]] = None,
    workers: int = 1,
    config: Optional[WorldConfig] = None,
) -> Iterator[Scenario]:
    """`num` scenarios cycling through `types` (default: all), in a fixed order whatever `workers` is."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    jobs = [(scenario_type, scenario_seed_, config) for scenario_type, scenario_seed_ in scenario_jobs(num, seed, types)]
    if workers == 1:
        for job in jobs:
            yield _job(job)
        return
    with get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(_job, jobs, chunksize=1)
