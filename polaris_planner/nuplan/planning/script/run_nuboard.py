"""The Hydra entry point behind `nuplan_run_nuboard`: the devkit's nuBoard served on loopback by default.

It composes the devkit's own `config/nuboard/default_nuboard.yaml` and builds nuBoard with the
devkit's `initialize_nuboard`, then serves it with `nuboard.server` instead of `NuBoard.run`, which
listens on every interface and accepts any websocket origin. `host` (127.0.0.1) and
`allowed_websocket_origins` (null: localhost and 127.0.0.1 on `port_number`) come from the config
group `nuboard_server`, which `nuplan_run_nuboard` selects (`+nuboard_server=default`).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import nuplan.planning.script.run_nuboard as devkit_run_nuboard
from omegaconf import DictConfig

from polaris_planner.nuplan.planning.nuboard.server import NuBoardServerSettings, serve

CONFIG_PATH = str(Path(devkit_run_nuboard.__file__).resolve().parent / "config" / "nuboard")
CONFIG_NAME = "default_nuboard"


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base="1.1")
def main(cfg: DictConfig) -> None:
    """Build the devkit's nuBoard and serve it where the settings say."""
    nuboard = devkit_run_nuboard.initialize_nuboard(cfg)
    serve(nuboard, NuBoardServerSettings.from_config(cfg), Path(cfg.profiler_path) if cfg.profiler_path else None)


if __name__ == "__main__":
    main()
