"""Benchmark the Polaris network on CPU: parameters, forward latency, peak memory, component split.

Sizes (issue 2): nuPlan-like = ego + 32 agents x 21 history steps, 80 map elements x 20 points,
80 future steps; Argoverse 2-like = 48 agents x 50 steps, 120 lanes x 20 points, 60 future steps.
The machine may be shared: a 2048 x 2048 fp32 matmul is timed before and after as a load indicator
(about 300 GFLOP/s on a quiet 2-core machine of this kind).

    python scripts/bench_model.py               # human-readable table
    python scripts/bench_model.py --json        # one JSON object
    python scripts/bench_model.py --markdown    # the docs' table
    python scripts/bench_model.py --reference   # also each case with the compiled CPU kernels off
    python scripts/bench_model.py --reference --rounds 5 --cases nuplan_b1   # alternating, pooled

At inference the network runs through `polaris_planner.kernels.engine` (the compiled CPU kernels where they build);
`kernels` / `fused_cpu_kernels` says whether they ran.
"""

from __future__ import annotations

import argparse
import ctypes
import itertools
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Dict, List

import numpy as np
import torch
from tqdm import tqdm

from polaris_planner import kernels
from polaris_planner.kernels.engine import InferenceEngine
from polaris_planner.contract import PolarisBatch, collate, empty_sample
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.polaris import Polaris
from polaris_planner.runtime import retain_freed_memory

log = logging.getLogger("bench_model")

COMPONENTS = ("agent_encoder", "map_encoder", "scene_encoder", "decoder", "refinement", "agent_head")


@dataclass(frozen=True)
class Case:
    name: str
    preset: str
    batch: int
    agents: int  # including the ego / focal agent
    elements: int
    points: int = 20


CASES = (
    Case("nuplan_b1", "nuplan", 1, 33, 80),
    Case("nuplan_b8", "nuplan", 8, 33, 80),
    Case("av2_b1", "av2", 1, 48, 120),
    Case("av2_b8", "av2", 8, 48, 120),
)


def make_config(preset: str) -> PolarisConfig:
    return PolarisConfig.nuplan() if preset == "nuplan" else PolarisConfig.argoverse2()


def synthetic_batch(config: PolarisConfig, case: Case, seed: int = 0) -> PolarisBatch:
    """Fully populated random scenes of the case's size (every token valid: the worst case)."""
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(case.batch):
        s = empty_sample(case.agents, case.elements, config.history_steps, config.future_steps, case.points)
        t = config.history_steps
        start = rng.uniform(-60, 60, size=(case.agents, 1, 2))
        start[0] = 0.0
        velocity = rng.normal(0, 5, size=(case.agents, 1, 2))
        steps = (np.arange(t) - (t - 1))[None, :, None] * 0.1
        s.agent_history_xy[:] = start + velocity * steps
        s.agent_history_velocity[:] = np.broadcast_to(velocity, s.agent_history_velocity.shape)
        s.agent_history_heading[:] = np.arctan2(velocity[..., 1], velocity[..., 0])
        s.agent_history_valid[:] = True
        s.agent_type[:] = rng.integers(0, config.num_agent_types, case.agents)
        s.agent_keypoint_xy[:] = s.agent_history_xy[:, -1]
        s.agent_keypoint_heading[:] = s.agent_history_heading[:, -1]
        s.agent_valid[:] = True
        lane_start = rng.uniform(-80, 80, size=(case.elements, 1, 2))
        direction = rng.normal(size=(case.elements, 1, 2))
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        s.map_points_xy[:] = lane_start + direction * 2.0 * np.arange(case.points)[None, :, None]
        s.map_points_valid[:] = True
        s.map_keypoint_xy[:] = s.map_points_xy[:, case.points // 2]
        s.map_keypoint_heading[:] = np.arctan2(direction[:, 0, 1], direction[:, 0, 0])
        s.map_valid[:] = True
        samples.append(s)
    return collate(samples)


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    """Best-of fp32 matmul throughput: a load indicator for the shared machine."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


class ComponentTimer:
    """Wall time per top-level component via forward hooks (the rest is input features and glue)."""

    def __init__(self, model: Polaris) -> None:
        self.totals: Dict[str, float] = {name: 0.0 for name in COMPONENTS}
        self._start: Dict[int, float] = {}
        modules = {name: [getattr(model, name)] for name in COMPONENTS if name != "refinement"}
        modules["refinement"] = list(model.refinements)
        for name, group in modules.items():
            for module in group:
                module.register_forward_pre_hook(self._pre)
                module.register_forward_hook(self._post(name))

    def _pre(self, module, args) -> None:
        self._start[id(module)] = time.perf_counter()

    def _post(self, name: str):
        def hook(module, args, output) -> None:
            self.totals[name] += time.perf_counter() - self._start.pop(id(module))
        return hook

    def reset(self) -> None:
        for name in self.totals:
            self.totals[name] = 0.0


def _read_status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status (this script measures memory on Linux)")


def bench_case(case: Case, repeats: int, warmup: int, threads: int, keep_freed: bool) -> Dict[str, object]:
    """Time one case in this (fresh) process. Peak memory: after the warm-up (libraries and kernels
    loaded), free heap memory is handed back to the OS and the resident high-water mark is reset;
    the peak is then the high-water mark during the timed passes minus the resident size before them,
    i.e. the working memory of a forward pass (weights, batch and interpreter excluded).

    `keep_freed`: keep freed memory for reuse, as the planner and the CLI do (`polaris_planner.runtime`);
    without it every pass page-faults its temporaries afresh."""
    if keep_freed:
        retain_freed_memory()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = Polaris(make_config(case.preset)).eval()
    batch = synthetic_batch(model.config, case)
    timer = ComponentTimer(model)
    engine = InferenceEngine(model)
    times: List[float] = []
    cpu_times: List[float] = []
    with torch.inference_mode():
        for _ in range(warmup):
            engine(batch)
        timer.reset()
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets VmHWM to the current resident size
        resident_before = _read_status_kb("VmRSS")
        for _ in range(repeats):
            start, cpu_start = time.perf_counter(), time.process_time()
            engine(batch)
            times.append((time.perf_counter() - start) * 1e3)
            cpu_times.append((time.process_time() - cpu_start) * 1e3)
    peak_mb = (_read_status_kb("VmHWM") - resident_before) / 1024.0
    fused = engine.fused
    split = {name: timer.totals[name] * 1e3 / repeats for name in COMPONENTS}
    split["inputs_and_glue"] = sum(times) / repeats - sum(split.values())
    return {
        "times_ms": times,
        "cpu_times_ms": cpu_times,
        "median": statistics.median(times),
        "min": min(times),
        "median_per_sample": statistics.median(times) / case.batch,
        # CPU time of all threads (OpenMP spin-waits included): with --threads 1 it is the compute
        # cost, insensitive to the time other processes take the cores away.
        "cpu_median": statistics.median(cpu_times),
        "peak_memory_mb": peak_mb,
        "components_ms": split,
        # Whether the compiled CPU kernels ran (polaris_planner.kernels; off with POLARIS_CPU_KERNELS=0).
        "fused_cpu_kernels": fused,
    }


def _merge_rounds(rounds: List[Dict[str, object]], batch: int) -> Dict[str, object]:
    """One case's result over several fresh-process rounds: statistics of all timed passes pooled,
    component times and peak memory averaged."""
    times = [t for r in rounds for t in r["times_ms"]]
    cpu_times = [t for r in rounds for t in r["cpu_times_ms"]]
    merged = dict(rounds[0])
    merged.update(
        median=statistics.median(times), min=min(times), median_per_sample=statistics.median(times) / batch,
        cpu_median=statistics.median(cpu_times), times_ms=times, cpu_times_ms=cpu_times, rounds=len(rounds),
        peak_memory_mb=statistics.mean(r["peak_memory_mb"] for r in rounds),
        components_ms={k: statistics.mean(r["components_ms"][k] for r in rounds) for k in rounds[0]["components_ms"]},
    )
    return merged


def run(
    repeats: int, warmup: int, threads: int, cases: List[Case], keep_freed: bool, reference: bool, rounds: int = 1
) -> Dict[str, object]:
    """All cases, each in its own process (clean memory high-water mark, no allocator carry-over);
    with `reference`, each case again with the compiled kernels off (`<case>_pytorch`). With several
    `rounds` the processes alternate (case, its reference, next case, ...) round after round, so that
    a load change on the shared machine falls on both variants alike."""
    torch.set_num_threads(threads)
    result: Dict[str, object] = {"threads": threads, "repeats": repeats, "rounds": rounds,
                                 "retain_freed_memory": keep_freed}
    result["load_average_before"] = os.getloadavg()[0]
    result["matmul_gflops_before"] = matmul_gflops()
    result["params"] = {
        preset: sum(p.numel() for p in Polaris(make_config(preset)).parameters()) for preset in ("av2", "nuplan")
    }
    variants = [(case, pytorch_only) for case in cases for pytorch_only in ((False, True) if reference else (False,))]
    collected: Dict[str, List[Dict[str, object]]] = {}
    for _, (case, pytorch_only) in tqdm(list(itertools.product(range(rounds), variants)), desc="runs", disable=None):
        command = [sys.executable, __file__, "--worker", case.name, "--repeats", str(repeats),
                   "--warmup", str(warmup), "--threads", str(threads)] + ([] if keep_freed else ["--default-allocator"])
        env = dict(os.environ, **{kernels.SWITCH: "0"}) if pytorch_only else None
        done = subprocess.run(command, check=True, capture_output=True, text=True, env=env)
        collected.setdefault(case.name + ("_pytorch" if pytorch_only else ""), []).append(json.loads(done.stdout))
    batches = {case.name + suffix: case.batch for case in cases for suffix in ("", "_pytorch")}
    result["forward_ms"] = {name: _merge_rounds(r, batches[name]) for name, r in collected.items()}
    result["matmul_gflops_after"] = matmul_gflops()
    result["load_average_after"] = os.getloadavg()[0]
    return result


def print_human(result: Dict[str, object]) -> None:
    print(f"threads {result['threads']}, {result['repeats']} repeats; matmul 2048^2 fp32: "
          f"{result['matmul_gflops_before']:.0f} GFLOP/s before, {result['matmul_gflops_after']:.0f} after; "
          f"load average {result['load_average_before']:.1f} -> {result['load_average_after']:.1f}; "
          f"{'freed memory retained for reuse' if result['retain_freed_memory'] else 'default allocator'}")
    for preset, count in result["params"].items():
        print(f"parameters {preset:7s} {count:,}")
    print(f"{'case':17s} {'kernels':>7s} {'median':>8s} {'min':>8s} {'/sample':>8s} {'cpu':>8s} {'peak MB':>8s}  "
          "components (ms)")
    for name, r in result["forward_ms"].items():
        parts = " ".join(f"{k}={v:.1f}" for k, v in r["components_ms"].items())
        print(f"{name:17s} {'yes' if r['fused_cpu_kernels'] else 'no':>7s} {r['median']:8.1f} {r['min']:8.1f} {r['median_per_sample']:8.1f} {r['cpu_median']:8.1f} "
              f"{r['peak_memory_mb']:8.1f}  {parts}")


def markdown(result: Dict[str, object]) -> str:
    """The docs' table: one row per case (ms at the run's threads), the load indicator in the last column."""
    from polaris_planner.evaluation.markdown import markdown_table

    load = f"{result['matmul_gflops_before']:.0f} -> {result['matmul_gflops_after']:.0f}"
    rows = [[name, "yes" if r["fused_cpu_kernels"] else "no", f"{r['median']:.1f}", f"{r['min']:.1f}",
             f"{r['median_per_sample']:.1f}", f"{r['peak_memory_mb']:.0f}", result["threads"], load]
            for name, r in result["forward_ms"].items()]
    return markdown_table(["case", "kernels", "median", "min", "per sample", "peak MB", "threads", "matmul GFLOP/s"],
                          rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--markdown", action="store_true", help="print the docs' markdown table")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cases", nargs="*", default=[c.name for c in CASES], choices=[c.name for c in CASES])
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave glibc's malloc settings as they are (the planner keeps freed memory for reuse)")
    parser.add_argument("--reference", action="store_true",
                        help="also time every case with the compiled CPU kernels off (PyTorch ops only), "
                             "reported as <case>_pytorch")
    parser.add_argument("--rounds", type=int, default=1,
                        help="fresh processes per case (alternating with --reference); statistics pool all passes")
    parser.add_argument("--worker", choices=[c.name for c in CASES], help=argparse.SUPPRESS)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.worker:  # internal: one case in a fresh process, JSON on stdout
        case = next(c for c in CASES if c.name == args.worker)
        print(json.dumps(bench_case(case, args.repeats, args.warmup, args.threads, not args.default_allocator)))
        return
    cases = [c for c in CASES if c.name in args.cases]
    result = run(args.repeats, args.warmup, args.threads, cases, not args.default_allocator, args.reference, args.rounds)
    if args.json:
        print(json.dumps(result))
    elif args.markdown:
        print(markdown(result))
    else:
        print_human(result)


if __name__ == "__main__":
    main()
