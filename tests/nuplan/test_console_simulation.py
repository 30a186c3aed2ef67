"""`nuplan_run_simulation` as a user runs it: the installed console script in a subprocess, with the
devkit's default main callbacks (the metric summary among them), must end with exit status 0.

The in-process closed-loop tests pick their callbacks and call the runner directly, so they cannot see
a failure in the devkit's end-of-run callbacks: pandas 3 made every simulation end with exit status 1
there (a read-only array in the metric summary) after the scores were written.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)

SCRIPT = "nuplan_run_simulation"
DURATION_S = 2.0  # 20 steps of log replay: the test is about the run's end, not the driving


def _console_script() -> str:
    """The script beside this interpreter (a venv's bin/), else the one on PATH."""
    beside = Path(sys.executable).with_name(SCRIPT)
    found = str(beside) if beside.is_file() else shutil.which(SCRIPT)
    if found is None:
        pytest.skip(f"{SCRIPT} is not installed: install the package (pip install -e .) to test its console scripts")
    return found


def test_console_script_simulation_exits_zero_with_the_default_callbacks(devkit_scenarios, scenario_dir, tmp_path):
    token = devkit_scenarios["following_lane_with_lead/0"].token
    environment = {**os.environ, "NUPLAN_EXP_ROOT": str(tmp_path), "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [
            _console_script(),
            "+simulation=closed_loop_nonreactive_agents",
            "planner=log_future_planner",
            "scenario_builder=polaris_synthetic",
            f"scenario_builder.path={scenario_dir}",
            f"scenario_builder.scenario_duration={DURATION_S}",
            "scenario_filter=all_scenarios",
            f"scenario_filter.scenario_tokens=['{token}']",
            "worker=sequential",
            f"group={tmp_path}",
            "experiment_uid=console",
        ],
        cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    (output,) = [path.parent for path in tmp_path.rglob("runner_report.parquet")]
    assert list((output / "aggregator_metric").glob("closed_loop_nonreactive_agents_weighted_average*.parquet"))
    assert list((output / "summary").glob("*.pdf")), "the metric summary callback wrote no summary"
