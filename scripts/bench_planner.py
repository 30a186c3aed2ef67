"""Per-step cost of PolarisPlanner (or the hybrid) in full closed-loop scenarios, and its memory over 1,000 steps.

    python scripts/bench_planner.py [--planner polaris_planner|polaris_hybrid_planner] [--checkpoint PATH]
        [--threads 2] [--steps 1000] [--json | --markdown]

The devkit's own closed-loop pieces drive the ego (the step time controller, non-reactive log agents,
the two-stage LQR controller of ego_controller/tracker/lqr_tracker.yaml with the kinematic bicycle
model, 2 s history buffer) through procedural scenarios (15 s, 150 steps each) from the synthetic
scenario builder.
- Timing: one full simulation per `--types` entry. Per step: total planner time (what the devkit's
  runner report calls compute_trajectory), feature building, inference, and conversion to the
  trajectory (for the hybrid: of all modes, their tracking and scoring, also given alone as `scoring`);
  medians and the total's 90th percentile; and the process CPU time per planner step (with one
  thread, about the wall time the step would take on an idle machine). The hybrid also reports how
  often it drove another mode than the network's top one, and braked.
- Memory: then `--steps` consecutive steps re-simulating the first scenario (a simulation worker's
  steady state; distinct scenarios load different amounts of log and map, which is not the planner's):
  resident set size after step 100 and after the last step (the ask: within 20 MB).
Without --checkpoint the shipped checkpoint is used, or, when the package has none yet, a randomly
initialised network of the nuPlan size (timings do not depend on the weights; the drive does). Real
nuPlan maps cannot be timed here (no map data on this machine): the map part of the features is
measured on procedural maps only.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

logger = logging.getLogger("bench_planner")

# planner -> (target, floor) of the median step, ms
TARGETS = {"polaris_planner": (40.0, 60.0), "polaris_hybrid_planner": (60.0, 60.0)}
MEMORY_BUDGET_MB = 20.0
EARLY_STEP = 100
DEFAULT_TYPES = ("near_multiple_vehicles", "starting_left_turn", "following_lane_with_lead",
                 "waiting_for_pedestrian_to_cross", "changing_lane", "stationary_in_traffic",
                 "starting_straight_traffic_light_intersection_traversal")


def resolve_checkpoint(path: str | None, scratch: Path) -> tuple[Path, str]:
    """The checkpoint to time and a note of where it came from."""
    from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, save_checkpoint
    from polaris_planner.features.config import FeatureConfig
    from polaris_planner.model.config import PolarisConfig
    from polaris_planner.model.polaris import Polaris

    if path:
        return Path(path), "given"
    if DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_CHECKPOINT, "shipped"
    torch.manual_seed(0)
    config = PolarisConfig.nuplan()
    target = save_checkpoint(scratch / "random_nuplan.pt", Polaris(config).state_dict(), config, FeatureConfig(),
                             {"trained_on": "nothing (random weights for timing)"})
    return target, "random weights, nuPlan size (no shipped checkpoint yet)"


def build_scenarios(types: Sequence[str], count: int, seed: int) -> List:
    from nuplan.planning.scenario_builder.scenario_filter import ScenarioFilter
    from nuplan.planning.utils.multithreading.worker_sequential import Sequential

    from polaris_planner.nuplan.scenario_builder.builder import PolarisScenarioBuilder

    per_type = -(-count // len(types))
    builder = PolarisScenarioBuilder(seed=seed, generate_per_type=per_type, generate_types=list(types))
    everything = ScenarioFilter(scenario_types=None, scenario_tokens=None, log_names=None, map_names=None,
                                num_scenarios_per_type=None, limit_total_scenarios=None, timestamp_threshold_s=None,
                                ego_displacement_minimum_m=None, expand_scenarios=False, remove_invalid_goals=False,
                                shuffle=False)
    scenarios = builder.get_scenarios(everything, Sequential())
    by_type: Dict[str, List] = {}
    for scenario in scenarios:
        by_type.setdefault(scenario.scenario_type, []).append(scenario)
    ordered = [s for rank in range(per_type) for t in types for s in by_type.get(t, [])[rank:rank + 1]]
    return ordered[:count]


def simulation_of(scenario):
    """The devkit's closed-loop setup of every official non-reactive experiment."""
    import nuplan.planning.script as devkit_script
    from hydra.utils import instantiate
    from nuplan.planning.simulation.controller.motion_model.kinematic_bicycle import KinematicBicycleModel
    from nuplan.planning.simulation.controller.two_stage_controller import TwoStageController
    from nuplan.planning.simulation.observation.tracks_observation import TracksObservation
    from nuplan.planning.simulation.simulation import Simulation
    from nuplan.planning.simulation.simulation_setup import SimulationSetup
    from nuplan.planning.simulation.simulation_time_controller.step_simulation_time_controller import (
        StepSimulationTimeController,
    )
    from omegaconf import OmegaConf

    config = Path(devkit_script.__file__).parent / "config" / "simulation" / "ego_controller" / "tracker"
    tracker = instantiate(OmegaConf.load(config / "lqr_tracker.yaml"))
    controller = TwoStageController(scenario, tracker, KinematicBicycleModel(scenario.ego_vehicle_parameters))
    setup = SimulationSetup(time_controller=StepSimulationTimeController(scenario),
                            observations=TracksObservation(scenario), ego_controller=controller, scenario=scenario)
    return Simulation(setup, simulation_history_buffer_duration=2.0)


def drive(planner, scenario, budget: int, on_step: Callable[[int], None]) -> Tuple[int, object, List[float]]:
    """Simulate `scenario` with `planner` for at most `budget` steps; returns the steps, the planner's
    report and the process CPU time of each planner step (a load-robust cost on one thread)."""
    simulation = simulation_of(scenario)
    planner.initialize(simulation.initialize())
    steps, cpu = 0, []
    while simulation.is_simulation_running() and steps < budget:
        planner_input = simulation.get_planner_input()
        started = time.process_time()
        trajectory = planner.compute_trajectory(planner_input)
        cpu.append(time.process_time() - started)
        simulation.propagate(trajectory)
        steps += 1
        on_step(steps)
    return steps, planner.generate_planner_report(), cpu


def run(args: argparse.Namespace) -> Dict:
    """Timing: one full simulation per scenario type. Memory: `--steps` consecutive steps re-simulating
    the first scenario, so that step 100 and the last step see the same scene and any growth is the
    planner's (distinct scenarios differ in how much log and map they load, which is not the planner's)."""
    import psutil  # a devkit dependency, like the planners: the output formatting needs neither

    from polaris_planner.nuplan.planning.simulation.planner.polaris_hybrid_planner import (
        PolarisHybridPlanner,
        PolarisHybridPlannerReport,
    )
    from polaris_planner.nuplan.planning.simulation.planner.polaris_planner import PolarisPlanner

    planner_class = PolarisHybridPlanner if args.planner == "polaris_hybrid_planner" else PolarisPlanner
    torch.set_num_threads(args.threads)
    process = psutil.Process(os.getpid())
    with tempfile.TemporaryDirectory() as scratch:
        checkpoint, origin = resolve_checkpoint(args.checkpoint, Path(scratch))
        scenarios = build_scenarios(args.types, len(args.types), args.seed)
        planner = planner_class(checkpoint_path=str(checkpoint), torch_threads=args.threads,
                                retain_freed_memory=not args.default_allocator)
        totals: Dict[str, List[float]] = {"total": [], "features": [], "inference": [], "conversion": [], "cpu": []}
        choices: Dict[str, List[float]] = {"scoring": [], "ranks": [], "braking": [], "centerline": []}
        fallbacks = 0
        started = time.perf_counter()
        with tqdm(total=len(scenarios), desc="timing (scenarios)", disable=args.json) as bar:
            for scenario in scenarios:
                _, report, cpu = drive(planner, scenario, sys.maxsize, lambda step: None)
                totals["cpu"] += cpu
                totals["total"] += report.compute_trajectory_runtimes
                totals["features"] += report.feature_building_runtimes
                totals["inference"] += report.inference_runtimes
                totals["conversion"] += report.conversion_runtimes
                if isinstance(report, PolarisHybridPlannerReport):
                    choices["scoring"] += report.scoring_runtimes
                    choices["ranks"] += report.driven_mode_ranks
                    choices["braking"] += report.braking_steps
                    choices["centerline"] += report.centerline_steps
                fallbacks += int(sum(report.fallback_steps))
                bar.update()
        timing_wall = time.perf_counter() - started
        rss: Dict[str, float] = {}
        done = 0
        with tqdm(total=args.steps, desc="memory (steps)", disable=args.json) as bar:
            while done < args.steps:
                def on_step(step: int, offset: int = done) -> None:
                    bar.update()
                    if offset + step == EARLY_STEP:
                        rss["after_100"] = process.memory_info().rss / 2**20
                steps, report, _ = drive(planner, scenarios[0], args.steps - done, on_step)
                fallbacks += int(sum(report.fallback_steps))
                done += steps
        rss["after_last"] = process.memory_info().rss / 2**20
    median = {name: 1000.0 * statistics.median(values) for name, values in totals.items()}
    p90 = 1000.0 * statistics.quantiles(totals["total"], n=10)[-1]
    hybrid = {}
    if choices["scoring"]:
        median["scoring"] = 1000.0 * statistics.median(choices["scoring"])
        hybrid = {"other_than_top_mode": sum(r > 0 for r in choices["ranks"]) / len(choices["ranks"]),
                  "braking": sum(choices["braking"]) / len(choices["braking"]),
                  "network_driven": 1.0 - sum(choices["centerline"]) / len(choices["centerline"])}
    target, floor = TARGETS[args.planner]
    return {
        "planner": args.planner,
        "checkpoint": origin,
        "threads": args.threads,
        "retain_freed_memory": not args.default_allocator,
        "timing_steps": len(totals["total"]),
        "timing_scenarios": [scenario.scenario_type for scenario in scenarios],
        "timing_wall_s": timing_wall,
        "memory_steps": done,
        "fallback_steps": fallbacks,
        "step_ms": {"median": median["total"], "p90": p90, "features": median["features"],
                    "inference": median["inference"], "conversion": median["conversion"], "cpu": median["cpu"],
                    **({"scoring": median["scoring"]} if "scoring" in median else {})},
        "steps_share": hybrid,
        "memory_mb": {**rss, "growth": rss["after_last"] - rss["after_100"]},
        "target_ms": target,
        "floor_ms": floor,
        "load_average": os.getloadavg()[0],
    }


def markdown(result: Dict) -> str:
    """The docs' table of one run: per-step medians (ms), the total's p90, memory growth, fallbacks."""
    from polaris_planner.evaluation.markdown import markdown_table

    ms = result["step_ms"]
    row = [result["planner"], result["threads"], f"{result['load_average']:.1f}", f"**{ms['median']:.1f}**",
           f"{ms['p90']:.1f}", f"{ms['features']:.1f}", f"{ms['inference']:.1f}", f"{ms['conversion']:.1f}",
           f"{result['memory_mb']['growth']:+.1f} MB over {result['memory_steps']} steps", result["fallback_steps"]]
    return markdown_table(["planner", "threads", "load average", "median", "p90", "features", "inference",
                           "conversion", "memory", "fallback steps"], [row])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--planner", choices=sorted(TARGETS), default="polaris_planner",
                        help="polaris_planner (the top mode, the paper's method) or polaris_hybrid_planner (modes scored)")
    parser.add_argument("--checkpoint", default=None, help="checkpoint to time (default: shipped, else random)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the target is for 2)")
    parser.add_argument("--steps", type=int, default=1000, help="consecutive planner steps of the memory phase")
    parser.add_argument("--types", nargs="+", default=list(DEFAULT_TYPES),
                        help="scenario types of the timing phase (one 15 s simulation each; the first is re-used "
                             "for the memory phase)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave glibc's malloc settings as they are (planner option retain_freed_memory=false)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table")
    args = parser.parse_args()
    if args.steps <= EARLY_STEP:
        parser.error(f"--steps must exceed {EARLY_STEP} (memory is compared with step {EARLY_STEP})")
    logging.basicConfig(level=logging.WARNING)
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return
    if args.markdown:
        print(markdown(result))
        return
    ms = result["step_ms"]
    memory = result["memory_mb"]
    print(f"{result['planner']}, {result['timing_steps']} closed-loop steps over "
          f"{len(result['timing_scenarios'])} scenarios "
          f"({result['checkpoint']} checkpoint, {result['threads']} threads, "
          f"load average {result['load_average']:.1f})")
    print(f"  per step median {ms['median']:.1f} ms (p90 {ms['p90']:.1f}): features {ms['features']:.1f}, "
          f"inference {ms['inference']:.1f}, conversion {ms['conversion']:.1f}; process CPU time {ms['cpu']:.1f}")
    if "scoring" in ms:
        share = result["steps_share"]
        print(f"  of the conversion, all candidates' building, conversion, tracking and scoring {ms['scoring']:.1f} ms; "
              f"drove another candidate than the top mode in {100 * share['other_than_top_mode']:.0f} % of steps, a "
              f"network mode in {100 * share['network_driven']:.0f} %, braked in {100 * share['braking']:.0f} %")
    target, floor = result["target_ms"], result["floor_ms"]
    if ms["median"] <= target:
        verdict = "meets"
    else:
        verdict = "within the floor of" if ms["median"] <= floor else "misses"
    print(f"  {verdict} the target {target:.0f} ms (floor {floor:.0f} ms)")
    print(f"  memory: {memory['after_100']:.1f} MB after step {EARLY_STEP}, "
          f"{memory['after_last']:.1f} MB after step {result['memory_steps']} "
          f"(growth {memory['growth']:+.1f} MB, budget {MEMORY_BUDGET_MB:.0f} MB)")
    print(f"  safe-stop fallbacks: {result['fallback_steps']}; timing phase wall {result['timing_wall_s']:.1f} s")


if __name__ == "__main__":
    main()
