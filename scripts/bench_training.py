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
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np
import torch
from torch import nn

from polaris_planner.contract import AgentType, MapElementType, PolarisSample, collate, empty_sample
from polaris_planner.features.config import FeatureConfig
from polaris_planner.model.config import PolarisConfig
from polaris_planner.training.lightning_module import PolarisLightningModule
from polaris_planner.training.optim import OptimConfig, clip_gradients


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


def breakdown(module: PolarisLightningModule, optimizer: torch.optim.Optimizer, batch, steps: int) -> Dict[str, object]:
    """Median per-step seconds of every part of an optimiser step (see the module docstring)."""
    timer = ModuleTimer(module.model)
    per_step: Dict[str, List[float]] = defaultdict(list)
    faults: List[int] = []
    for _ in range(steps):
        timer.reset()
        clock: Dict[str, float] = defaultdict(float)
        faults_before, start = _page_faults(), time.perf_counter()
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
          with_breakdown: bool = False) -> Dict[str, object]:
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
        result["breakdown"] = breakdown(module, optimizer, batch, steps)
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


def markdown(result: Dict[str, object]) -> str:
    """The docs' table of one run: the scene size, the step's median wall and CPU time, samples/s, load."""
    from polaris_planner.evaluation.markdown import markdown_table

    row = [f"ego + {result['agents'] - 1} agents, {result['map_elements']} map segments", result["batch_size"],
           result["threads"], f"{result['step_s']['median']} s", result["cpu_s_per_step"], result["samples_per_s"],
           f"{result['matmul_gflops_before']:.0f} -> {result['matmul_gflops_after']:.0f}"]
    return markdown_table(["scene", "batch", "threads", "step (median)", "CPU-s per step", "samples/s",
                           "matmul GFLOP/s"], [row])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5, help="timed optimiser steps")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    parser.add_argument("--cartesian", action="store_true", help="time the Cartesian ablation instead")
    parser.add_argument("--max-agents", type=int, default=FeatureConfig().max_agents, help="agents besides the ego")
    parser.add_argument("--max-map-elements", type=int, default=FeatureConfig().max_map_elements)
    parser.add_argument("--breakdown", action="store_true", help="also time each part of a step and the data loading")
    parser.add_argument("--cache", type=Path, default=None,
                        help="feature cache to time data loading on (default: one built from two procedural scenarios)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    before = matmul_gflops()
    features = FeatureConfig(max_agents=args.max_agents, max_map_elements=args.max_map_elements)
    result = bench(args.batch_size, args.steps, args.warmup, args.cartesian, features, args.breakdown)
    if args.breakdown:
        result["data_loading"] = data_loading(args.batch_size, features, args.cache, batches=max(args.steps, 3))
    result.update({"threads": args.threads, "cartesian": args.cartesian, "agents": 1 + features.max_agents,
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
          f"batch {args.batch_size}, {args.threads} threads, {result['agents']} agents, {result['map_elements']} map elements")
    print(f"optimiser step: median {step['median']} s (min {step['min']}, max {step['max']}) "
          f"-> {result['samples_per_s']} samples/s; {result['cpu_s_per_step']} CPU-s per step (all threads)")
    if args.breakdown:
        print_breakdown(result["breakdown"], result["data_loading"])
    print(f"2048^2 matmul: {result['matmul_gflops_before']} GFLOP/s before, {result['matmul_gflops_after']} after "
          "(300-320 on a quiet machine)")


if __name__ == "__main__":
    main()
