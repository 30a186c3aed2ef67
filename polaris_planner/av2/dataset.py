"""Torch datasets and a Lightning data module over AV2 caches.

`Av2Dataset` yields contract samples, so the shared `PolarisLightningModule` trains on them with
`contract.collate` like on any other source; `with_meta=True` adds each sample's `Av2SampleMeta`
(ids and frame), which evaluation and submission need to go back to global coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import pytorch_lightning as pl
from torch.utils.data import DataLoader, Dataset

from polaris_planner.av2.cache import SAMPLES_DIR, Av2CacheError, Centers, load_sample, read_cache_header, read_cache_index
from polaris_planner.av2.features import Av2FeatureConfig, Av2SampleMeta
from polaris_planner.contract import PolarisBatch, PolarisSample, collate


class Av2Dataset(Dataset):
    """The samples of one cache folder (one split), focal samples only unless `centers="scored"`."""

    def __init__(
        self,
        cache_dir: Path | str,
        expected_config: Optional[Av2FeatureConfig] = None,
        centers: Centers = "focal",
        with_meta: bool = False,
    ) -> None:
        self.cache_dir = Path(cache_dir)
        self.config, cached_centers = read_cache_header(self.cache_dir)
        if expected_config is not None and expected_config != self.config:
            raise Av2CacheError(
                f"{self.cache_dir} was preprocessed with {self.config}, expected {expected_config}"
            )
        if centers == "scored" and cached_centers != "scored":
            raise Av2CacheError(f"{self.cache_dir} holds focal samples only; preprocess with --centers scored")
        entries = read_cache_index(self.cache_dir)["samples"]
        self.files: List[Path] = [
            self.cache_dir / SAMPLES_DIR / e["file"] for e in entries if centers == "scored" or e["focal"]
        ]
        if not self.files:
            raise Av2CacheError(f"{self.cache_dir}: the cache index lists no samples")
        self.with_meta = with_meta

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> PolarisSample | Tuple[PolarisSample, Av2SampleMeta]:
        sample, meta = load_sample(self.files[index])
        return (sample, meta) if self.with_meta else sample


def collate_with_meta(items: Sequence[Tuple[PolarisSample, Av2SampleMeta]]) -> Tuple[PolarisBatch, List[Av2SampleMeta]]:
    """Batch of (sample, meta) pairs -> (contract batch, metas in the same order)."""
    return collate([sample for sample, _ in items]), [meta for _, meta in items]


@dataclass
class LoaderConfig:
    """Data loading; the batch size is per device (the authors: 6 per GPU on 8 GPUs)."""

    batch_size: int = 6
    num_workers: int = 4
    pin_memory: bool = True

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.num_workers < 0:
            raise ValueError(f"need batch_size >= 1 and num_workers >= 0, got {self.batch_size}, {self.num_workers}")


class Av2DataModule(pl.LightningDataModule):
    """Train and validation caches -> shuffled training loader and ordered validation loader."""

    def __init__(
        self, train_cache: Path | str, val_cache: Optional[Path | str], loader: LoaderConfig = LoaderConfig()
    ) -> None:
        super().__init__()
        self.train_dataset = Av2Dataset(train_cache)
        self.val_dataset = Av2Dataset(val_cache, expected_config=self.train_dataset.config) if val_cache else None
        self.loader = loader

    @property
    def feature_config(self) -> Av2FeatureConfig:
        return self.train_dataset.config

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_dataset, shuffle=True)

    def val_dataloader(self) -> DataLoader | List[DataLoader]:
        return [] if self.val_dataset is None else self._loader(self.val_dataset, shuffle=False)

    def _loader(self, dataset: Av2Dataset, shuffle: bool) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.loader.batch_size,
            shuffle=shuffle,
            num_workers=self.loader.num_workers,
            pin_memory=self.loader.pin_memory,
            collate_fn=collate,
            persistent_workers=self.loader.num_workers > 0,
            drop_last=shuffle,
        )
