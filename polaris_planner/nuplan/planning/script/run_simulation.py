"""The Hydra entry point behind `nuplan_run_simulation`: the devkit's `run_simulation` with failed
simulations scored.

It composes the devkit's own `config/simulation/default_simulation.yaml` (every devkit group and
override works, with Hydra's 1.1 behaviour, as the devkit's script) and runs the devkit's
`run_simulation`, after one change to the composed main callbacks: wherever `MetricFileCallback`
integrates the metric files, `FailedSimulationCallback` runs just before it, so a failed simulation
is aggregated as a scenario scored 0 and nuBoard's overview lines up (see that callback).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import hydra
import nuplan.planning.script.run_simulation as devkit_run_simulation
from nuplan.common.utils.s3_utils import is_s3_path
from nuplan.planning.script.builders.utils.utils_type import is_target_type
from nuplan.planning.simulation.main_callback.metric_file_callback import MetricFileCallback
from omegaconf import DictConfig, OmegaConf

from polaris_planner.nuplan.planning.simulation.main_callback.failed_simulation_callback import (
    FailedSimulationCallback,
)

CONFIG_PATH = str(Path(devkit_run_simulation.__file__).resolve().parent / "config" / "simulation")
CONFIG_NAME = "default_simulation"
FAILED_SIMULATION_CALLBACK = "failed_simulation_callback"


def failed_simulation_callback_config() -> Dict[str, Any]:
    """The callback's node, read from the run's own folders when it is built."""
    return {
        "_target_": f"{FailedSimulationCallback.__module__}.{FailedSimulationCallback.__name__}",
        "_convert_": "all",
        "metric_save_path": "${output_dir}/${metric_dir}",
        "runner_report_path": "${output_dir}/${runner_report_file}",
    }


def score_failed_simulations(cfg: DictConfig) -> bool:
    """Put FailedSimulationCallback right before MetricFileCallback in `cfg.main_callback`, in place.

    Returns whether it was added: not when no MetricFileCallback runs (nothing integrates metric
    files) or when the callback is already configured.
    """
    callbacks = cfg.main_callback
    if FAILED_SIMULATION_CALLBACK in callbacks:
        return False
    ordered: Dict[str, Any] = {}
    for name, node in callbacks.items():
        if is_target_type(node, MetricFileCallback):
            ordered[FAILED_SIMULATION_CALLBACK] = failed_simulation_callback_config()
        ordered[name] = node
    if FAILED_SIMULATION_CALLBACK not in ordered:
        return False
    struct = OmegaConf.is_struct(cfg)
    OmegaConf.set_struct(cfg, False)
    cfg.main_callback = ordered
    OmegaConf.set_struct(cfg, struct)
    return True


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base="1.1")
def main(cfg: DictConfig) -> None:
    """The devkit's simulation main with failed simulations scored."""
    assert cfg.simulation_log_main_path is None, "simulation_log_main_path must not be set when running simulation."
    score_failed_simulations(cfg)
    devkit_run_simulation.run_simulation(cfg=cfg)
    if is_s3_path(Path(cfg.output_dir)):
        devkit_run_simulation.clean_up_s3_artifacts()


if __name__ == "__main__":
    main()
