"""`.ci/run`: the README's test command, its exit status, pytest's own output, then what was skipped and why."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LOG = """\
........s.....F
=========================== short test summary info ============================
SKIPPED [1] tests/nuplan/test_map.py:12: nuplan-devkit is not installed (see docs/nuplan.md); the devkit adapter tests need it
SKIPPED [1] tests/nuplan/planning/test_planner.py:15: nuplan-devkit is not installed (see docs/nuplan.md); the devkit adapter tests need it
SKIPPED [2] tests/av2/test_metrics.py:87: could not import 'av2.datasets.motion_forecasting.eval.metrics': No module named 'av2'
SKIPPED [1] tests/av2/test_ensemble.py:56: could not import 'sklearn.cluster': No module named 'sklearn'
SKIPPED [3] tests/av2/conftest.py:23: real AV2 scenario not found at /x/shared/av2 (shared/ is not beside the repo)
SKIPPED [4] tests/model/test_mamba.py:330: mamba_ssm comparison needs the mamba_ssm package and a CUDA device (mamba_ssm importable: False, CUDA available: False)
SKIPPED [1] tests/test_other.py:9: something nobody grouped
FAILED tests/test_x.py::test_y - assert 1 == 2
1 failed, 10 passed, 13 skipped in 3.21s
"""


def _summary_module():
    spec = importlib.util.spec_from_file_location("skip_summary", ROOT / ".ci" / "skip_summary.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_skips_are_grouped_by_reason_with_counts_and_files():
    text = _summary_module().summarize(LOG.splitlines())
    lines = text.splitlines()
    assert lines[0] == "== not tested in this run: 13 skipped (a module skipped at import counts once) =="
    assert any(line.split()[0] == "2" and "nuplan-devkit" in line and "2 file(s): test_map.py, test_planner.py" in line
               for line in lines)
    assert any(line.split()[0] == "2" and "av2 package" in line for line in lines)
    assert any(line.split()[0] == "1" and "scikit-learn" in line for line in lines)
    assert any(line.split()[0] == "3" and "../shared data" in line for line in lines)
    assert any(line.split()[0] == "4" and "mamba_ssm / CUDA" in line for line in lines)
    assert any("tests/test_other.py: something nobody grouped" in line for line in lines)
    assert not any("tuplan" in line or "kernels" in line for line in lines)  # empty groups are left out


@pytest.mark.parametrize("pytest_status", [0, 1])
def test_ci_run_keeps_pytests_output_and_exit_status_and_ends_with_the_summary(tmp_path, pytest_status):
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir()
    (tmp_path / "pytest_log.txt").write_text(LOG)
    # `pip` succeeds without installing; `python -m pytest` prints the log above and exits with `pytest_status`;
    # any other `python` call (the summary) is the real interpreter.
    (fake_bin / "pip").write_text("#!/bin/sh\necho pip \"$@\"\n")
    (fake_bin / "python").write_text(
        f"#!/bin/sh\nif [ \"$1\" = -m ] && [ \"$2\" = pytest ]; then cat {tmp_path / 'pytest_log.txt'}; exit {pytest_status}; fi\n"
        f"exec {sys.executable} \"$@\"\n")
    for tool in fake_bin.iterdir():
        tool.chmod(0o755)
    env = {**os.environ, "PATH": f"{fake_bin}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(["bash", str(ROOT / ".ci" / "run")], capture_output=True, text=True, env=env)
    assert done.returncode == pytest_status, done.stderr
    out = done.stdout.splitlines()
    assert out[0] == 'pip install torch==2.13.0 -e .[test]'
    assert "1 failed, 10 passed, 13 skipped in 3.21s" in out
    assert out.index("1 failed, 10 passed, 13 skipped in 3.21s") < out.index("== not tested in this run: 13 skipped (a module skipped at import counts once) ==")


def test_hypothesis_is_derandomized_on_ci_and_the_profile_in_force_matches_the_environment():
    from hypothesis import settings

    from tests.conftest import hypothesis_profile

    assert hypothesis_profile({"CI": "true"}) == "ci" and hypothesis_profile({}) == "dev"
    assert hypothesis_profile({"CI": "true", "HYPOTHESIS_PROFILE": "dev"}) == "dev"
    assert settings.get_profile("ci").derandomize and not settings.get_profile("dev").derandomize
    assert settings.default.derandomize == (hypothesis_profile() == "ci")
