"""`--markdown` outputs: the tables the docs show, built from given numbers (no benchmark is run)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from polaris_planner.evaluation.evaluate import METRIC_KEYS, format_markdown
from polaris_planner.evaluation.markdown import markdown_table

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # the scripts' dataclasses look their module up while being built
    spec.loader.exec_module(module)
    return module


def _cells(line: str) -> list:
    """A table line's cells, an escaped `\\|` kept inside its cell."""
    assert line.startswith("| ") and line.endswith(" |"), line
    return [cell.replace("\0", "|") for cell in line[2:-2].replace("\\|", "\0").split(" | ")]


def test_markdown_table_has_header_separator_and_rows_and_escapes_bars():
    text = markdown_table(["a", "b"], [[1, "x|y"], [2.5, ""]])
    assert text.splitlines() == ["| a | b |", "| --- | --- |", "| 1 | x\\|y |", "| 2.5 |  |"]
    assert _cells(text.splitlines()[2]) == ["1", "x|y"]


def test_markdown_table_refuses_a_row_of_another_width():
    with pytest.raises(ValueError, match="3 cells, the header 2"):
        markdown_table(["a", "b"], [[1, 2, 3]])


def test_evaluate_markdown_rows_per_method_with_every_metric_to_two_decimals():
    metrics = {"polaris": {key: 1.0 + i / 1000 for i, key in enumerate(METRIC_KEYS)},
               "constant_velocity": {key: 16.714 for key in METRIC_KEYS}}
    lines = format_markdown(metrics).splitlines()
    assert _cells(lines[0]) == ["method", *METRIC_KEYS]
    assert _cells(lines[2]) == ["polaris", "1.00", "1.00", "1.00", "1.00", "1.00", "1.00", "1.01", "1.01"]
    assert _cells(lines[3]) == ["constant_velocity"] + ["16.71"] * len(METRIC_KEYS)


def test_bench_planner_markdown_is_one_row_of_medians_memory_and_fallbacks():
    result = {"planner": "polaris_planner", "threads": 2, "load_average": 1.27, "memory_steps": 101,
              "fallback_steps": 0, "memory_mb": {"after_100": 640.0, "after_last": 640.04, "growth": 0.04},
              "step_ms": {"median": 33.84, "p90": 43.11, "features": 2.46, "inference": 27.31, "conversion": 4.19,
                          "cpu": 60.0}}
    lines = _script("bench_planner").markdown(result).splitlines()
    assert len(lines) == 3
    assert _cells(lines[2]) == ["polaris_planner", "2", "1.3", "**33.8**", "43.1", "2.5", "27.3", "4.2",
                                "+0.0 MB over 101 steps", "0"]


def test_bench_model_markdown_rows_per_case_with_the_load_indicator():
    case = {"fused_cpu_kernels": True, "median": 37.31, "min": 36.44, "median_per_sample": 37.31, "peak_memory_mb": 9.8}
    result = {"threads": 2, "matmul_gflops_before": 124.4, "matmul_gflops_after": 186.6,
              "forward_ms": {"nuplan_b1": case, "nuplan_b1_pytorch": dict(case, fused_cpu_kernels=False, median=126.3)}}
    lines = _script("bench_model").markdown(result).splitlines()
    assert _cells(lines[0])[:3] == ["case", "kernels", "median"]
    assert _cells(lines[2]) == ["nuplan_b1", "yes", "37.3", "36.4", "37.3", "10", "2", "124 -> 187"]
    assert _cells(lines[3])[:3] == ["nuplan_b1_pytorch", "no", "126.3"]


def test_bench_training_markdown_names_the_scene_and_the_rate():
    result = {"agents": 17, "map_elements": 48, "batch_size": 16, "threads": 2, "step_s": {"median": 2.353},
              "cpu_s_per_step": 4.1, "samples_per_s": 6.8, "matmul_gflops_before": 301.2, "matmul_gflops_after": 299.6}
    lines = _script("bench_training").markdown(result).splitlines()
    assert _cells(lines[2]) == ["ego + 16 agents, 48 map segments", "16", "2", "2.353 s", "4.1", "6.8", "301 -> 300"]


def test_run_benchmark_markdown_scores_each_challenge_and_counts_failures():
    pytest.importorskip("pandas", reason="the benchmark's scores are read with pandas (a devkit dependency)")
    from polaris_planner.nuplan.planning.metrics.run_scores import PlannerRunScore

    script = _script("run_benchmark")
    nonreactive = script.ChallengeResult("closed_loop_nonreactive_agents", 0.0, 0, "")
    reactive = script.ChallengeResult("closed_loop_reactive_agents", 0.0, 0, "")
    nonreactive.scores = {"IDMPlanner": PlannerRunScore(0.89524, 0.89524, 0.89524, 28, 0),
                          "PolarisPlanner": PlannerRunScore(0.40151, 0.41, 0.4163, 28, 1)}
    reactive.scores = {"IDMPlanner": PlannerRunScore(0.899, 0.899, 0.899, 28, 0)}
    lines = script.markdown_scores([nonreactive, reactive]).splitlines()
    assert _cells(lines[0]) == ["planner", "NR-CLS", "R-CLS", "failed"]
    assert _cells(lines[2]) == ["IDMPlanner", "0.8952", "0.8990", "0/56"]
    assert _cells(lines[3]) == ["PolarisPlanner", "0.4015", "-", "1/28"]


def test_recovery_benchmark_markdown_puts_both_starts_side_by_side():
    pytest.importorskip("pandas", reason="the benchmark's scores are read with pandas (a devkit dependency)")
    from polaris_planner.nuplan.planning.metrics.run_scores import PlannerRunScore

    script = _script("recovery_benchmark")
    by_start = {}
    for start, score, drivable in (("logged", 0.90321, 0.964), ("perturbed", 0.72119, 0.857)):
        result = script.ChallengeResult("closed_loop_nonreactive_agents", 0.0, 0, "")
        result.scores = {"WorldExpertPlanner": PlannerRunScore(score, score, score, 28, 0)}
        result.metric_means = {"WorldExpertPlanner": {"drivable_area_compliance": drivable,
                                                      "no_ego_at_fault_collisions": 1.0}}
        by_start[start] = result
    lines = script.markdown({"world_expert_planner": by_start}, "closed_loop_nonreactive_agents").splitlines()
    assert _cells(lines[0])[:3] == ["planner", "NR-CLS, log's start", "NR-CLS, perturbed start"]
    assert _cells(lines[2]) == ["world_expert_planner", "0.9032", "0.7212", "0.96 / 0.86", "1.00 / 1.00",
                                "nan / nan", "nan / nan"]


def test_bench_worlds_markdown_rows_per_type_and_the_mean_rate():
    summary = {"per_type": {"changing_lane": {"cpu_s": 0.183, "wall_s": 0.456}}, "mean_cpu_s": 0.2326,
               "mean_wall_s": 0.54, "scenarios_per_second_per_core_cpu": 4.2992}
    lines = _script("bench_worlds").markdown(summary).splitlines()
    assert _cells(lines[0]) == ["type", "CPU s", "wall s"]
    assert _cells(lines[2]) == ["changing_lane", "0.18", "0.46"]
    assert _cells(lines[3]) == ["**mean**", "**0.23 (4.3 scenarios/s per core)**", "0.54"]


def test_feature_stats_markdown_flattens_nested_statistics_one_column_per_source():
    columns = {"av2": {"frames": 9, "lane_token_length_m": [15.43, 20.91, 27.2], "source_map": {"lanes": 12.0}},
               "procedural:default": {"frames": 448, "lane_token_length_m": [18.4, 25.0, float("nan")],
                                      "source_map": {"lanes": 3.0}}}
    lines = _script("feature_stats").markdown(columns).splitlines()
    assert _cells(lines[0]) == ["statistic", "av2", "procedural:default"]
    assert _cells(lines[3]) == ["`lane_token_length_m`", "15.4/20.9/27.2", "18.4/25/-"]
    assert _cells(lines[4]) == ["`source_map.lanes`", "12", "3"]


def test_probe_behaviour_markdown_has_a_light_and_a_drift_table_per_checkpoint():
    stage = {"proposal": [0.41, 2.2, 9.24], "refined": [0.23, 1.53, 8.16]}
    green = {"proposal": [0.94, 3.45, 11.93], "refined": [0.78, 2.99, 10.82]}
    results = {"/x/polaris_procedural.pt": {
        "light": {"frames": 96, "horizons_s": [2.0, 4.0, 8.0], "expert": [0.2, 1.61, 9.28], "red": stage,
                  "red_to_green": green},
        "drift": {"frames": 128, "horizons_s": [2.0, 4.0, 8.0], "as_is": stage, "shifted_rigid": green}}}
    light, drift = _script("probe_behaviour").markdown(results).split("\n\n")
    assert _cells(light.splitlines()[0])[2] == "expert, 2 / 4 / 8 s"
    assert _cells(light.splitlines()[2]) == ["polaris_procedural.pt", "96", "0.20 / 1.61 / 9.28", "0.23 / 1.53 / 8.16",
                                             "0.78 / 2.99 / 10.82", "0.41 / 2.20 / 9.24", "0.94 / 3.45 / 11.93"]
    assert _cells(drift.splitlines()[2]) == ["polaris_procedural.pt", "128", "0.23 / 1.53 / 8.16", "-",
                                             "0.78 / 2.99 / 10.82", "-"]
