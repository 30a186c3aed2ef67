"""The devkit's `DataModule`, made to work with current Lightning and to survive a damaged cache.

Two changes, nothing else: Lightning passes `dataloader_idx` to `transfer_batch_to_device`, which the
devkit's method does not accept; and a sample that cannot be read (a truncated or corrupt cache file,
a scenario whose features fail) is logged once with its scenario and replaced by the next readable
one, instead of ending the run hours in. Splitting, sampling weights, fractions and collation are the
devkit's.
"""

from __future__ import annotations

import logging
from typing import Any, Optional, Set

import torch
from torch.utils.data import Dataset

from nuplan.planning.training.data_loader.datamodule import DataModule

logger = logging.getLogger(__name__)


class UnreadableDatasetError(RuntimeError):
    """Not a single sample of a dataset could be read."""


class TolerantDataset(Dataset):
    """Wraps a devkit `ScenarioDataset`; unreadable samples are skipped (logged once each)."""

    def __init__(self, dataset: Dataset, name: str) -> None:
        self.dataset = dataset
        self.name = name
        self.unreadable: Set[int] = set()

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getattr__(self, name: str) -> Any:  # the devkit's weighted sampler reads `_scenarios`
        if name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __getitem__(self, index: int) -> Any:
        size = len(self)
        for offset in range(size):
            candidate = (index + offset) % size
            if candidate in self.unreadable:
                continue
            try:
                return self.dataset[candidate]
            except Exception as error:  # any failure of one sample: report it, use the next one
                self.unreadable.add(candidate)
                logger.warning("%s sample %d (%s) is unreadable and skipped (%d so far in this process): %s",
                               self.name, candidate, _describe(self.dataset, candidate), len(self.unreadable), error)
        raise UnreadableDatasetError(f"none of the {size} {self.name} samples could be read; see the warnings above")


def _describe(dataset: Dataset, index: int) -> str:
    scenarios = getattr(dataset, "_scenarios", None)
    if scenarios is None:
        return "unknown scenario"
    scenario = scenarios[index]
    return f"log {scenario.log_name}, type {scenario.scenario_type}, token {scenario.token}"


class PolarisDataModule(DataModule):
    """`DataModule` with the two changes described in the module docstring."""

    def setup(self, stage: Optional[str] = None) -> None:
        super().setup(stage)
        for attribute, name in (("_train_set", "train"), ("_val_set", "validation"), ("_test_set", "test")):
            dataset = getattr(self, attribute)
            if dataset is not None and not isinstance(dataset, TolerantDataset):
                setattr(self, attribute, TolerantDataset(dataset, name))

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int = 0) -> Any:
        return super().transfer_batch_to_device(batch, device)
