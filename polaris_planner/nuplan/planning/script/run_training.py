"""The Hydra entry point behind `nuplan_run_training` for Polaris: the devkit's `run_training` with our engine.

It composes the devkit's own `config/training/default_training.yaml` (so every devkit group and
override works) and runs:
- `py_func=cache`: feature caching through the devkit, with the speed reported (`training.caching`);
- `py_func=train`: our training engine (`training.trainer`), then the export of `polaris.pt`.
The devkit's `update_config_for_training` is not used: it rewrites Lightning arguments that current
Lightning no longer has. Run it as `python -m polaris_planner.nuplan.planning.script.run_training
+training=train_polaris hydra.searchpath=[...]`, or through `nuplan_run_training`, which adds the
search path.

With `strategy=ddp`, Lightning starts the other processes by running this command again; they take the
first process's experiment folder from `POLARIS_EXPERIMENT_UID` so that all of them write to one run.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from shutil import rmtree
from typing import Optional

import hydra
import pytorch_lightning as pl
from omegaconf import DictConfig, OmegaConf

import nuplan.planning.script.run_training as devkit_run_training
from nuplan.planning.script.builders.folder_builder import build_training_experiment_folder
from nuplan.planning.script.builders.logging_builder import build_logger
from nuplan.planning.script.builders.worker_pool_builder import build_worker

from polaris_planner.nuplan.planning.training.caching import CacheSummary, run_caching
from polaris_planner.nuplan.planning.training.trainer import build_training_engine, fit

logger = logging.getLogger(__name__)

CONFIG_PATH = str(Path(devkit_run_training.__file__).resolve().parent / "config" / "training")
CONFIG_NAME = "default_training"
EXPERIMENT_UID_VARIABLE = "POLARIS_EXPERIMENT_UID"
PY_FUNCS = ("train", "cache")


def prepare_config(cfg: DictConfig) -> None:
    """Create (or clean) the cache folder, pin the experiment folder for DDP children, resolve."""
    OmegaConf.set_struct(cfg, False)
    if cfg.cache.cache_path is not None and not str(cfg.cache.cache_path).startswith("s3://"):
        if cfg.cache.cleanup_cache and Path(cfg.cache.cache_path).exists():
            rmtree(cfg.cache.cache_path)
        Path(cfg.cache.cache_path).mkdir(parents=True, exist_ok=True)
    if int(os.environ.get("LOCAL_RANK", 0)) > 0 and EXPERIMENT_UID_VARIABLE in os.environ:  # a DDP child
        cfg.experiment_uid = os.environ[EXPERIMENT_UID_VARIABLE]
    OmegaConf.resolve(cfg)
    os.environ[EXPERIMENT_UID_VARIABLE] = str(cfg.experiment_uid)
    OmegaConf.set_struct(cfg, True)


def run(cfg: DictConfig) -> Optional[Path | CacheSummary]:
    """Run `cfg.py_func`; returns the exported checkpoint (train) or the cache summary (cache)."""
    if cfg.py_func not in PY_FUNCS:
        raise ValueError(f"py_func={cfg.py_func} is not supported for Polaris; use one of {', '.join(PY_FUNCS)}")
    pl.seed_everything(cfg.seed, workers=True)
    prepare_config(cfg)
    build_logger(cfg)
    build_training_experiment_folder(cfg=cfg)
    worker = build_worker(cfg)
    if cfg.py_func == "cache":
        return run_caching(cfg, worker)
    engine = build_training_engine(cfg, worker)
    logger.info("Starting Polaris training...")
    return fit(engine, export_half=bool(cfg.polaris_training.export_half))


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
