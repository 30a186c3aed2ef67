"""Probe what checkpoints do where recorded logs differ from our worlds
(`polaris_planner.evaluation.realism_probes`): hidden lights with a stopped queue ahead, unknown
speed limits, static clutter at the kerb. Worlds are generated here from held-out seeds, one frame
per second of each; the clutter probe pairs every frame with the same frame of the same world with
clutter added (`RealismConfig.clutter_share`, docs/worlds.md).

    python scripts/probe_realism.py [--checkpoint run/polaris.pt ...] [--num 8] [--seed 7000000]
                                    [--preset default|real-logs] [--ego-history-steps K] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Dict, List, Sequence

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, CheckpointError, load_model  # noqa: E402
from polaris_planner.contract import PolarisSample  # noqa: E402
from polaris_planner.evaluation.frames import scenario_frames  # noqa: E402
from polaris_planner.evaluation.realism_probes import (  # noqa: E402
    RealismProbeConfig,
    clutter_probe,
    queue_probe,
    speed_probe,
    summary,
)
from polaris_planner.features.config import FeatureConfig  # noqa: E402
from polaris_planner.worlds import WorldConfig, generate_scenarios  # noqa: E402
from polaris_planner.worlds.presets import PRESET_NAMES, world_preset  # noqa: E402

QUEUE_TYPES = ("stationary_in_traffic", "stopping_with_lead")
CLUTTER_TYPES = ("following_lane_with_lead", "high_magnitude_speed", "behind_long_vehicle", "high_lateral_acceleration")
CLUTTER_PER_100M = 15.0  # dense, so that clutter is in view in most frames


def _samples(num: int, seed: int, types: Sequence[str] | None, config: WorldConfig, features: FeatureConfig) -> List[PolarisSample]:
    return [frame.sample for scenario in generate_scenarios(num, seed, types=types, config=config)
            for frame in scenario_frames(scenario, features)]


def _config(args: argparse.Namespace) -> RealismProbeConfig:
    return RealismProbeConfig(horizon_s=args.horizon, ego_history_steps=args.ego_history_steps)


def run(args: argparse.Namespace) -> Dict[str, dict]:
    torch.set_num_threads(args.threads)
    config = _config(args)
    worlds = world_preset(args.preset)
    clutter_world = replace(worlds, realism=replace(worlds.realism, clutter_share=1.0, clutter_per_100m=CLUTTER_PER_100M))
    frames: Dict[FeatureConfig, dict] = {}
    results: Dict[str, dict] = {}
    for path in args.checkpoint or [str(DEFAULT_CHECKPOINT)]:
        model, checkpoint = load_model(path)
        model.float()
        features = checkpoint.feature_config
        if features not in frames:
            frames[features] = {
                "queue": _samples(args.num, args.seed, QUEUE_TYPES, worlds, features),
                "speed": _samples(args.num, args.seed, None, worlds, features),
                "clutter": list(zip(_samples(args.num, args.seed, CLUTTER_TYPES, worlds, features),
                                    _samples(args.num, args.seed, CLUTTER_TYPES, clutter_world, features))),
            }
        chosen = frames[features]
        results[path] = {
            "queue": queue_probe(model, chosen["queue"], config),
            "speed": speed_probe(model, chosen["speed"], config),
            "clutter": clutter_probe(model, chosen["clutter"], config),
        }
    return results


def _print(results: Dict[str, dict], config: RealismProbeConfig) -> None:
    for path, result in results.items():
        queue, speed, clutter = result["queue"], result["speed"], result["clutter"]
        print(f"\n{path}")
        print(f"  hidden light, stopped queue ahead: {queue['frames']} frames; share whose top mode stays behind "
              f"the queue (expert {queue.get('expert', float('nan')):.2f})")
        for condition in ("lights_as_logged", "lights_hidden"):
            if condition in queue:
                print(f"    {condition:18s} " + "  ".join(f"{s} {queue[condition][s]:.2f}" for s in ("proposal", "refined")))
        low, high = config.speed_ratio_range
        print(f"  unknown speed limits: {speed['frames']} moving frames (expert {speed.get('expert_speed_mps', float('nan')):.1f} "
              f"m/s over {config.horizon_s:.0f} s); pass: planned / expert mean speed in [{low}, {high}]")
        for condition in ("limits_known", "limits_unknown"):
            if condition in speed:
                print(f"    {condition:18s} " + "  ".join(
                    f"{s} pass {speed[condition][s]['pass']:.2f} (median ratio {speed[condition][s]['median_speed_ratio']:.2f})"
                    for s in ("proposal", "refined")))
        if "mean_abs_speed_change_mps" in speed:
            print("    removing the limits changes the planned mean speed by " + ", ".join(
                f"{s} {v:.3f}" for s, v in speed["mean_abs_speed_change_mps"].items()) + " m/s on average")
        print(f"  kerb clutter: {clutter['frames']} moving frames, {clutter.get('agents_added_in_view', 0):.1f} more agents "
              f"in view; pass: largest distance from the expert's path over {config.horizon_s:.0f} s <= {config.max_path_offset} m")
        for condition in ("without_clutter", "with_clutter"):
            if condition in clutter:
                print(f"    {condition:18s} " + "  ".join(
                    f"{s} pass {clutter[condition][s]['pass']:.2f} (mean {clutter[condition][s]['mean_max_offset_m']:.2f} m)"
                    for s in ("proposal", "refined")))
        print("  refined stage (what the planner drives), changed condition: " + "; ".join(
            f"{name} {'-' if share is None else f'{share:.2f}'}" for name, share in summary(result)))


def main(argv: List[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", nargs="+", help="checkpoints to probe (default: the shipped one)")
    parser.add_argument("--num", type=int, default=8, help="scenarios per probe")
    parser.add_argument("--seed", type=int, default=7_000_000, help="world stream seed (held out from training)")
    parser.add_argument("--horizon", type=float, default=RealismProbeConfig.horizon_s, help="seconds judged")
    parser.add_argument("--preset", choices=PRESET_NAMES, default="default",
                        help="worlds the frames come from (docs/worlds.md); the clutter probe adds clutter to them")
    parser.add_argument("--ego-history-steps", type=int, default=None,
                        help="past steps of the ego the network sees, as the planner option (default: all)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by checkpoint")
    args = parser.parse_args(argv)
    if args.num < 1 or not 0.1 <= args.horizon <= 8.0 or (args.ego_history_steps or 0) < 0:
        parser.error("--num must be >= 1, --horizon within [0.1, 8] s and --ego-history-steps >= 0")
    try:
        results = run(args)
    except (CheckpointError, FileNotFoundError, ValueError) as error:
        parser.exit(2, f"probe_realism: {error}\n")
    if args.json:
        print(json.dumps(results))
    else:
        _print(results, _config(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
