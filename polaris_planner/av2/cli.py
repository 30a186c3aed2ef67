"""`polaris-planner av2 ...`: preprocess, train, eval, submit, ensemble, convert.

`add_av2_parser(subparsers)` registers the command group on the project's top-level parser; every
subcommand prints a human-readable summary and, with --json, one JSON object instead.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any, Dict, List

from polaris_planner.av2.cache import preprocess
from polaris_planner.av2.dataset import Av2Dataset, LoaderConfig
from polaris_planner.av2.ensemble import EnsembleConfig, ensemble_submissions
from polaris_planner.av2.features import Av2FeatureConfig
from polaris_planner.model.config import PolarisConfig
from polaris_planner.training.cli import apply_overrides

logger = logging.getLogger(__name__)


def add_av2_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `av2` command group to a top-level parser's subparsers."""
    parser = subparsers.add_parser("av2", help="Argoverse 2 motion forecasting: preprocess, train, eval, submit")
    parser.set_defaults(func=run_av2)
    commands = parser.add_subparsers(dest="av2_command", required=True)

    p = commands.add_parser("preprocess", help="AV2 scenario folders -> cache of network inputs")
    p.add_argument("--raw", type=Path, required=True, help="a split folder of the AV2 download (e.g. .../val)")
    p.add_argument("--out", type=Path, required=True, help="cache folder (resumed when it exists)")
    p.add_argument("--centers", choices=("focal", "scored"), default="focal",
                   help="also cache one sample per scored track (needed for multi-agent eval/submit)")
    p.add_argument("--workers", type=int, default=0, help="worker processes (0: this process)")
    p.add_argument("--limit", type=int, default=None, help="only the first N scenarios (trials)")
    p.add_argument("--published-inputs", action="store_true",
                   help="inputs as the authors' code made them (for their converted checkpoints)")
    _common(p)
    p.set_defaults(av2_handler=_preprocess)

    p = commands.add_parser("train", help="train Polaris on a training cache (paper settings by default)")
    p.add_argument("--train-cache", type=Path, required=True)
    p.add_argument("--val-cache", type=Path, default=None)
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints/, csv/, polaris.pt")
    p.add_argument("--epochs", type=int, default=80)
    p.add_argument("--warmup-epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--weight-decay", type=float, default=1e-2)
    p.add_argument("--batch-size", type=int, default=6, help="per device")
    p.add_argument("--devices", type=int, default=1, help="more than one trains with DDP")
    p.add_argument("--num-nodes", type=int, default=1)
    p.add_argument("--accelerator", default="auto")
    p.add_argument("--precision", default="32-true")
    p.add_argument("--num-workers", type=int, default=4, help="data loader workers per device")
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--max-steps", type=int, default=-1, help="stop after N optimiser steps (smoke runs)")
    p.add_argument("--bidirectional", action="store_true", help="bidirectional Mamba (as the authors' release)")
    p.add_argument("--model-option", action="append", default=[], metavar="KEY=VALUE",
                   help="override a PolarisConfig field (repeatable), e.g. hidden_dim=64")
    p.add_argument("--resume", default=None, help="a Lightning checkpoint, or 'last' for the run's last one")
    _common(p)
    p.set_defaults(av2_handler=_train)

    for name, help_text in (("eval", "leaderboard metrics of a checkpoint on a validation cache"),
                            ("submit", "write a challenge submission file")):
        p = commands.add_parser(name, help=help_text)
        p.add_argument("--cache", type=Path, required=True)
        p.add_argument("--checkpoint", type=Path, required=True)
        p.add_argument("--multi-agent", action="store_true", help="6 joint worlds over the scored tracks")
        p.add_argument("--batch-size", type=int, default=32)
        p.add_argument("--num-workers", type=int, default=2)
        p.add_argument("--device", default="cpu")
        if name == "submit":
            p.add_argument("--out", type=Path, required=True, help="submission parquet file")
        _common(p)
        p.set_defaults(av2_handler=_eval if name == "eval" else _submit)

    p = commands.add_parser("ensemble", help="k-means ensemble of several submission files (paper appendix)")
    p.add_argument("--inputs", type=Path, nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    _common(p)
    p.set_defaults(av2_handler=_ensemble)

    p = commands.add_parser("convert", help="checkpoint of the original authors -> ours")
    p.add_argument("--published", type=Path, required=True, help="their Lightning .ckpt")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--trust-pickle", action="store_true",
                   help="unpickle the checkpoint's hyperparameters (only for files you trust)")
    _common(p)
    p.set_defaults(av2_handler=_convert)
    return parser


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _emit(args: argparse.Namespace, result: Dict[str, Any], lines: List[str]) -> None:
    print(json.dumps(result) if args.json else "\n".join(lines))


def _preprocess(args: argparse.Namespace) -> int:
    config = Av2FeatureConfig.published() if args.published_inputs else Av2FeatureConfig()
    summary = preprocess(args.raw, args.out, config, centers=args.centers, workers=args.workers,
                         limit=args.limit, progress=not args.quiet)
    result = {"scenarios": summary.scenarios, "skipped": summary.skipped, "samples": summary.samples,
              "failed": len(summary.failures), "seconds": summary.seconds,
              "scenarios_per_second": summary.scenarios_per_second, "cache": str(args.out)}
    lines = [f"preprocessed {summary.scenarios} scenarios in {summary.seconds:.1f} s "
             f"({summary.scenarios_per_second:.1f} scenarios/s); {summary.skipped} already cached; "
             f"{summary.samples} samples in {args.out}"]
    lines += [f"FAILED {f['scenario']}: {f['error']}" for f in summary.failures[:20]]
    _emit(args, result, lines)
    return 1 if summary.failures else 0


def _train(args: argparse.Namespace) -> int:
    from polaris_planner.av2.train import Av2TrainConfig, train
    from polaris_planner.training.head_health import LIVE_UNITS_PREFIX

    config = Av2TrainConfig(
        train_cache=args.train_cache, val_cache=args.val_cache, out_dir=args.out,
        model=apply_overrides(PolarisConfig.argoverse2(bidirectional=args.bidirectional), args.model_option),
        epochs=args.epochs,
        warmup_epochs=args.warmup_epochs, lr=args.lr, weight_decay=args.weight_decay,
        loader=LoaderConfig(batch_size=args.batch_size, num_workers=args.num_workers),
        accelerator=args.accelerator, devices=args.devices, num_nodes=args.num_nodes, precision=args.precision,
        seed=args.seed, max_steps=args.max_steps, resume=args.resume, progress=not args.quiet,
    )
    result = train(config)
    summary = {"exported": str(result.exported), "last_checkpoint": str(result.last_checkpoint),
               "best_checkpoint": str(result.best_checkpoint) if result.best_checkpoint else None,
               "samples_per_second": result.samples_per_second, "wall_seconds": result.wall_seconds,
               "metrics": result.metrics, "dead_heads": result.dead_heads}
    lines = [f"trained in {result.wall_seconds:.0f} s ({result.samples_per_second:.1f} samples/s); "
             f"exported {result.exported}"]
    lines += [f"  {k} = {v:.4f}" for k, v in sorted(result.metrics.items()) if not k.startswith(LIVE_UNITS_PREFIX)]
    if result.dead_heads:
        lines.append(f"dead output heads (see the warning above): {', '.join(result.dead_heads)}")
    _emit(args, summary, lines)
    return 0


def _predictions(args: argparse.Namespace):
    from polaris_planner.av2.predict import load_av2_model, predict

    model, features = load_av2_model(args.checkpoint, args.device)
    dataset = Av2Dataset(args.cache, expected_config=features, centers="scored" if args.multi_agent else "focal",
                         with_meta=True)
    loader = LoaderConfig(batch_size=args.batch_size, num_workers=args.num_workers, pin_memory=False)
    return list(predict(model, dataset, loader, progress=not args.quiet))


def _eval(args: argparse.Namespace) -> int:
    from polaris_planner.av2.predict import multi_agent_scores, single_agent_metrics

    predictions = _predictions(args)
    result: Dict[str, Any] = {"single_agent": single_agent_metrics(predictions)}
    if args.multi_agent:
        result["multi_agent"] = multi_agent_scores(predictions)
    lines = [f"{track}:" + "".join(f"\n  {name:16s} {value:.4f}" for name, value in metrics.items())
             for track, metrics in result.items()]
    _emit(args, result, lines)
    return 0


def _submit(args: argparse.Namespace) -> int:
    from polaris_planner.av2.predict import multi_agent_predictions, single_agent_predictions
    from polaris_planner.av2.submission import write_submission

    predictions = _predictions(args)
    scenarios = multi_agent_predictions(predictions) if args.multi_agent else single_agent_predictions(predictions)
    path = write_submission(scenarios, args.out)
    _emit(args, {"submission": str(path), "scenarios": len(scenarios)},
          [f"wrote {len(scenarios)} scenarios to {path}"])
    return 0


def _ensemble(args: argparse.Namespace) -> int:
    config = EnsembleConfig(seed=args.seed)
    path = ensemble_submissions(args.inputs, args.out, config)
    _emit(args, {"submission": str(path), "members": len(args.inputs), "config": asdict(config)},
          [f"ensembled {len(args.inputs)} submissions into {path}"])
    return 0


def _convert(args: argparse.Namespace) -> int:
    from polaris_planner.av2.convert import convert_checkpoint

    path = convert_checkpoint(args.published, args.out, trust_pickle=args.trust_pickle)
    _emit(args, {"checkpoint": str(path)},
          [f"wrote {path} (use it on caches made with --published-inputs)"])
    return 0


def run_av2(args: argparse.Namespace) -> int:
    """Dispatch a parsed `av2` command; returns the process exit code (2 with a one-line message on
    bad input: unreadable files, mismatched caches or checkpoints, malformed submissions)."""
    from polaris_planner.av2.cache import Av2CacheError
    from polaris_planner.av2.convert import ConversionError
    from polaris_planner.av2.reader import Av2FormatError
    from polaris_planner.av2.submission import SubmissionError
    from polaris_planner.checkpoints import CheckpointError

    try:
        return int(args.av2_handler(args))
    except (Av2CacheError, Av2FormatError, CheckpointError, ConversionError, SubmissionError) as error:
        print(f"polaris-planner av2 {args.av2_command}: error: {error}", file=sys.stderr)
        return 2


def main(argv: List[str] | None = None) -> int:
    """Stand-alone entry (`python -m polaris_planner.av2.cli ...`) until the top-level CLI wires it."""
    parser = argparse.ArgumentParser(prog="polaris-planner")
    add_av2_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(levelname)s %(message)s")
    return run_av2(args)


if __name__ == "__main__":
    sys.exit(main())
