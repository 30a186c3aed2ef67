"""Throughput of the procedural world generator, per scenario type and overall.

Times `generate_scenario` (all attempts, simulation, export, sanity and behaviour checks) and writing
the file, in one process, as wall-clock and CPU time (CPU time is steadier on a shared machine).
Prints a table and, with --json, one JSON object; with --markdown, the docs' table instead.

    python scripts/bench_worlds.py --per-type 3 [--json | --markdown]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Dict

import numpy as np

from polaris_planner.scene.storage import save_scenario
from polaris_planner.worlds import generate_scenario, supported_types


def markdown(summary: Dict[str, object]) -> str:
    """The docs' table: median CPU and wall seconds per type, then the mean and its rate per core."""
    from polaris_planner.evaluation.markdown import markdown_table

    rows = [[name, f"{row['cpu_s']:.2f}", f"{row['wall_s']:.2f}"] for name, row in summary["per_type"].items()]
    rows.append(["**mean**", f"**{summary['mean_cpu_s']:.2f} ({summary['scenarios_per_second_per_core_cpu']:.1f} "
                 "scenarios/s per core)**", f"{summary['mean_wall_s']:.2f}"])
    return markdown_table(["type", "CPU s", "wall s"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-type", type=int, default=3, help="scenarios per type")
    parser.add_argument("--seed", type=int, default=100, help="first seed")
    parser.add_argument("--types", nargs="+", default=None, help="types to time (default: all)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table only")
    args = parser.parse_args()
    types = args.types or supported_types()
    generate_scenario(types[0], args.seed)  # imports and first-call costs stay out of the numbers
    rows = {}
    with tempfile.TemporaryDirectory() as folder:
        for scenario_type in types:
            wall, cpu, save = [], [], []
            for k in range(args.per_type):
                w0, c0 = time.perf_counter(), time.process_time()
                scenario = generate_scenario(scenario_type, args.seed + k)
                w1, c1 = time.perf_counter(), time.process_time()
                save_scenario(scenario, Path(folder) / f"{scenario.metadata.token}.polaris.npz")
                w2 = time.perf_counter()
                wall.append(w2 - w0)
                cpu.append(c1 - c0 + (time.process_time() - c1))
                save.append(w2 - w1)
            rows[scenario_type] = {
                "wall_s": float(np.median(wall)),
                "cpu_s": float(np.median(cpu)),
                "save_s": float(np.median(save)),
            }
    wall = np.mean([r["wall_s"] for r in rows.values()])
    cpu = np.mean([r["cpu_s"] for r in rows.values()])
    summary = {
        "scenarios_per_second_per_core_wall": 1.0 / wall,
        "scenarios_per_second_per_core_cpu": 1.0 / cpu,
        "mean_wall_s": wall,
        "mean_cpu_s": cpu,
        "load_average_1min": os.getloadavg()[0],
        "per_type": rows,
    }
    if args.markdown:
        print(markdown(summary))
        print(f"load average {summary['load_average_1min']:.1f}")
        return
    print(f"{'type':56s} {'wall s':>7s} {'cpu s':>7s} {'save s':>7s}")
    for name, row in rows.items():
        print(f"{name:56s} {row['wall_s']:7.3f} {row['cpu_s']:7.3f} {row['save_s']:7.3f}")
    print(
        f"mean {wall:.3f} s wall / {cpu:.3f} s CPU per scenario: {1 / wall:.2f} (wall) / {1 / cpu:.2f} (CPU) "
        f"scenarios per second per core; load average {summary['load_average_1min']:.1f}"
    )
    if args.json:
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
