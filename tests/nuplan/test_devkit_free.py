"""The plugin's devkit-free parts import where nuplan-devkit is missing, so their tests run everywhere."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEVKIT_FREE = (
    "polaris_planner.nuplan.devkit",
    "polaris_planner.nuplan.script.launcher",
    "polaris_planner.nuplan.planning.simulation.planner.plan_kinematics",
    "polaris_planner.nuplan.planning.training.preprocessing.feature_builders.history_grid",
    "polaris_planner.nuplan.planning.training.preprocessing.feature_builders.route",
)


@pytest.mark.parametrize("module", DEVKIT_FREE)
def test_module_imports_with_the_devkit_blocked(module):
    # A None entry in sys.modules makes every `import nuplan...` raise ImportError, as on a machine without it.
    code = f"import sys; sys.modules['nuplan'] = None; import {module}"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
