"""Console scripts `nuplan_run_simulation`, `nuplan_run_training`, `nuplan_run_nuboard`.

Each runs the project's Hydra entry point over the devkit's own config (`polaris_planner.nuplan.
planning.script`): `run_simulation` is the devkit's simulation with failed simulations scored 0,
`run_training` the devkit's default_training config with a trainer that works on current Lightning,
`run_nuboard` the devkit's nuBoard served on 127.0.0.1 unless told otherwise. Each after two
preparations:
- the Hydra search path: ours (`pkg://polaris_planner.config`, or the checkout's config/ folder when
  the package is not installed) first, then any entries the user gave
  with `hydra.searchpath=[...]`, then the devkit's two entries (a command-line `hydra.searchpath`
  REPLACES the devkit's list, so they are re-added) and tuplan_garage's when it is installed (its
  planner and scenario-filter groups, e.g. `planner=pdm_closed_planner`);
- closed-loop runs on our scenario builder (`+simulation=closed_loop_*` with
  `scenario_builder=polaris_synthetic`, no `ego_controller=` given) get
  `ego_controller=polaris_two_stage_controller`: the devkit's two-stage controller built with each
  scenario's own ego vehicle, so a log's vehicle holds for the whole simulation;
- environment defaults, only where unset: `NUPLAN_SIMULATION_ALLOW_ANY_BUILDER=1` (the devkit refuses
  non-nuPlan scenario builders otherwise), `NUPLAN_EXP_ROOT`, `NUPLAN_DATA_ROOT`, `NUPLAN_MAPS_ROOT`
  (the devkit's defaults; data and maps only need to exist as names for config interpolation).
Without the devkit they print how to install it and exit with status 2.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from polaris_planner.nuplan.devkit import DEVKIT_MISSING_MESSAGE, devkit_available, tuplan_garage_available

logger = logging.getLogger(__name__)

OUR_SEARCH_PATH = "pkg://polaris_planner.config"
# In a source checkout that is not installed, the configs are the top-level config/ folder.
CHECKOUT_CONFIG = Path(__file__).resolve().parents[3] / "config"
DEVKIT_SEARCH_PATH: Tuple[str, ...] = (
    "pkg://nuplan.planning.script.config.common",
    "pkg://nuplan.planning.script.experiments",
)
SEARCH_PATH_OVERRIDE = "hydra.searchpath="
# The devkit's experiments that drive the ego with its two_stage_controller.
CLOSED_LOOP_EXPERIMENTS: Tuple[str, ...] = (
    "closed_loop_nonreactive_agents",
    "closed_loop_reactive_agents",
    "remote_closed_loop_nonreactive_agents",
    "remote_closed_loop_reactive_agents",
)
OUR_SCENARIO_BUILDER = "polaris_synthetic"
SCENARIO_VEHICLE_CONTROLLER = "polaris_two_stage_controller"


@dataclass(frozen=True)
class EntryPoint:
    """One devkit script: its module and the tuplan_garage config folders it can use."""

    module: str
    tuplan_search_path: Tuple[str, ...]
    default_overrides: Tuple[str, ...] = ()  # `[+]group=value`, added when the user sets no `group`
    scenario_vehicle_controller: bool = False  # closed loop on our builder: the scenario-vehicle controller


# The devkit's run_simulation with failed simulations scored 0 (FailedSimulationCallback).
SIMULATION = EntryPoint(
    "polaris_planner.nuplan.planning.script.run_simulation",
    ("pkg://tuplan_garage.planning.script.config.common", "pkg://tuplan_garage.planning.script.config.simulation"),
    scenario_vehicle_controller=True,
)
# The devkit's run_training composes and caches fine but its build_trainer fails with any installable
# Lightning; the project's entry point composes the same default_training config and trains with ours.
TRAINING = EntryPoint(
    "polaris_planner.nuplan.planning.script.run_training",
    ("pkg://tuplan_garage.planning.script.config.common", "pkg://tuplan_garage.planning.script.config.training"),
)
# nuBoard only needs a scenario builder for its map factory; ours also resolves nuPlan-free logs.
# nuboard_server adds `host` (127.0.0.1) and `allowed_websocket_origins`, so plain overrides set them.
NUBOARD = EntryPoint(
    "polaris_planner.nuplan.planning.script.run_nuboard",
    ("pkg://tuplan_garage.planning.script.config.common",),
    default_overrides=("scenario_builder=polaris_synthetic", "+nuboard_server=default"),
)


def environment_defaults() -> Dict[str, str]:
    """The variables set when absent (the devkit's own default folders)."""
    home = os.path.expanduser("~")
    data_root = os.path.join(home, "nuplan", "dataset")
    return {
        "NUPLAN_SIMULATION_ALLOW_ANY_BUILDER": "1",
        "NUPLAN_EXP_ROOT": os.path.join(home, "nuplan", "exp"),
        "NUPLAN_DATA_ROOT": data_root,
        "NUPLAN_MAPS_ROOT": os.path.join(data_root, "maps"),
    }


def apply_environment_defaults(environ: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """Set each default that is not set yet; returns what was set."""
    environ = os.environ if environ is None else environ
    applied = {key: value for key, value in environment_defaults().items() if key not in environ}
    environ.update(applied)
    return applied


def our_search_path() -> str:
    """`pkg://polaris_planner.config` when installed, else the checkout's config/ folder."""
    if importlib.util.find_spec("polaris_planner.config") is not None:
        return OUR_SEARCH_PATH
    if (CHECKOUT_CONFIG / "__init__.py").is_file():
        return f"file://{CHECKOUT_CONFIG}"
    raise FileNotFoundError("polaris_planner.config is not installed and no config/ folder is next to the package")


def _parse_search_path(value: str) -> List[str]:
    """Entries of a `hydra.searchpath=[a, b]` value (quotes and brackets optional)."""
    value = value.strip().strip("'\"").strip()
    if value.startswith("[") and value.endswith("]"):
        value = value[1:-1]
    return [entry.strip().strip("'\"") for entry in value.split(",") if entry.strip()]


def _group_values(args: Sequence[str], group: str) -> List[str]:
    """Values the arguments give a config group (`group=x`, `+group=x`, `++group=x`)."""
    prefix = f"{group}="
    return [arg.lstrip("+~")[len(prefix) :] for arg in args if arg.lstrip("+~").startswith(prefix)]


def wants_scenario_vehicle_controller(args: Sequence[str]) -> bool:
    """A closed-loop experiment on our scenario builder with no ego controller chosen by the user."""
    return (
        any(value in CLOSED_LOOP_EXPERIMENTS for value in _group_values(args, "simulation"))
        and OUR_SCENARIO_BUILDER in _group_values(args, "scenario_builder")
        and not _group_values(args, "ego_controller")
    )


def build_overrides(args: Sequence[str], entry: EntryPoint, with_tuplan: bool) -> List[str]:
    """The user's overrides with our search path (and default groups) put in."""
    user_entries: List[str] = []
    rest: List[str] = []
    for arg in args:
        if arg.startswith(SEARCH_PATH_OVERRIDE):
            user_entries += _parse_search_path(arg[len(SEARCH_PATH_OVERRIDE) :])
        else:
            rest.append(arg)
    entries = [our_search_path(), *user_entries, *DEVKIT_SEARCH_PATH]
    if with_tuplan:
        entries += entry.tuplan_search_path
    unique = list(dict.fromkeys(entries))
    for default in entry.default_overrides:
        if not _group_values(rest, default.lstrip("+").split("=", 1)[0]):
            rest.append(default)
    if entry.scenario_vehicle_controller and wants_scenario_vehicle_controller(rest):
        rest.append(f"ego_controller={SCENARIO_VEHICLE_CONTROLLER}")
    return [*rest, f"{SEARCH_PATH_OVERRIDE}[{','.join(unique)}]"]


def script_path(program: str) -> str:
    """The running script's own path when it is one, else `program`.

    Lightning's DDP starts the other processes by re-running `sys.argv[0]` (made absolute against the
    original working directory), so it must stay the console script's real path, not a bare name.
    """
    current = sys.argv[0] if sys.argv else ""
    return current if current and os.path.isfile(current) else program


def launch(entry: EntryPoint, args: Sequence[str], program: str) -> int:
    """Run the devkit's entry point with our overrides; 2 when the devkit is missing."""
    if not devkit_available():
        print(f"{program}: {DEVKIT_MISSING_MESSAGE}", file=sys.stderr)
        return 2
    applied = apply_environment_defaults()
    overrides = build_overrides(args, entry, tuplan_garage_available())
    main: Callable[[], None] = importlib.import_module(entry.module).main
    for key, value in applied.items():
        logger.info("%s: %s=%s (default)", program, key, value)
    sys.argv = [script_path(program), *overrides]
    main()
    return 0


def run_simulation() -> int:
    """`nuplan_run_simulation +simulation=closed_loop_nonreactive_agents planner=... scenario_builder=...`"""
    return launch(SIMULATION, sys.argv[1:], "nuplan_run_simulation")


def run_training() -> int:
    """`nuplan_run_training +training=... scenario_builder=...`"""
    return launch(TRAINING, sys.argv[1:], "nuplan_run_training")


def run_nuboard() -> int:
    """`nuplan_run_nuboard simulation_path=[...] [host=... allowed_websocket_origins=[...]]` (on 127.0.0.1,
    scenario_builder polaris_synthetic, unless given)."""
    return launch(NUBOARD, sys.argv[1:], "nuplan_run_nuboard")
