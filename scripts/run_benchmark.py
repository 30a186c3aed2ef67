"""Run planners on procedural scenarios in the devkit's three challenges and print one table.

    python scripts/run_benchmark.py --per-type 2 --worker sequential \
        --planners log_future_planner idm_planner pdm_closed_planner [--json]

Scenarios are generated once into `<out>/scenarios` (or read from --scenario-dir) and every challenge
runs the devkit's own `run_simulation` (through `nuplan_run_simulation`) with all planners at once.
Printed: planner x challenge final scores over the same scenarios for every planner, a failed
simulation scoring 0 (`run_scores.score_run`), with the devkit aggregator's own final score beside
where it differs and each planner's count of failed simulations; per-metric means over succeeded
simulations; every failed simulation with the error message from the devkit's runner report; wall
times. `--json` prints one JSON object instead (both scores per planner and challenge); `--markdown`
prints the final scores as the docs' table. `--read-results` runs nothing and reads the results an
earlier run left in `--out` (the same `--challenges` and `--worker`), e.g. to print its table:
    python scripts/run_benchmark.py --out runs/benchmark --read-results --markdown
Extra planners that are not config names can be given as Hydra overrides, e.g.
    --override '+planner.braking_planner._target_=polaris_planner.nuplan.braking_planner.BrakingPlanner'
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Dict, List, Optional, Sequence

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tqdm import tqdm  # noqa: E402

if TYPE_CHECKING:  # pandas comes with the devkit, which main() checks for first
    from polaris_planner.nuplan.planning.metrics.run_scores import PlannerRunScore

logger = logging.getLogger("run_benchmark")

CHALLENGES = ("open_loop_boxes", "closed_loop_nonreactive_agents", "closed_loop_reactive_agents")
SHORT_NAMES = {"open_loop_boxes": "OLS", "closed_loop_nonreactive_agents": "NR-CLS", "closed_loop_reactive_agents": "R-CLS"}
DEFAULT_PLANNERS = ("log_future_planner", "idm_planner", "pdm_closed_planner")
# Columns of the aggregate table that are bookkeeping, not metrics.
NON_METRIC_COLUMNS = {"scenario", "log_name", "scenario_type", "num_scenarios", "planner_name", "aggregator_type", "score"}


@dataclass
class ChallengeResult:
    challenge: str
    wall_s: float
    returncode: int
    output_dir: str
    scores: Dict[str, PlannerRunScore] = field(default_factory=dict)  # planner -> final scores, failures
    metric_means: Dict[str, Dict[str, float]] = field(default_factory=dict)  # planner -> metric -> mean
    simulations: int = 0
    failures: List[Dict[str, str]] = field(default_factory=list)  # scenario, planner, error
    log_tail: str = ""


def generate_scenarios(folder: Path, per_type: int, seed: int, types: Optional[Sequence[str]]) -> List[str]:
    """Write the builder's generated stream as files (the same scenarios `generate_per_type` would build)."""
    from polaris_planner.nuplan.scenario_builder.source import GeneratedScenario
    from polaris_planner.scene import save_scenario
    from polaris_planner.worlds import GenerationError, supported_types
    from polaris_planner.worlds.generator import scenario_jobs

    types = list(types) if types else supported_types()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    recipes = [GeneratedScenario(t, s) for t, s in scenario_jobs(per_type * len(types), seed, types)]
    for recipe in tqdm(recipes, desc="generating scenarios", unit="scenario"):
        try:
            scenario = recipe.load()
        except GenerationError as error:
            logger.warning("skipping %s: %s", recipe.describe(), error)
            continue
        save_scenario(scenario, folder / f"{scenario.metadata.token}.polaris.npz")
        written.append(scenario.metadata.scenario_type)
    return written


def run_challenge(
    challenge: str, planners: Sequence[str], scenario_dir: Path, out: Path, worker: str, extra: Sequence[str]
) -> ChallengeResult:
    """One devkit run of every planner in one challenge; results read back from its output folder."""
    uid = f"{worker}"
    overrides = [
        f"+simulation={challenge}",
        f"planner=[{','.join(planners)}]" if planners else "planner=[]",
        "scenario_builder=polaris_synthetic",
        f"scenario_builder.path={scenario_dir}",
        "scenario_filter=all_scenarios",
        f"worker={worker}",
        f"group={out / 'exp'}",
        "experiment_name=benchmark",
        f"experiment_uid={uid}",
        "main_callback=[time_callback,metric_file_callback,metric_aggregator_callback]",  # + ours: failures scored 0
        *extra,
    ]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env.setdefault("NUPLAN_EXP_ROOT", str(out / "exp"))
    log_path = out / f"{challenge}.{worker}.log"
    start = time.perf_counter()
    with open(log_path, "w") as log:
        process = subprocess.run(
            [sys.executable, "-m", "polaris_planner.nuplan.script", "simulation", *overrides],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=out,
        )
    output_dir = out / "exp" / "benchmark" / challenge / uid
    result = ChallengeResult(challenge, time.perf_counter() - start, process.returncode, str(output_dir))
    result.log_tail = "\n".join(log_path.read_text(errors="replace").splitlines()[-15:])
    read_results(result, output_dir, challenge)
    return result


def read_results(result: ChallengeResult, output_dir: Path, challenge: str) -> None:
    import pandas as pd

    from polaris_planner.nuplan.planning.metrics.run_scores import per_scenario_rows, score_run, succeeded_simulations

    report_path = output_dir / "runner_report.parquet"
    tables = sorted((output_dir / "aggregator_metric").glob(f"{challenge}_weighted_average_metrics_*.parquet"))
    if not report_path.is_file():
        return
    report = pd.read_parquet(report_path)
    result.simulations = len(report)
    for row in report[~report["succeeded"]].itertuples():
        result.failures.append({"scenario": row.scenario_name, "planner": row.planner_name, "error": str(row.error_message)})
    if not tables:
        return
    frame = pd.read_parquet(tables[-1])
    result.scores = score_run(frame, report)
    succeeded = succeeded_simulations(report)
    rows = per_scenario_rows(frame)
    rows = rows[[(s, p) in succeeded for s, p in zip(rows["scenario"], rows["planner_name"])]]
    metrics = [c for c in frame.columns if c not in NON_METRIC_COLUMNS and rows[c].notna().any()]
    for planner, planner_rows in rows.groupby("planner_name"):
        result.metric_means[planner] = {metric: float(planner_rows[metric].astype(float).mean()) for metric in metrics}
        result.metric_means[planner]["score"] = float(planner_rows["score"].astype(float).mean())


def score_cells(score: Optional[PlannerRunScore]) -> str:
    """One challenge's cells of a planner's row: our score, the devkit's where it differs, failures."""
    if score is None:
        return f"{'-':>8}{'':>9}{'-':>8}"
    devkit = "" if not score.devkit_differs else ("-" if score.devkit_score is None else f"{score.devkit_score:.4f}")
    return f"{score.score:>8.4f}{devkit:>9}{f'{score.failed}/{score.scenarios}':>8}"


def markdown_scores(results: List[ChallengeResult]) -> str:
    """The docs' table: one row per planner, its final score in each challenge (a failed simulation
    scores 0), then its failed simulations over all challenges."""
    from polaris_planner.evaluation.markdown import markdown_table

    planners = sorted({p for r in results for p in r.scores})
    rows = []
    for planner in planners:
        scores = [r.scores.get(planner) for r in results]
        cells = ["-" if score is None else f"{score.score:.4f}" for score in scores]
        failed = sum(score.failed for score in scores if score is not None)
        simulations = sum(score.scenarios for score in scores if score is not None)
        rows.append([planner, *cells, f"{failed}/{simulations}"])
    return markdown_table(["planner", *(SHORT_NAMES[r.challenge] for r in results), "failed"], rows)


def read_earlier_run(out: Path, challenges: Sequence[str], worker: str) -> List[ChallengeResult]:
    """The results an earlier run left in `out` (challenges without an output folder are left out)."""
    results = []
    for challenge in challenges:
        output_dir = out / "exp" / "benchmark" / challenge / worker
        if output_dir.is_dir():
            result = ChallengeResult(challenge, 0.0, 0, str(output_dir))
            read_results(result, output_dir, challenge)
            results.append(result)
    return results


def print_table(results: List[ChallengeResult], scenarios: int, worker: str, total_s: float) -> None:
    planners = sorted({p for r in results for p in r.scores} | {f["planner"] for r in results for f in r.failures})
    print(f"\n{scenarios} procedural scenarios, worker={worker}")
    print("final score over every scenario (a failed simulation scores 0); devkit: the devkit aggregator's")
    print("final score where it differs (it averages the scenarios with metric rows); failed: failed simulations")
    header = f"{'planner':<22}" + "".join(f"{SHORT_NAMES[r.challenge]:>8}{'devkit':>9}{'failed':>8}" for r in results)
    print(header)
    print("-" * len(header))
    for planner in planners:
        print(f"{planner:<22}" + "".join(score_cells(r.scores.get(planner)) for r in results))
    for r in results:
        print(f"\n{SHORT_NAMES[r.challenge]} ({r.challenge}): per-metric means over succeeded simulations")
        metrics = sorted({m for means in r.metric_means.values() for m in means})
        if not metrics:
            print(f"  no metric table (exit code {r.returncode}); log tail:\n{r.log_tail}")
            continue
        width = max(len(p) for p in r.metric_means) + 2
        name_width = max(len(m) for m in metrics) + 2
        print(" " * (name_width + 2) + "".join(f"{p:>{width}}" for p in r.metric_means))
        for metric in metrics:
            values = "".join(f"{r.metric_means[p].get(metric, float('nan')):>{width}.4f}" for p in r.metric_means)
            print(f"  {metric:<{name_width}}{values}")
    failures = [(r.challenge, f) for r in results for f in r.failures]
    print(f"\nfailed simulations: {len(failures)} of {sum(r.simulations for r in results)}")
    for challenge, failure in failures:
        print(f"  {SHORT_NAMES[challenge]} {failure['planner']} {failure['scenario']}: {failure['error']}")
    print("\nwall time: " + ", ".join(f"{SHORT_NAMES[r.challenge]} {r.wall_s:.0f} s" for r in results) + f", total {total_s:.0f} s")


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--planners", nargs="*", default=list(DEFAULT_PLANNERS), help="planner config names")
    parser.add_argument("--challenges", nargs="+", default=list(CHALLENGES), choices=CHALLENGES)
    parser.add_argument("--per-type", type=int, default=2, help="generated scenarios per type")
    parser.add_argument("--types", nargs="*", default=None, help="scenario types (default: all supported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario-dir", type=Path, default=None, help="use these scenario files instead of generating")
    parser.add_argument("--worker", default="sequential", choices=["sequential", "ray_distributed", "single_machine_thread_pool"])
    parser.add_argument("--out", type=Path, default=Path("runs/benchmark"))
    parser.add_argument("--override", action="append", default=[], help="extra Hydra override (repeatable)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--markdown", action="store_true", help="print the final scores as the docs' markdown table")
    parser.add_argument("--read-results", action="store_true",
                        help="run nothing: read the results an earlier run left in --out")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    from polaris_planner.nuplan.devkit import DEVKIT_MISSING_MESSAGE, devkit_available

    if not devkit_available():
        print(DEVKIT_MISSING_MESSAGE, file=sys.stderr)
        return 2
    out = args.out.resolve()
    if args.read_results:
        results = read_earlier_run(out, args.challenges, args.worker)
        if not results:
            print(f"no results of worker={args.worker} under {out / 'exp' / 'benchmark'}", file=sys.stderr)
            return 2
        if args.json:
            print(json.dumps({"worker": args.worker, "challenges": [asdict(r) for r in results]}, indent=2))
        elif args.markdown:
            print(markdown_scores(results))
        else:
            print_table(results, max((s.scenarios for r in results for s in r.scores.values()), default=0), args.worker, 0.0)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if args.scenario_dir is not None:
        scenario_dir = args.scenario_dir.resolve()
        from polaris_planner.scene import list_scenarios

        types = [info.scenario_type for info in list_scenarios(scenario_dir)]
    else:
        scenario_dir = out / "scenarios"
        types = generate_scenarios(scenario_dir, args.per_type, args.seed, args.types)
    generation_s = time.perf_counter() - start
    results = [
        run_challenge(challenge, args.planners, scenario_dir, out, args.worker, args.override)
        for challenge in tqdm(args.challenges, desc="challenges", unit="challenge")
    ]
    total_s = time.perf_counter() - start
    if args.json:
        summary = {
            "scenarios": len(types),
            "scenario_types": sorted(set(types)),
            "worker": args.worker,
            "generation_s": generation_s,
            "total_s": total_s,
            "challenges": [asdict(r) for r in results],
        }
        print(json.dumps(summary, indent=2))
    elif args.markdown:
        print(markdown_scores(results))
    else:
        print(f"scenario types ({len(set(types))}): {', '.join(sorted(set(types)))}; generation {generation_s:.0f} s")
        print_table(results, len(types), args.worker, total_s)
    return 0 if all(r.returncode == 0 and not r.failures for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
