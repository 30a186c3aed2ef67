"""Probe what checkpoints do when one input changes: traffic lights, and the ego's pose moved off the
expert's path (`polaris_planner.evaluation.probes`; why these two: docs/experiments.md).

For each checkpoint, on the frames of the held-out scenarios:
- light response: distance from the start at each horizon of the expert and each stage's top mode, over
  frames where the ego stands at a red light (`--light-frames` of them), as they are and with the reds
  turned green;
- drift response: the top mode's sideways error from the expert's path at each horizon, as the
  frames are, turned, and moved sideways with a rigid or a drifting past.

    python scripts/probe_behaviour.py --data heldout/ --checkpoint run/polaris.pt [more.pt] [--json | --markdown]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List, Tuple

import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, CheckpointError, load_model  # noqa: E402
from polaris_planner.contract import PolarisSample  # noqa: E402
from polaris_planner.evaluation.frames import FrameConfig, iter_file_frames, scenario_files  # noqa: E402
from polaris_planner.evaluation.probes import ProbeConfig, drift_response, light_response, stands_at_red  # noqa: E402
from polaris_planner.features.config import FeatureConfig  # noqa: E402


def _frames(data: Path, feature_config, interval_s: float) -> List[PolarisSample]:
    files = scenario_files(data)
    samples: List[PolarisSample] = []
    for _, frames in tqdm(iter_file_frames(files, feature_config, FrameConfig(frame_interval_s=interval_s)),
                          total=len(files), desc="frames", unit="scenario", leave=False):
        samples.extend(frame.sample for frame in frames)
    return samples


def _spread(samples: List[PolarisSample], count: int) -> List[PolarisSample]:
    """At most `count` of the samples, evenly spread over the list."""
    return samples[:: max(1, len(samples) // count)][:count]


def run(args: argparse.Namespace) -> Dict[str, dict]:
    torch.set_num_threads(args.threads)
    config = ProbeConfig(offset_m=args.offset_m, offset_rad=args.offset_rad, ego_history_steps=args.ego_history_steps)
    results: Dict[str, dict] = {}
    # checkpoints with the same features share their frames: all of them, and those standing at a red light
    frames: Dict[FeatureConfig, Tuple[List[PolarisSample], List[PolarisSample]]] = {}
    for path in args.checkpoint or [str(DEFAULT_CHECKPOINT)]:
        model, checkpoint = load_model(path)
        model.float()
        if checkpoint.feature_config not in frames:
            samples = _frames(Path(args.data), checkpoint.feature_config, args.frame_interval)
            frames[checkpoint.feature_config] = samples, [s for s in samples if stands_at_red(s, config.stopped_speed)]
        samples, at_red = frames[checkpoint.feature_config]
        results[path] = {
            "light": light_response(model, _spread(at_red, args.light_frames), config),
            "drift": drift_response(model, _spread(samples, args.drift_frames), config),
        }
    return results


def _row(values: List[float]) -> str:
    return " ".join(f"{v:7.2f}" for v in values)


def _horizons(values: List[float]) -> str:
    return " / ".join(f"{v:.2f}" for v in values)


def markdown(results: Dict[str, dict]) -> str:
    """The docs' two tables, one row per checkpoint: the light response (metres from the start) and the
    drift response (sideways error, m) of each stage's top mode, at each horizon."""
    from polaris_planner.evaluation.markdown import markdown_table

    first = next(iter(results.values()))
    horizons = " / ".join(f"{h:g}" for h in first["light"]["horizons_s"])
    light_rows, drift_rows = [], []
    for path, result in results.items():
        light, drift = result["light"], result["drift"]
        name = Path(path).name
        if light["frames"]:
            light_rows.append([name, light["frames"], _horizons(light["expert"]),
                               *(_horizons(light[c][s]) for s in ("refined", "proposal") for c in ("red", "red_to_green"))])
        drift_rows.append([name, drift["frames"], *(_horizons(drift[c]["refined"]) if c in drift else "-"
                                                    for c in ("as_is", "turned", "shifted_rigid", "shifted_drift"))])
    light_table = markdown_table(
        ["checkpoint", "frames at red", f"expert, {horizons} s", "red, refined", "reds turned green, refined",
         "red, proposal", "reds turned green, proposal"], light_rows)
    drift_table = markdown_table(
        ["checkpoint", "frames", f"as is, refined, {horizons} s", "turned", "moved, rigid past", "moved, drifting past"],
        drift_rows)
    return f"{light_table}\n\n{drift_table}"


def _print(results: Dict[str, dict]) -> None:
    for path, result in results.items():
        light, drift = result["light"], result["drift"]
        horizons = " ".join(f"{h:6.1f}s" for h in light["horizons_s"])
        print(f"\n{path}")
        print(f"  light response: metres from the start, {light['frames']} frames standing at a red light")
        print(f"    {'':24s}{horizons}")
        if light["frames"]:
            print(f"    {'expert':24s}{_row(light['expert'])}")
            for condition in ("red", "red_to_green"):
                for stage in ("proposal", "refined"):
                    print(f"    {condition + ' ' + stage:24s}{_row(light[condition][stage])}")
        print(f"  drift response: sideways error from the expert's path (m), {drift['frames']} frames")
        print(f"    {'':24s}{horizons}")
        for condition in ("as_is", "turned", "shifted_rigid", "shifted_drift"):
            if condition in drift:
                for stage in ("proposal", "refined"):
                    print(f"    {condition + ' ' + stage:24s}{_row(drift[condition][stage])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="folder of held-out *.polaris.npz scenario files")
    parser.add_argument("--checkpoint", nargs="+", help="checkpoints to probe (default: the shipped one)")
    parser.add_argument("--frame-interval", type=float, default=1.0, help="seconds between probed frames")
    parser.add_argument("--light-frames", type=int, default=128,
                        help="frames of the light probe, spread evenly over those standing at a red light")
    parser.add_argument("--drift-frames", type=int, default=128, help="frames of the drift probe, spread evenly")
    parser.add_argument("--offset-m", type=float, default=ProbeConfig.offset_m, help="sideways offset (m)")
    parser.add_argument("--offset-rad", type=float, default=ProbeConfig.offset_rad, help="heading offset (rad)")
    parser.add_argument("--ego-history-steps", type=int, default=None,
                        help="past steps of the ego the network sees, as the planner option (default: all)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by checkpoint")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown tables")
    args = parser.parse_args()
    if min(args.light_frames, args.drift_frames) < 1:
        parser.error("--light-frames and --drift-frames must be >= 1")
    try:
        results = run(args)
    except (CheckpointError, FileNotFoundError, ValueError) as error:
        parser.exit(2, f"probe_behaviour: {error}\n")
    if args.json:
        print(json.dumps(results))
    elif args.markdown:
        print(markdown(results))
    else:
        _print(results)


if __name__ == "__main__":
    main()
