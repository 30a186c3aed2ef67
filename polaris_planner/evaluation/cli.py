"""`polaris-planner evaluate` and `polaris-planner demo`: argument parsing and printing only."""

from __future__ import annotations

import argparse
import functools
import json
import logging
import sys
from pathlib import Path
from typing import Callable, Optional

import torch

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT

logger = logging.getLogger(__name__)


def _threads(count: Optional[int]) -> None:
    if count:
        torch.set_num_threads(count)


def _reporting_bad_input(command: str, work: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run `work`; a missing or unusable checkpoint, scenario folder or generated world becomes a
    one-line message and exit code 2 instead of a traceback."""
    from polaris_planner.checkpoints import CheckpointError
    from polaris_planner.worlds import GenerationError

    try:
        return work(args)
    except (CheckpointError, FileNotFoundError, GenerationError) as error:
        print(f"polaris-planner {command}: error: {error}", file=sys.stderr)
        return 2


def add_evaluate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "evaluate", help="open-loop metrics of Polaris and two baselines on held-out scenario files",
        description="minADE/minFDE (k=1, 6), miss rate, brier-minFDE and nuPlan's open-loop score for Polaris, "
        "constant velocity and lane following, on every frame (default: each second) of every scenario.",
    )
    parser.add_argument("--data", type=Path, required=True, help="folder of held-out *.polaris.npz files")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help=f"Polaris checkpoint (default: the shipped {DEFAULT_CHECKPOINT.name})")
    parser.add_argument("--baselines-only", action="store_true", help="score the two baselines only")
    parser.add_argument("--frame-interval", type=float, default=1.0, help="seconds between scored frames")
    parser.add_argument("--max-frames", type=int, default=0, help="frames per scenario at most (0 = all)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by method instead of the table")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table instead")
    parser.set_defaults(func=functools.partial(_reporting_bad_input, "evaluate", run_evaluate))
    return parser


def run_evaluate(args: argparse.Namespace) -> int:
    from polaris_planner.checkpoints import load_model
    from polaris_planner.evaluation.evaluate import EvaluationConfig, evaluate_files, format_markdown, format_table
    from polaris_planner.evaluation.frames import FrameConfig, scenario_files
    from polaris_planner.features.config import FeatureConfig

    _threads(args.threads)
    files = scenario_files(args.data)
    model, features = None, FeatureConfig()
    if not args.baselines_only:
        model, checkpoint = load_model(args.checkpoint or DEFAULT_CHECKPOINT)
        features = checkpoint.feature_config
    config = EvaluationConfig(frames=FrameConfig(args.frame_interval, args.max_frames), batch_size=args.batch_size)
    report = evaluate_files(files, features, model, config)
    if args.json:
        print(json.dumps(report.as_json()))
    elif args.markdown:
        print(format_markdown(report.metrics))
    else:
        print(f"{report.num_frames} frames of {report.num_scenarios} scenarios from {args.data}")
        print(format_table(report.metrics))
    return 0


def add_demo_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "demo", help="generate a few scenarios, plan with the shipped checkpoint, print metrics, write PNGs",
        description="Runs on a fresh machine: procedural scenarios -> Polaris (shipped checkpoint, trained on "
        "procedural worlds, not nuPlan) -> open-loop metrics and one polar + Cartesian PNG per scenario.",
    )
    parser.add_argument("--out", type=Path, default=Path("polaris_demo"), help="folder for the PNGs and scenarios")
    parser.add_argument("--num", type=int, default=4, help="number of scenarios")
    parser.add_argument("--seed", type=int, default=0, help="first generator seed")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help=f"Polaris checkpoint (default: the shipped {DEFAULT_CHECKPOINT.name})")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by method instead of the table")
    parser.set_defaults(func=functools.partial(_reporting_bad_input, "demo", run_demo))
    return parser


def run_demo(args: argparse.Namespace) -> int:
    from polaris_planner.evaluation.demo import DemoConfig, run

    _threads(args.threads)
    result = run(DemoConfig(out_dir=args.out, num_scenarios=args.num, seed=args.seed,
                            checkpoint=args.checkpoint or DEFAULT_CHECKPOINT))
    print(f"note: the network was trained on {result.trained_on}; these are not nuPlan results", file=sys.stderr)
    if args.json:
        print(json.dumps(result.report.as_json()))
    else:
        from polaris_planner.evaluation.evaluate import format_table

        print(f"Polaris checkpoint {result.checkpoint} (trained on: {result.trained_on})")
        print(f"{result.report.num_frames} frames of {result.report.num_scenarios} generated scenarios")
        print(format_table(result.report.metrics))
        print("figures:\n" + "\n".join(f"  {p}" for p in result.figures))
    return 0
