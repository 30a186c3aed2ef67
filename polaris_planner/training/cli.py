"""`polaris-planner train`: argument parsing only; the work is in `training.train`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import typing
from pathlib import Path
from typing import Any, Dict, List, Sequence, TypeVar

from polaris_planner.features.cache import SamplingConfig
from polaris_planner.features.config import PERTURB_HISTORY_MODES, AugmentationConfig, FeatureConfig
from polaris_planner.model.config import GROWABLE_FIELDS, NETWORK_PARTS, TRAINING_FIELDS, PolarisConfig
from polaris_planner.training.optim import TRAINING_PRECISIONS

logger = logging.getLogger(__name__)

Config = TypeVar("Config")
_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off"}


def _parse_value(raw: str, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if raw.lower() in _TRUE | _FALSE:
            return raw.lower() in _TRUE
        raise ValueError(f"{key}: expected true/false, got {raw!r}")
    if hint in (int, float):
        try:
            return hint(raw)
        except ValueError as exc:
            raise ValueError(f"{key}: expected {hint.__name__}, got {raw!r}") from exc
    if origin is typing.Union and type(None) in typing.get_args(hint):
        inner = [a for a in typing.get_args(hint) if a is not type(None)][0]
        return None if raw.lower() == "none" else _parse_value(raw, inner, key)
    return raw  # strings and Literal choices; the config validates them


def override_key(item: str) -> str:
    """The field name of one `KEY=VALUE` option (dashes accepted for underscores)."""
    return item.partition("=")[0].strip().replace("-", "_")


def apply_overrides(config: Config, overrides: Sequence[str]) -> Config:
    """`KEY=VALUE` strings -> a copy of the dataclass `config` with those fields replaced."""
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for item in overrides:
        _, sep, raw = item.partition("=")
        key = override_key(item)
        if not sep or key not in names:
            raise ValueError(
                f"{type(config).__name__} option {item!r} is not KEY=VALUE with a known KEY; known: {', '.join(sorted(names))}"
            )
        changes[key] = _parse_value(raw.strip(), hints[key], key)
    return dataclasses.replace(config, **changes)


def model_config_from_args(args: argparse.Namespace) -> PolarisConfig:
    """The paper-sized nuPlan network, the Cartesian ablation switch, then explicit options."""
    config = PolarisConfig.nuplan()
    if args.cartesian:
        # The paper's Cartesian ablation: inputs and outputs in (x, y), relative edges still (dr, dtheta).
        config = dataclasses.replace(config, coordinates="cartesian")
    return apply_overrides(config, args.model_option)


def training_options(model: PolarisConfig, model_options: Sequence[str]) -> Dict[str, Any]:
    """The explicitly given `--model-option`s that change training only (`TRAINING_FIELDS`) or add a part
    (`GROWABLE_FIELDS`), with their values in `model`: they apply to a checkpoint's network config under
    `--init-weights` too."""
    given = {override_key(item) for item in model_options}
    return {name: getattr(model, name) for name in TRAINING_FIELDS + tuple(GROWABLE_FIELDS) if name in given}


def add_train_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "train", help="train Polaris on a folder of scenario files (no devkit needed)",
        description="Cache features once, train with a scenario-level train/val split, log to CSV and "
        "TensorBoard, keep best/last checkpoints (resumable) and export <out>/polaris.pt.",
    )
    parser.add_argument("--data", type=Path, required=True, help="folder of *.polaris.npz scenario files")
    parser.add_argument("--out", type=Path, default=Path("polaris_train"), help="run folder (logs, checkpoints)")
    parser.add_argument("--cache", type=Path, default=None, help="feature cache folder (default: <out>/feature_cache)")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--warmup-epochs", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-2)
    parser.add_argument("--val-fraction", type=float, default=0.1, help="share of scenarios held out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-time", type=float, default=None,
                        help="stop after this many seconds of training, counted over resumed sessions too")
    parser.add_argument("--max-steps", type=int, default=-1, help="stop after this many optimiser steps")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--workers", type=int, default=0, help="data loader worker processes")
    parser.add_argument("--cache-workers", type=int, default=1, help="processes that build the feature cache")
    parser.add_argument("--sample-stride", type=int, default=SamplingConfig().stride,
                        help="steps between cached samples of a scenario (10 = one per second)")
    parser.add_argument("--light-stride", type=int, default=None,
                        help="also cache every this many steps at which the ego stands before a light on its "
                             "route (rare moments at which the plan must follow the light); default: none")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--resume", default=None, help="a training checkpoint, or 'last' for <out>/checkpoints/last.ckpt")
    start.add_argument("--init-weights", type=Path, default=None,
                        help="start a new run (fresh optimiser and schedule) from this checkpoint's weights and "
                             "configs, e.g. the shipped one, to train it further on other data or longer; "
                             "--model-option may still set its training-only fields (" + ", ".join(TRAINING_FIELDS)
                             + ") and turn on a new part (" + ", ".join(GROWABLE_FIELDS) + "=true), which starts "
                             "at zero output")
    parser.add_argument("--cartesian", action="store_true", help="the Cartesian ablation (inputs/outputs in x, y)")
    parser.add_argument("--model-option", action="append", default=[], metavar="KEY=VALUE",
                        help="set any PolarisConfig field, e.g. refinement_stages=0 or attention=vanilla")
    parser.add_argument("--feature-option", action="append", default=[], metavar="KEY=VALUE",
                        help="set any FeatureConfig field, e.g. max_agents=16")
    parser.add_argument("--trainable", nargs="+", default=[], choices=NETWORK_PARTS, metavar="PART",
                        help="train only these parts of the network and freeze the rest, e.g. 'decoder "
                             "refinements agent_head' to fine-tune the heads on a trained scene encoder (a step "
                             "then skips the encoder's backward pass); one of: " + ", ".join(NETWORK_PARTS)
                             + "; default: all. A resumed run keeps its checkpoint's choice")
    parser.add_argument("--reseed-stage", type=int, metavar="K",
                        help="with --init-weights: start refinement stage K (2 or more) as a copy of stage K-1, "
                             "to replace a stage whose output head has died (the run warns about dead heads "
                             "after each validation)")
    parser.add_argument("--perturb-prob", type=float, default=0.0, help="copycat counter-measure: ego state perturbation")
    parser.add_argument("--history-dropout", type=float, default=0.0, help="copycat counter-measure: hide the ego's past")
    parser.add_argument("--perturb-history", choices=PERTURB_HISTORY_MODES, default="rigid",
                        help="with --perturb-prob: the ego's past moves with the perturbed pose (rigid) or bends "
                             "from the expert's path into it (drift, the past of a planner that has drifted)")
    parser.add_argument("--precision", choices=TRAINING_PRECISIONS, default="32-true",
                        help="bf16-mixed: forward and objective in bfloat16 autocast (weights, gradients and "
                             "optimiser stay float32)")
    parser.add_argument("--export-half", action="store_true", help="store the exported polaris.pt in float16")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars (log files, CI)")
    parser.add_argument("--json", action="store_true", help="print one JSON summary object at the end")
    parser.set_defaults(func=run_train)
    return parser


def run_train(args: argparse.Namespace) -> int:
    """Train; a missing data folder or resume checkpoint, or an unusable cache or checkpoint, becomes a
    one-line message and exit code 2 instead of a traceback."""
    from polaris_planner.checkpoints import CheckpointError
    from polaris_planner.features.cache import CacheError

    try:
        return _train(args)
    except (CheckpointError, CacheError, FileNotFoundError) as error:
        print(f"polaris-planner train: error: {error}", file=sys.stderr)
        return 2


def _train(args: argparse.Namespace) -> int:
    from polaris_planner.training.head_health import LIVE_UNITS_PREFIX
    from polaris_planner.training.train import TrainRunConfig, train

    model = model_config_from_args(args)
    config = TrainRunConfig(
        data_dir=args.data, out_dir=args.out, cache_dir=args.cache, model=model,
        features=apply_overrides(FeatureConfig(), args.feature_option),
        sampling=SamplingConfig(stride=args.sample_stride, light_stride=args.light_stride),
        augmentation=AugmentationConfig(perturb_probability=args.perturb_prob,
                                        history_dropout_probability=args.history_dropout,
                                        perturb_history=args.perturb_history),
        epochs=args.epochs, warmup_epochs=args.warmup_epochs, batch_size=args.batch_size, lr=args.lr,
        weight_decay=args.weight_decay, val_fraction=args.val_fraction, seed=args.seed, max_time_s=args.max_time,
        max_steps=args.max_steps, threads=args.threads, loader_workers=args.workers, cache_workers=args.cache_workers,
        resume=args.resume, init_weights=args.init_weights, progress=not args.no_progress, export_half=args.export_half,
        precision=args.precision,
        training_options=training_options(model, args.model_option), trainable=tuple(args.trainable),
        reseed_stage=args.reseed_stage,
    )
    result = train(config)
    summary = {
        "train_samples": result.num_train_samples,
        "val_samples": result.num_val_samples,
        "samples_seen": result.throughput.samples,
        "train_seconds": round(result.throughput.seconds, 2),
        "samples_per_s": round(result.throughput.samples_per_second, 3),
        "wall_seconds": round(result.wall_seconds, 2),
        "best_checkpoint": str(result.best_checkpoint) if result.best_checkpoint else None,
        "last_checkpoint": str(result.last_checkpoint),
        "exported": str(result.exported),
        "metrics": {k: round(v, 4) for k, v in sorted(result.metrics.items())},
        "dead_heads": result.dead_heads,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        lines: List[str] = [
            f"trained on {summary['train_samples']} samples, validated on {summary['val_samples']}",
            f"{summary['samples_seen']} samples in {summary['train_seconds']} s of training: "
            f"{summary['samples_per_s']} samples/s (wall {summary['wall_seconds']} s)",
            f"checkpoints: best {summary['best_checkpoint']}, last {summary['last_checkpoint']}",
            f"exported: {summary['exported']}",
        ]
        lines += [f"  {k} = {v}" for k, v in summary["metrics"].items()
                  if not k.startswith(("val/agents", LIVE_UNITS_PREFIX))]
        if result.dead_heads:
            lines.append(f"dead output heads (see the warning above): {', '.join(result.dead_heads)}")
        print("\n".join(lines))
    return 0
