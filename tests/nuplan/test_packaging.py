"""The configs ship as package data: `pkg://polaris_planner.config` composes from a built wheel and from an
editable install, each in a scratch virtual environment (no devkit needed; no dependency is installed).

The scratch environment borrows the dependencies (hydra) from the site-packages folders of the
interpreter running the tests, wherever they live: the base interpreter's, a virtual environment's, or
both (a venv with system site packages). Only the folders are added, not their `.pth` files, so an
editable install of the checkout in the test's own environment cannot shadow the scratch install."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SOURCES = ("pyproject.toml", "setup.py", "README.md", "config", "polaris_planner")

# Runs inside the scratch environment, from a folder where the checkout is not importable.
COMPOSE = """
import polaris_planner.config
from hydra import compose, initialize_config_module
with initialize_config_module(config_module="polaris_planner.config", version_base=None):
    cfg = compose(config_name="scenario_filter/test14_hard")
tokens = cfg.scenario_filter.scenario_tokens
assert len(tokens) == 272 and all(isinstance(t, str) for t in tokens), len(tokens)
print("composed", len(tokens), polaris_planner.config.__file__)
"""


def _copy_sources(destination: Path) -> Path:
    """A clean copy of what a build needs, so the checkout gets no build/ or egg-info folders."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    destination.mkdir(parents=True)
    for name in SOURCES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, destination / name, ignore=ignore)
        elif source.is_file():
            shutil.copy2(source, destination / name)
        elif name == "README.md":  # pyproject names it; a checkout without it still builds
            (destination / name).write_text("polaris-planner\n")
    return destination


def _pip(*args: str) -> None:
    """This interpreter's pip (the scratch environment has none); no index is contacted."""
    subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args], check=True, capture_output=True)


def _dependency_folders() -> list:
    """The running interpreter's site-packages folders, in its own order."""
    return [entry for entry in sys.path if os.path.basename(entry) in ("site-packages", "dist-packages")]


def _scratch_python(path: Path) -> Path:
    """A bare virtual environment that sees this interpreter's installed packages after its own."""
    venv.EnvBuilder(system_site_packages=False, with_pip=False).create(path)
    python = path / "bin" / "python"
    own = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                         check=True, capture_output=True, text=True).stdout.strip()
    (Path(own) / "_test_dependencies.pth").write_text("\n".join(_dependency_folders()) + "\n")
    return python


@pytest.mark.parametrize("mode", ["wheel", "editable"])
def test_configs_compose_from_an_installed_package(mode, tmp_path):
    sources = _copy_sources(tmp_path / "src")
    python = _scratch_python(tmp_path / "env")
    if mode == "wheel":
        _pip("wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(tmp_path / "dist"), str(sources))
        (wheel,) = (tmp_path / "dist").glob("polaris_planner-*.whl")
        _pip("--python", str(python), "install", "--no-deps", "--no-index", str(wheel))
    else:
        _pip("--python", str(python), "install", "--no-deps", "--no-build-isolation", "--no-index", "-e", str(sources))
    run = subprocess.run([str(python), "-c", COMPOSE], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "composed 272" in run.stdout
    installed = run.stdout.split()[-1]
    assert installed.startswith(str(sources)) == (mode == "editable")
