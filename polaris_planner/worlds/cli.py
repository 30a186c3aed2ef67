"""`polaris-planner generate`: procedural scenarios to a folder of scenario files, in parallel.

Workers generate and write their own files (only a failure message, if any, travels back), so the rate
scales with cores; file names depend only on the stream position, the type and the token, so the same command
always writes the same files whatever the number of workers, and `--skip-existing` can finish a
stream that stopped part-way without regenerating what is already on disk.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Iterable, List, Optional, Tuple

from tqdm import tqdm

from polaris_planner.scene.storage import SCENARIO_SUFFIX, save_scenario
from polaris_planner.worlds.config import PerceptionConfig, WorldConfig
from polaris_planner.worlds.generator import (
    GenerationError,
    generate_scenario,
    scenario_jobs,
    scenario_token,
    supported_types,
)
from polaris_planner.worlds.presets import PRESET_NAMES, world_preset

logger = logging.getLogger(__name__)

Job = Tuple[int, str, int, WorldConfig, str]  # stream index, type, seed, config, output folder
HEADING_NOISE_PER_METRE = 0.2  # rad of heading noise std per metre of position noise std
VELOCITY_NOISE_PER_METRE = 2.0  # m/s of velocity noise std per metre of position noise std


def add_generate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "generate",
        help="write procedural driving scenarios (nuPlan's 14 scenario types) as scenario files",
        description="Generate N procedural scenarios (25 s of log at 10 Hz each: 2 s history, 15 s to simulate, "
        "8 s expert future) cycling through the scenario types, checked for collisions, drivable area, "
        "speed limits and comfort, and write one file per scenario.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    parser.add_argument("--num", type=int, required=True, help="number of scenarios")
    parser.add_argument("--seed", type=int, default=0, help="stream seed (same seed, same files)")
    parser.add_argument("--types", nargs="+", choices=supported_types(), default=None, metavar="TYPE",
                        help="scenario types to cycle through (default: all 14)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument("--skip-existing", action="store_true",
                        help="keep files of this stream already in --out (same names) and generate only the rest")
    parser.add_argument("--preset", choices=PRESET_NAMES, default="default",
                        help="world configuration: 'default', or 'real-logs', the recommended training mix with "
                        "recorded-log properties (unknown speed limits, hidden lights, resampled and split lanes, "
                        "varying widths, kerb clutter, crowds, imperfect tracks; docs/worlds.md)")
    parser.add_argument("--track-noise", type=float, default=None,
                        help="std of box-centre noise on logged tracks in metres (heading and speed noise scale with it); "
                        "any of the three track options replaces the preset's track imperfections")
    parser.add_argument("--track-dropout", type=float, default=None,
                        help="rate per track and second of short disappearances of logged tracks")
    parser.add_argument("--perception-range", type=float, default=None,
                        help="tracks farther than this from the ego (m) are not observed")
    parser.add_argument("--json", action="store_true", help="also print the measured rate as one JSON object")
    parser.set_defaults(func=run_generate)
    return parser


def _config(args: argparse.Namespace) -> WorldConfig:
    preset = world_preset(args.preset)
    if args.track_noise is None and args.track_dropout is None and args.perception_range is None:
        return preset
    noise = args.track_noise or 0.0
    dropout = args.track_dropout or 0.0
    for name, value in (("track-noise", noise), ("track-dropout", dropout)):
        if value < 0:
            raise ValueError(f"--{name} must be >= 0, got {value}")
    if args.perception_range is not None and args.perception_range <= 0:
        raise ValueError(f"--perception-range must be > 0, got {args.perception_range}")
    perception = PerceptionConfig(
        position_noise=noise,
        heading_noise=noise * HEADING_NOISE_PER_METRE,
        velocity_noise=noise * VELOCITY_NOISE_PER_METRE,
        dropout_rate=dropout,
        perception_range=args.perception_range,
    )
    return replace(preset, perception=perception)


def file_name(index: int, scenario_type: str, seed: int) -> str:
    return f"{index:06d}-{scenario_type}-{scenario_token(scenario_type, seed)}{SCENARIO_SUFFIX}"


def _write(job: Job) -> Optional[str]:
    """Generate and save one scenario; returns why it failed (None on success) so one bad seed does
    not stop the stream."""
    index, scenario_type, seed, config, out = job
    try:
        save_scenario(generate_scenario(scenario_type, seed, config), Path(out) / file_name(index, scenario_type, seed))
    except (GenerationError, ValueError) as error:  # ScenarioFormatError included: a world the format rejects
        return f"scenario {index} of the stream ({scenario_type}, seed {seed}): {type(error).__name__}: {error}"
    return None


def _collect_failures(results: Iterable[Optional[str]], bar: tqdm) -> List[str]:
    failures = []
    for failure in results:
        bar.update()
        if failure is not None:
            failures.append(failure)
    return failures


def run_generate(args: argparse.Namespace) -> int:
    if args.num < 1 or args.workers < 1:
        raise ValueError(f"--num and --workers must be >= 1 (got {args.num}, {args.workers})")
    config = _config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs: List[Job] = [
        (index, scenario_type, seed, config, str(args.out))
        for index, (scenario_type, seed) in enumerate(scenario_jobs(args.num, args.seed, args.types))
    ]
    if args.skip_existing:
        present = {path.name for path in args.out.iterdir()}
        jobs = [job for job in jobs if file_name(*job[:3]) not in present]
        logger.info("%d of %d scenarios already in %s, generating %d", args.num - len(jobs), args.num, args.out, len(jobs))
        if not jobs:
            print(f"all {args.num} scenarios already in {args.out}")
            if args.json:
                print(json.dumps({"scenarios": 0, "failed": 0, "failures": [], "already_present": args.num}))
            return 0
    workers = min(args.workers, len(jobs))
    start = time.perf_counter()
    with tqdm(total=len(jobs), unit="scenario", desc="generate") as bar:
        if workers == 1:
            failures = _collect_failures(map(_write, jobs), bar)
        else:
            with get_context("spawn").Pool(workers) as pool:
                failures = _collect_failures(pool.imap_unordered(_write, jobs, chunksize=1), bar)
    elapsed = time.perf_counter() - start
    written = len(jobs) - len(failures)
    rate = written / elapsed
    for failure in failures:
        logger.error("not generated: %s", failure)
    if failures:
        logger.error("%d of %d scenarios failed (listed above), the other %d are in %s; after fixing the cause, "
                     "the same command with --skip-existing writes only the missing ones",
                     len(failures), len(jobs), written, args.out)
    else:
        print(
            f"wrote {written} scenarios to {args.out} in {elapsed:.1f} s: {rate:.2f} scenarios/s with {workers} "
            f"worker(s), {rate / workers:.2f} per worker ({os.cpu_count()} CPUs here)"
        )
    if args.json:
        print(json.dumps({"scenarios": written, "failed": len(failures), "failures": failures,
                          "already_present": args.num - len(jobs), "seconds": elapsed, "workers": workers,
                          "rate": rate, "rate_per_worker": rate / workers}))
    return 1 if failures else 0
