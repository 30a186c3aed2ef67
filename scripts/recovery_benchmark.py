"""Closed-loop scores from the logged start and from perturbed starts, side by side, per planner.

    OMP_NUM_THREADS=1 python scripts/recovery_benchmark.py --scenario-dir DIR --out OUT \
        --planners world_expert_planner idm_planner log_future_planner [--json]

Each (start, planner) pair is one devkit run of `run_benchmark.py`'s (non-reactive by default) into
OUT/<start>/<planner>; finished runs are read back, not repeated, so runs go one at a time and a
stopped benchmark resumes. The perturbed start is the scenario builder's `start_perturbation`
(seeded; lateral offset, heading change and speed factor drawn uniformly within the bounds given).
Printed: per planner the score from the log's start, from the perturbed start, their difference,
the per-metric means of both, and every failed simulation.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))

from run_benchmark import CHALLENGES, SHORT_NAMES, ChallengeResult, read_results, run_challenge  # noqa: E402

STARTS = ("logged", "perturbed")


def perturbation_override(lateral: float, heading: float, speed: float, seed: int) -> str:
    return f"scenario_builder.start_perturbation={{lateral:{lateral},heading:{heading},speed:{speed},seed:{seed}}}"


def run_or_read(start: str, planner: str, args: argparse.Namespace) -> ChallengeResult:
    """The finished run of `planner` from `start`, run now if it has no results yet."""
    out = (args.out / start / planner).resolve()
    output_dir = out / "exp" / "benchmark" / args.challenge / "sequential"
    if list((output_dir / "aggregator_metric").glob("*.parquet")):
        result = ChallengeResult(args.challenge, 0.0, 0, str(output_dir))
        read_results(result, output_dir, args.challenge)
        return result
    out.mkdir(parents=True, exist_ok=True)
    extra = list(args.override)
    if start == "perturbed":
        extra.append(perturbation_override(args.lateral, args.heading, args.speed, args.seed))
    return run_challenge(args.challenge, [planner], args.scenario_dir.resolve(), out, "sequential", extra)


def of_planner(values: Dict[str, object], planner: str, default: object) -> object:
    """The entry of a devkit planner name (`IDMPlanner`) for a config name (`idm_planner`); a run's only
    entry otherwise."""
    wanted = planner.replace("_", "").lower()
    for name, value in values.items():
        if name.replace("_", "").lower() == wanted:
            return value
    return next(iter(values.values())) if len(values) == 1 else default


def final_scores(result: ChallengeResult) -> Dict[str, float]:
    """Planner -> final score of a run (a failed simulation scoring 0)."""
    return {planner: score.score for planner, score in result.scores.items()}


def print_tables(results: Dict[str, Dict[str, ChallengeResult]], challenge: str) -> None:
    name = SHORT_NAMES[challenge]
    print(f"\n{'planner':<22}{name + ' logged start':>20}{name + ' perturbed':>20}{'difference':>12}")
    for planner, by_start in results.items():
        scores = [of_planner(final_scores(by_start[s]), planner, float("nan")) for s in STARTS]
        print(f"{planner:<22}{scores[0]:>20.4f}{scores[1]:>20.4f}{scores[1] - scores[0]:>12.4f}")
    print("\nper-metric means (logged start / perturbed start)")
    metrics = sorted({m for by_start in results.values() for r in by_start.values() for means in r.metric_means.values() for m in means})
    print(f"  {'metric':<34}" + "".join(f"{planner:>26}" for planner in results))
    for metric in metrics:
        cells = []
        for planner, by_start in results.items():
            values = [of_planner(by_start[s].metric_means, planner, {}).get(metric, float("nan")) for s in STARTS]
            cells.append(f"{values[0]:.3f} / {values[1]:.3f}")
        print(f"  {metric:<34}" + "".join(f"{c:>26}" for c in cells))
    failures = [
        (planner, start, f)
        for planner, by_start in results.items()
        for start, r in by_start.items()
        for f in r.failures
        if f["planner"].replace("_", "").lower() == planner.replace("_", "").lower()
    ]
    print(f"\nfailed simulations: {len(failures)}")
    for planner, start, failure in failures:
        print(f"  {planner} ({start} start) {failure['scenario']}: {failure['error']}")


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario-dir", type=Path, required=True, help="scenario files (e.g. run_benchmark's OUT/scenarios)")
    parser.add_argument("--out", type=Path, default=Path("runs/recovery"))
    parser.add_argument("--planners", nargs="+", default=["world_expert_planner", "idm_planner", "log_future_planner"])
    parser.add_argument("--challenge", default="closed_loop_nonreactive_agents", choices=CHALLENGES)
    parser.add_argument("--lateral", type=float, default=1.5, help="m, bound of the side offset")
    parser.add_argument("--heading", type=float, default=0.2, help="rad, bound of the heading change")
    parser.add_argument("--speed", type=float, default=0.3, help="bound of the relative speed change")
    parser.add_argument("--seed", type=int, default=0, help="seed of the perturbations")
    parser.add_argument("--override", action="append", default=[], help="extra Hydra override (repeatable)")
    parser.add_argument("--run-only", choices=STARTS, default=None, help="run (or read) only this start, print nothing")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.run_only:
        runs = [run_or_read(args.run_only, planner, args) for planner in args.planners]
        return 1 if any(r.failures or r.returncode != 0 for r in runs) else 0
    results: Dict[str, Dict[str, ChallengeResult]] = {}
    for planner in args.planners:
        results[planner] = {start: run_or_read(start, planner, args) for start in STARTS}
    if args.json:
        summary = {
            planner: {start: {"final_scores": final_scores(r), "metric_means": r.metric_means, "simulations": r.simulations,
                              "failures": r.failures} for start, r in by_start.items()}
            for planner, by_start in results.items()
        }
        print(json.dumps({"perturbation": vars(args) | {"scenario_dir": str(args.scenario_dir), "out": str(args.out)}, "results": summary},
                         indent=2, default=str))
    else:
        print(f"perturbed start: lateral <= {args.lateral} m, heading <= {args.heading} rad, speed x [1 -/+ {args.speed}], seed {args.seed}")
        print_tables(results, args.challenge)
    failed: List[bool] = [bool(r.failures) or r.returncode != 0 for by_start in results.values() for r in by_start.values()]
    return 1 if any(failed) else 0


if __name__ == "__main__":
    sys.exit(main())
