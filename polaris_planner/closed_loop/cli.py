"""`polaris-planner dagger`: the closed-loop data loop (docs/closed_loop.md)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT


def add_dagger_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from polaris_planner.features.config import PERTURB_HISTORY_MODES

    defaults = _defaults()
    parser = subparsers.add_parser(
        "dagger", help="closed-loop training: roll the network out, label its states by the expert, train, export",
        description="Each iteration rolls the current network out in closed loop on --data, labels the states it "
                    "visits with the worlds' any-state expert, trains from the current weights on them mixed with "
                    "the logs, scores the new weights on --val and exports them. A killed run resumes with the "
                    "same command.")
    parser.add_argument("--data", type=Path, required=True, help="folder of procedural scenario files to roll out in")
    parser.add_argument("--val", type=Path, required=True, help="held-out scenario folder (never trained on)")
    parser.add_argument("--init", type=Path, default=DEFAULT_CHECKPOINT, help="starting checkpoint (default: the shipped one)")
    parser.add_argument("--out", type=Path, required=True, help="run folder (manifests, samples, training runs, curve)")
    parser.add_argument("--export", type=Path, default=None,
                        help="float16 checkpoint overwritten atomically after every iteration (default: <out>/polaris_dagger.pt)")
    parser.add_argument("--iterations", type=int, default=defaults.iterations)
    parser.add_argument("--beta", type=float, default=defaults.beta, help="chance that the expert drives a step in iteration 1")
    parser.add_argument("--beta-decay", type=float, default=defaults.beta_decay, help="beta's factor per iteration")
    parser.add_argument("--label-stride", type=int, default=defaults.label_stride, help="rows between labelled states")
    parser.add_argument("--max-rollout-steps", type=int, default=defaults.max_rollout_steps)
    parser.add_argument("--ego-history-steps", type=int, default=None, help="as the planner's ego_history_steps")
    parser.add_argument("--logged-share", type=float, default=defaults.logged_share,
                        help="share of the training samples taken from the logs")
    parser.add_argument("--epochs", type=int, default=defaults.epochs, help="per iteration")
    parser.add_argument("--warmup-epochs", type=int, default=defaults.warmup_epochs)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--max-steps", type=int, default=defaults.max_steps, help="optimiser steps per iteration (-1: the epochs')")
    parser.add_argument("--val-fraction", type=float, default=defaults.val_fraction,
                        help="share of the training mix the trainer holds out to pick its best checkpoint")
    parser.add_argument("--perturb-prob", type=float, default=0.0, help="copycat counter-measure on training samples")
    parser.add_argument("--history-dropout", type=float, default=0.0, help="copycat counter-measure on training samples")
    parser.add_argument("--perturb-history", choices=PERTURB_HISTORY_MODES, default="rigid")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--workers", type=int, default=defaults.workers, help="rollout processes, one torch thread each (0: this process)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON summary object at the end")
    parser.set_defaults(func=run_dagger)
    return parser


def _defaults():
    from polaris_planner.closed_loop.loop import DaggerConfig

    return DaggerConfig(data_dir=Path("."), val_dir=Path("."), out_dir=Path("."), init_checkpoint=DEFAULT_CHECKPOINT)


def run_dagger(args: argparse.Namespace) -> int:
    """Run or resume; a missing folder or unusable checkpoint becomes a one-line message and exit code 2."""
    from polaris_planner.checkpoints import CheckpointError
    from polaris_planner.closed_loop.loop import DaggerConfig, run
    from polaris_planner.features.config import AugmentationConfig

    config = DaggerConfig(
        data_dir=args.data, val_dir=args.val, out_dir=args.out, init_checkpoint=args.init, export_path=args.export,
        iterations=args.iterations, beta=args.beta, beta_decay=args.beta_decay, label_stride=args.label_stride,
        max_rollout_steps=args.max_rollout_steps, ego_history_steps=args.ego_history_steps,
        logged_share=args.logged_share, epochs=args.epochs, warmup_epochs=args.warmup_epochs,
        batch_size=args.batch_size, lr=args.lr, max_steps=args.max_steps, val_fraction=args.val_fraction,
        augmentation=AugmentationConfig(perturb_probability=args.perturb_prob,
                                        history_dropout_probability=args.history_dropout,
                                        perturb_history=args.perturb_history),
        seed=args.seed, workers=args.workers, progress=not args.no_progress,
        command=shlex.join(["polaris-planner", *sys.argv[1:]]),
    )
    try:
        result = run(config)
    except (CheckpointError, FileNotFoundError) as error:
        print(f"polaris-planner dagger: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        for point in result["curve"]:
            print(f"iteration {point['iteration']}: closed-loop score {point['closed_loop_score']:.3f}, "
                  f"minFDE1 {point['minFDE1']:.2f} m, rollouts ended {point['ends']}")
        print(f"exported {result['export']}; curve {result['curve_png']}")
    return 0
