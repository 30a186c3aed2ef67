"""Compare the statistics of the network's inputs on recorded logs and on procedural worlds.

Every source goes through the planner's own feature extraction (`snapshot_from_scenario` +
`build_sample`, with the feature config of the checkpoint, the shipped one by default), one frame
per `--frame-interval` seconds; the source maps' own lane lengths and point spacing are printed too.
Sources: the Argoverse 2 scenario folders under `--av2` (converted with scripts/convert_av2_scenario.py,
the writer API), any folders of scenario files (`--data`), and `--num` procedural scenarios per
world preset (`--presets`, docs/worlds.md).

    python scripts/feature_stats.py [--av2 DIR] [--data DIR ...] [--num 28] [--presets default real-logs] [--json | --markdown]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Dict, Iterable, List, Optional

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, load_checkpoint  # noqa: E402
from polaris_planner.evaluation.feature_stats import map_source_stats, sample_stats  # noqa: E402
from polaris_planner.evaluation.frames import scenario_files  # noqa: E402
from polaris_planner.features import FeatureConfig, build_sample, snapshot_from_scenario  # noqa: E402
from polaris_planner.scene.schema import Scenario  # noqa: E402
from polaris_planner.scene.storage import load_scenario  # noqa: E402
from polaris_planner.time_sampling import DT  # noqa: E402
from polaris_planner.worlds import generate_scenarios  # noqa: E402
from polaris_planner.worlds.presets import PRESET_NAMES, world_preset  # noqa: E402

DEFAULT_AV2 = REPO_ROOT.parent / "shared" / "data" / "av2_forecasting"


def _converter():
    spec = importlib.util.spec_from_file_location("convert_av2_scenario", REPO_ROOT / "scripts" / "convert_av2_scenario.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def frame_steps(scenario: Scenario, config: FeatureConfig, interval_s: float) -> List[int]:
    """One step per `interval_s` with a full history window: over the simulated part of a procedural
    log (full futures), over all of a recorded log too short for one (only the inputs are counted)."""
    full_future = scenario.num_steps - 1 - config.future_steps
    first, last = (scenario.start_index, full_future) if full_future >= scenario.start_index \
        else (config.history_steps, scenario.num_steps - 1)
    return list(range(first, last + 1, max(1, int(round(interval_s / DT)))))


def source_stats(scenarios: Iterable[Scenario], config: FeatureConfig, interval_s: float) -> Dict[str, object]:
    """Input statistics pooled over the frames of `scenarios`, beside their maps' own."""
    samples, maps = [], []
    for scenario in scenarios:
        maps.append(map_source_stats(scenario.map))
        samples.extend(build_sample(snapshot_from_scenario(scenario, step, config.history_steps, config.future_steps), config)
                       for step in frame_steps(scenario, config, interval_s))
    result = sample_stats(samples, config.max_segment_length)
    result["scenarios"] = len(maps)
    result["source_map"] = {
        "lanes_per_map": float(np.mean([m["lanes"] for m in maps])),
        "lane_length_m_median_of_maps": [float(np.median([m["lane_length_m"][k] for m in maps])) for k in range(3)],
        "point_spacing_m_median_of_maps": [float(np.median([m["point_spacing_m"][k] for m in maps])) for k in range(3)],
        "lanes_with_speed_limit": float(np.mean([m["speed_limit_known"] for m in maps])),
        "lanes_light_controlled": float(np.mean([m["light_controlled"] for m in maps])),
    }
    return result


def run(args: argparse.Namespace) -> Dict[str, Dict[str, object]]:
    config = load_checkpoint(args.checkpoint).feature_config
    columns: Dict[str, Dict[str, object]] = {}
    av2_dirs = sorted(p for p in args.av2.glob("*") if p.is_dir()) if args.av2.is_dir() else []
    if av2_dirs:
        converter = _converter()
        columns["av2"] = source_stats((converter.convert_av2_scenario(d) for d in av2_dirs), config, args.frame_interval)
    for folder in args.data or []:
        files = scenario_files(folder)
        columns[Path(folder).name] = source_stats((load_scenario(f, require_simulation_length=False) for f in files),
                                                  config, args.frame_interval)
    for preset in args.presets:
        columns[f"procedural:{preset}"] = source_stats(
            generate_scenarios(args.num, args.seed, workers=args.workers, config=world_preset(preset)), config, args.frame_interval)
    return columns


def _flatten(stats: Dict[str, object], prefix: str = "") -> Dict[str, object]:
    rows: Dict[str, object] = {}
    for key, value in stats.items():
        if isinstance(value, dict):
            rows.update(_flatten(value, f"{prefix}{key}."))
        else:
            rows[prefix + key] = value
    return rows


def _cell(value: object) -> str:
    if isinstance(value, list):
        return "/".join("-" if math.isnan(v) else f"{v:.3g}" for v in value)
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return str(value)


def markdown(columns: Dict[str, Dict[str, object]]) -> str:
    """The docs' table: one row per statistic, one column per source (the cells of `print_table`)."""
    from polaris_planner.evaluation.markdown import markdown_table

    flat = {name: _flatten(stats) for name, stats in columns.items()}
    keys = list(next(iter(flat.values())))
    return markdown_table(["statistic", *flat], [[f"`{key}`", *(_cell(flat[name][key]) for name in flat)] for key in keys])


def print_table(columns: Dict[str, Dict[str, object]]) -> None:
    flat = {name: _flatten(stats) for name, stats in columns.items()}
    keys = list(next(iter(flat.values())))
    width = max(len(k) for k in keys)
    print("lists are p10/median/p90; shares are fractions; counts are per frame unless named otherwise")
    print(f"{'':{width}s}  " + "  ".join(f"{name:>20s}" for name in flat))
    for key in keys:
        print(f"{key:{width}s}  " + "  ".join(f"{_cell(flat[name][key]):>20s}" for name in flat))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--av2", type=Path, default=DEFAULT_AV2, help="folder of Argoverse 2 scenario folders (skipped if absent)")
    parser.add_argument("--data", nargs="*", help="folders of scenario files (e.g. converted logs), one column each")
    parser.add_argument("--presets", nargs="*", default=["default"], choices=PRESET_NAMES, help="world presets to generate")
    parser.add_argument("--num", type=int, default=28, help="procedural scenarios per preset")
    parser.add_argument("--seed", type=int, default=0, help="procedural stream seed")
    parser.add_argument("--workers", type=int, default=1, help="generation worker processes")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT), help="checkpoint whose feature config is used")
    parser.add_argument("--frame-interval", type=float, default=1.0, help="seconds between frames")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by source")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table")
    args = parser.parse_args(argv)
    if args.num < 1 or args.frame_interval < DT:
        parser.error(f"--num must be >= 1 and --frame-interval >= {DT}")
    columns = run(args)
    if not columns:
        parser.exit(2, "feature_stats: no source (no AV2 folder, no --data, no --presets)\n")
    if args.json:
        print(json.dumps(columns))
    elif args.markdown:
        print(markdown(columns))
    else:
        print_table(columns)
    return 0


if __name__ == "__main__":
    sys.exit(main())
