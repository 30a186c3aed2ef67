"""`polaris-planner`: one entry point; each subcommand lives with the package it drives.

Every package exposes `add_<name>_parser(subparsers)` (which sets `func`) and keeps its heavy imports
inside its `run_<name>` function, so this module only wires them together.
"""

from __future__ import annotations

import argparse
import logging
from typing import List, Optional

from polaris_planner import __version__
from polaris_planner.runtime import retain_freed_memory


def build_parser() -> argparse.ArgumentParser:
    from polaris_planner.av2.cli import add_av2_parser
    from polaris_planner.closed_loop.cli import add_dagger_parser
    from polaris_planner.evaluation.cli import add_demo_parser, add_evaluate_parser
    from polaris_planner.training.cli import add_train_parser
    from polaris_planner.worlds.cli import add_generate_parser

    parser = argparse.ArgumentParser(prog="polaris-planner", description="Polaris planner: data, training, evaluation.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--log-level", default="WARNING", help="logging level (DEBUG, INFO, WARNING, ...)")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for add in (add_generate_parser, add_train_parser, add_evaluate_parser, add_demo_parser, add_av2_parser,
                add_dagger_parser):
        add(subparsers)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    retain_freed_memory()  # this process exists to run the network: reuse its freed tensor memory
    try:
        return int(args.func(args) or 0)
    except ValueError as error:
        parser.error(str(error))
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
