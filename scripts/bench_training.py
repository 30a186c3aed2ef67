"""Training-step speed of the Polaris network on CPU: the number a training budget is sized by.

Times full optimiser steps (wall time, and CPU time over all threads, which the other jobs of a
shared machine disturb less) (forward, objective, backward, gradient clipping, AdamW) of the
PolarisLightningModule's parts on nuPlan-sized samples with every slot filled (ego + 32 agents x 21
steps, 80 map segments x 20 points, 80 future steps), and a 2048x2048 float32 matmul to show how busy
the shared machine was. Prints a human-readable summary, or one JSON object with --json.

    python scripts/bench_training.py --batch-size 16 --threads 2 --steps 5 [--breakdown]

`--breakdown` adds where a step's time goes: forward and backward of each of the network's top-level
modules (module hooks; "rest" is the step's time outside them: input features, glue, autograd
bookkeeping), the objective, gradient clipping and the AdamW step, the allocator's minor page faults
per step, and reading + collating one batch from a real feature cache (built from a few procedural
scenarios unless `--cache DIR` names one), with the loader's reads and its collation apart.

`--baseline-rev REV` times this tree against git revision REV side by side: REV's files are exported
(`git archive`, into a temporary folder; the repository's worktrees are left alone) and both trees run
this benchmark with the same settings in subprocesses, alternating A/B `--repeats` times, so that both
see the same load; it prints both medians of samples/s and their ratio (current / baseline).
Options only this tree knows (`--precision`) apply to the current tree alone:

    python scripts/bench_training.py --baseline-rev main --repeats 3 --steps 3 [--precision bf16-mixed]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence

import numpy as np
import torch
from torch import nn

from polaris_planner.contract import AgentType, MapElementType, PolarisSample, collate, empty_sample
from polaris_planner.features.config import FeatureConfig
from polaris_planner.model.config import PolarisConfig
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import TRAINING_PRECISIONS, OptimConfig, clip_gradients


def busy_sample(rng: np.random.Generator, features: FeatureConfig) -> PolarisSample:
    """Every agent and map slot used: agents drive on random lines around the ego, lanes are random
    straight segments within the map radius."""
    agents, elements = 1 + features.max_agents, features.max_map_elements
    steps, future, points = features.history_length, features.future_steps, features.points_per_element
    sample = empty_sample(agents, elements, steps, future, points)
    start = np.concatenate([[[0.0, 0.0]], rng.uniform(-60, 60, (agents - 1, 2))])
    heading = np.concatenate([[0.0], rng.uniform(-np.pi, np.pi, agents - 1)])
    speed = rng.uniform(0, 15, agents)
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)
    times = (np.arange(-steps + 1, future + 1)) * 0.1
    track = start[:, None] + (speed[:, None] * times)[..., None] * direction[:, None]
    sample.agent_history_xy[:] = track[:, :steps]
    sample.agent_history_heading[:] = heading[:, None]
    sample.agent_history_velocity[:] = (speed[:, None] * direction)[:, None]
    sample.agent_history_valid[:] = True
    sample.agent_type[:] = rng.choice([int(AgentType.VEHICLE), int(AgentType.PEDESTRIAN)], agents)
    sample.agent_size[:] = [4.5, 2.0]
    sample.agent_keypoint_xy[:] = track[:, steps - 1]
    sample.agent_keypoint_heading[:] = heading
    sample.agent_valid[:] = True
    sample.target_xy[:] = track[:, steps:]
    sample.target_heading[:] = heading[:, None]
    sample.target_valid[:] = True
    sample.agent_scored[:] = True
    centre = rng.uniform(-features.map_radius * 0.7, features.map_radius * 0.7, (elements, 2))
    lane_heading = rng.uniform(-np.pi, np.pi, elements)
    offsets = np.linspace(-features.max_segment_length / 2, features.max_segment_length / 2, points)
    lane_dir = np.stack([np.cos(lane_heading), np.sin(lane_heading)], -1)
    sample.map_points_xy[:] = centre[:, None] + offsets[None, :, None] * lane_dir[:, None]
    sample.map_points_valid[:] = True
    sample.map_type[:] = rng.choice([int(MapElementType.LANE), int(MapElementType.LANE_CONNECTOR)], elements)
    sample.map_on_route[:] = rng.random(elements) < 0.3
    sample.map_speed_limit[:] = 13.4
    sample.map_has_speed_limit[:] = True
    sample.map_keypoint_xy[:] = centre
    sample.map_keypoint_heading[:] = lane_heading
    sample.map_valid[:] = True
    return sample


def matmul_gflops(repeats: int = 5) -> float:
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * 2048**3 * repeats / (time.perf_counter() - start) / 1e9


class ModuleTimer:
    """Wall time of each top-level module's forward and backward.

    Forward: module hooks. Backward: from the first gradient reaching one of the module's outputs to
    the last of its parameters' gradients (autograd runs a module's backward as one stretch on CPU,
    ending at its first layers' parameters), so it covers modules whose inputs need no gradient too.
    """

    def __init__(self, model: nn.Module) -> None:
        self.totals: Dict[str, float] = defaultdict(float)
        self._started: Dict[str, float] = {}
        self._handles = []
        for name, module in model.named_children():
            children = list(module.named_children()) if isinstance(module, nn.ModuleList) else [(None, module)]
            for index, child in children:
                self._watch(name if index is None else f"{name}.{index}", child)

    def _watch(self, name: str, module: nn.Module) -> None:
        forward, backward = f"forward/{name}", f"backward/{name}"

        def forward_started(*_) -> None:
            self._started[forward] = time.perf_counter()

        def backward_started(_grad) -> None:
            self._started.setdefault(backward, time.perf_counter())

        def forward_done(_module, _inputs, outputs) -> None:
            self.totals[forward] += time.perf_counter() - self._started.pop(forward)
            tensors = outputs if isinstance(outputs, (tuple, list)) else [outputs]
            for tensor in tensors:
                if isinstance(tensor, torch.Tensor) and tensor.requires_grad:
                    tensor.register_hook(backward_started)

        def backward_done(_grads) -> None:
            self.totals[backward] += time.perf_counter() - self._started.pop(backward)

        self._handles += [module.register_forward_pre_hook(forward_started), module.register_forward_hook(forward_done)]
        parameters = [parameter for parameter in module.parameters() if parameter.requires_grad]
        if parameters:
            self._handles.append(torch.autograd.graph.register_multi_grad_hook(parameters, backward_done))

    def reset(self) -> None:
        self.totals.clear()
        self._started.clear()

    def remove(self) -> None:
        for handle in self._handles:
            handle.remove()


def _page_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def timed(clock: Dict[str, float], key: str, work: Callable):
    start = time.perf_counter()
    result = work()
    clock[key] += time.perf_counter() - start
    return result


def autocast(precision: str) -> torch.autocast:
    """What Lightning's `precision` runs the forward and the objective under on the CPU."""
    if precision not in TRAINING_PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(TRAINING_PRECISIONS)}, got {precision!r}")
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16-mixed")


def breakdown(module: PolarisLightningModule, optimizer: torch.optim.Optimizer, batch, steps: int,
              precision: str = "32-true") -> Dict[str, object]:
    """Median per-step seconds of every part of an optimiser step (see the module docstring)."""
    timer = ModuleTimer(module.model)
    per_step: Dict[str, List[float]] = defaultdict(list)
    faults: List[int] = []
    for _ in range(steps):
        timer.reset()
        clock: Dict[str, float] = defaultdict(float)
        faults_before, start = _page_faults(), time.perf_counter()
        with autocast(precision):
            output = timed(clock, "forward", lambda: module.model(batch))
            loss = timed(clock, "objective", lambda: module.objective(output, batch)["loss"])
        optimizer.zero_grad(set_to_none=True)
        timed(clock, "backward", loss.backward)
        timed(clock, "clip_gradients", lambda: clip_gradients(module.model.parameters(), module.optim_config))
        timed(clock, "optimizer_step", optimizer.step)
        total = time.perf_counter() - start
        faults.append(_page_faults() - faults_before)
        for key, value in timer.totals.items():
            per_step[key].append(value)
        for phase in ("forward", "backward"):
            inside = sum(value for key, value in timer.totals.items() if key.startswith(f"{phase}/"))
            per_step[f"{phase}/rest"].append(clock[phase] - inside)
        for key in ("objective", "clip_gradients", "optimizer_step"):
            per_step[key].append(clock[key])
        per_step["step"].append(total)
    timer.remove()
    return {"seconds": {key: round(statistics.median(values), 4) for key, values in per_step.items()},
            "minor_page_faults_per_step": int(statistics.median(faults))}


def data_loading(batch_size: int, features: FeatureConfig, cache: Optional[Path], batches: int) -> Dict[str, object]:
    """Seconds to read one batch of cached samples and to collate it (median over `batches`)."""
    from polaris_planner.features.cache import CachedSampleDataset, build_cache
    from polaris_planner.scene import save_scenario
    from polaris_planner.worlds import generate_scenario

    with tempfile.TemporaryDirectory() as scratch:
        if cache is None:
            cache = Path(scratch) / "cache"
            paths = []
            for seed, scenario_type in enumerate(("following_lane_with_lead", "starting_left_turn")):
                path = Path(scratch) / f"{scenario_type}.polaris.npz"
                save_scenario(generate_scenario(scenario_type, seed), path)
                paths.append(path)
            build_cache(paths, cache, features, progress=False)
        dataset = CachedSampleDataset(cache, features)
        rng = np.random.default_rng(0)
        reads, collations = [], []
        for _ in range(batches):
            items = rng.integers(0, len(dataset), batch_size)
            start = time.perf_counter()
            samples = [dataset[int(item)] for item in items]
            middle = time.perf_counter()
            collate(samples)
            reads.append(middle - start)
            collations.append(time.perf_counter() - middle)
        return {"cached_samples": len(dataset), "read_s": round(statistics.median(reads), 4),
                "collate_s": round(statistics.median(collations), 4)}


def bench(batch_size: int, steps: int, warmup: int, cartesian: bool, features: FeatureConfig,
          with_breakdown: bool = False, precision: str = "32-true") -> Dict[str, object]:
    config = PolarisConfig.nuplan(coordinates="cartesian") if cartesian else PolarisConfig.nuplan()
    module = PolarisLightningModule(config, features, OptimConfig(warmup_steps=10, total_steps=1000))
    module.train()
    optimizer = module.configure_optimizers()["optimizer"]
    rng = np.random.default_rng(0)
    batch = collate([busy_sample(rng, features) for _ in range(batch_size)])
    times: List[float] = []
    cpu: List[float] = []
    for step in range(warmup + steps):
        start, start_cpu = time.perf_counter(), time.process_time()
        with autocast(precision):
            loss = module.objective(module.model(batch), batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_gradients(module.model.parameters(), module.optim_config)
        optimizer.step()
        if step >= warmup:
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
    median = statistics.median(times)
    result: Dict[str, object] = {
        "parameters": sum(p.numel() for p in module.model.parameters()),
        "batch_size": batch_size,
        "step_s": {"median": round(median, 3), "min": round(min(times), 3), "max": round(max(times), 3)},
        "cpu_s_per_step": round(statistics.median(cpu), 3),
        "samples_per_s": round(batch_size / median, 2),
    }
    if with_breakdown:
        result["breakdown"] = breakdown(module, optimizer, batch, steps, precision)
    return result


def print_breakdown(parts: Dict[str, object], data: Dict[str, object]) -> None:
    seconds = parts["seconds"]
    step = seconds["step"]
    print("where a step's time goes (median seconds, share of the step):")
    for key, value in seconds.items():
        if key != "step":
            print(f"  {key:<28} {value:8.4f}  {100 * value / step:5.1f} %")
    print(f"  {'step (these steps)':<28} {step:8.4f}")
    print(f"minor page faults per step: {parts['minor_page_faults_per_step']:,}")
    print(f"one batch from the feature cache ({data['cached_samples']} samples cached): "
          f"read {data['read_s']} s, collate {data['collate_s']} s")


REPOSITORY = Path(__file__).resolve().parents[1]
# The options both trees get as they are; the others (--precision) only the current tree knows.
SHARED_OPTIONS = ("batch_size", "threads", "steps", "warmup", "max_agents", "max_map_elements")


@contextlib.contextmanager
def exported_revision(rev: str, repository: Path = REPOSITORY) -> Iterator[Path]:
    """REV's tracked files in a temporary folder (removed afterwards); a bad REV is a clear error."""
    resolved = subprocess.run(["git", "-C", str(repository), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                              capture_output=True, text=True)
    if resolved.returncode:
        raise ValueError(f"--baseline-rev {rev!r} is not a commit of {repository}: {resolved.stderr.strip()}")
    with tempfile.TemporaryDirectory(prefix="bench_training_baseline_") as folder:
        archive = subprocess.run(["git", "-C", str(repository), "archive", resolved.stdout.strip()],
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
        yield Path(folder)


def shared_arguments(args: argparse.Namespace) -> List[str]:
    """The command-line options of `SHARED_OPTIONS` as `args` holds them, plus --cartesian if set."""
    flags = [f"--{name.replace('_', '-')}={getattr(args, name)}" for name in SHARED_OPTIONS]
    return flags + (["--cartesian"] if args.cartesian else [])


def run_tree(root: Path, arguments: Sequence[str]) -> Dict[str, object]:
    """This benchmark of the tree at `root` (its own script and package) in a subprocess: its JSON result."""
    env = dict(os.environ, PYTHONPATH=str(root))
    done = subprocess.run([sys.executable, str(root / "scripts" / "bench_training.py"), *arguments, "--json"],
                          cwd=root, env=env, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"the benchmark of {root} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare(current: Sequence[Dict[str, object]], baseline: Sequence[Dict[str, object]]) -> Dict[str, object]:
    """Both trees' repetitions summarised: median samples/s each, their ratio (current / baseline), the
    ratio of each A/B pair (run back to back, so under about the same load), and the ratio of the median
    CPU seconds per step (baseline / current), which other jobs on the machine disturb less."""
    if not current or len(current) != len(baseline):
        raise ValueError(f"need as many current as baseline repetitions (>= 1), got {len(current)} and {len(baseline)}")

    def values(results: Sequence[Dict[str, object]], key: str) -> List[float]:
        return [float(result[key]) for result in results]

    ours, theirs = values(current, "samples_per_s"), values(baseline, "samples_per_s")
    ours_median, theirs_median = statistics.median(ours), statistics.median(theirs)
    cpu_ratio = statistics.median(values(baseline, "cpu_s_per_step")) / statistics.median(values(current, "cpu_s_per_step"))
    return {"current_samples_per_s": ours, "baseline_samples_per_s": theirs,
            "current_median": round(ours_median, 2), "baseline_median": round(theirs_median, 2),
            "ratio": round(ours_median / theirs_median, 3),
            "pair_ratios": [round(a / b, 3) for a, b in zip(ours, theirs)],
            "cpu_ratio": round(cpu_ratio, 3)}


def side_by_side(args: argparse.Namespace) -> Dict[str, object]:
    """The current tree and --baseline-rev, alternating (A B, B A, A B, ...) --repeats times."""
    shared = shared_arguments(args)
    current_arguments = shared + [f"--precision={args.precision}"]
    current, baseline = [], []
    before = matmul_gflops()
    with exported_revision(args.baseline_rev) as baseline_root:
        for repeat in range(args.repeats):
            order = [("current", REPOSITORY, current_arguments, current), ("baseline", baseline_root, shared, baseline)]
            for _, root, arguments, results in order if repeat % 2 == 0 else order[::-1]:
                results.append(run_tree(root, arguments))
    summary = compare(current, baseline)
    summary.update({"baseline_rev": args.baseline_rev, "repeats": args.repeats, "current_precision": args.precision,
                    "settings": shared, "matmul_gflops_before": round(before, 1),
                    "matmul_gflops_after": round(matmul_gflops(), 1), "current": current, "baseline": baseline})
    return summary


def print_side_by_side(summary: Dict[str, object]) -> None:
    print(f"side by side, {summary['repeats']} alternating repetitions, {' '.join(summary['settings'])}:")
    print(f"  current ({summary['current_precision']}): median {summary['current_median']} samples/s "
          f"{summary['current_samples_per_s']}")
    print(f"  baseline {summary['baseline_rev']}: median {summary['baseline_median']} samples/s "
          f"{summary['baseline_samples_per_s']}")
    print(f"  ratio current / baseline: {summary['ratio']} (per pair {summary['pair_ratios']}); "
          f"CPU-s per step, baseline / current: {summary['cpu_ratio']}")
    print(f"2048^2 matmul: {summary['matmul_gflops_before']} GFLOP/s before, {summary['matmul_gflops_after']} after "
          "(300-320 on a quiet machine)")


def markdown(result: Dict[str, object]) -> str:
    """The docs' table of one run: the scene size, the step's median wall and CPU time, samples/s, load."""
    from polaris_planner.evaluation.markdown import markdown_table

    row = [f"ego + {result['agents'] - 1} agents, {result['map_elements']} map segments", result["batch_size"],
           result["threads"], f"{result['step_s']['median']} s", result["cpu_s_per_step"], result["samples_per_s"],
           f"{result['matmul_gflops_before']:.0f} -> {result['matmul_gflops_after']:.0f}"]
    return markdown_table(["scene", "batch", "threads", "step (median)", "CPU-s per step", "samples/s",
                           "matmul GFLOP/s"], [row])


def arguments() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5, help="timed optimiser steps")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    parser.add_argument("--cartesian", action="store_true", help="time the Cartesian ablation instead")
    parser.add_argument("--max-agents", type=int, default=FeatureConfig().max_agents, help="agents besides the ego")
    parser.add_argument("--max-map-elements", type=int, default=FeatureConfig().max_map_elements)
    parser.add_argument("--precision", choices=TRAINING_PRECISIONS, default="32-true",
                        help="bf16-mixed: forward and objective under CPU bf16 autocast, as Lightning's bf16-mixed")
    parser.add_argument("--breakdown", action="store_true", help="also time each part of a step and the data loading")
    parser.add_argument("--cache", type=Path, default=None,
                        help="feature cache to time data loading on (default: one built from two procedural scenarios)")
    parser.add_argument("--baseline-rev", default=None,
                        help="also time this git revision, side by side (see the module docstring)")
    parser.add_argument("--repeats", type=int, default=3, help="A/B repetitions with --baseline-rev")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table")
    return parser


def main() -> None:
    parser = arguments()
    args = parser.parse_args()
    if args.baseline_rev is not None:
        if args.breakdown or args.markdown or args.cache or args.repeats < 1:
            parser.error("--baseline-rev compares samples/s only: no --breakdown, --markdown or --cache; --repeats >= 1")
        summary = side_by_side(args)
        if args.json:
            print(json.dumps(summary))
        else:
            print_side_by_side(summary)
        return
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    before = matmul_gflops()
    features = FeatureConfig(max_agents=args.max_agents, max_map_elements=args.max_map_elements)
    result = bench(args.batch_size, args.steps, args.warmup, args.cartesian, features, args.breakdown, args.precision)
    if args.breakdown:
        result["data_loading"] = data_loading(args.batch_size, features, args.cache, batches=max(args.steps, 3))
    result.update({"threads": args.threads, "precision": args.precision, "cartesian": args.cartesian, "agents": 1 + features.max_agents,
                   "map_elements": features.max_map_elements, "matmul_gflops_before": round(before, 1),
                   "matmul_gflops_after": round(matmul_gflops(), 1)})
    if args.json:
        print(json.dumps(result))
        return
    if args.markdown:
        print(markdown(result))
        return
    step = result["step_s"]
    print(f"Polaris ({'Cartesian' if args.cartesian else 'polar'}), {result['parameters']:,} parameters, "
          f"batch {args.batch_size}, {args.threads} threads, {args.precision}, {result['agents']} agents, {result['map_elements']} map elements")
    print(f"optimiser step: median {step['median']} s (min {step['min']}, max {step['max']}) "
          f"-> {result['samples_per_s']} samples/s; {result['cpu_s_per_step']} CPU-s per step (all threads)")
    if args.breakdown:
        print_breakdown(result["breakdown"], result["data_loading"])
    print(f"2048^2 matmul: {result['matmul_gflops_before']} GFLOP/s before, {result['matmul_gflops_after']} after "
          "(300-320 on a quiet machine)")


if __name__ == "__main__":
    main()
