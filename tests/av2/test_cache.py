"""AV2 cache: resume, failures recorded per scenario, damaged files named, datasets over it."""

from __future__ import annotations

from pathlib import Path

import pytest

from polaris_planner.av2.cache import Av2CacheError, preprocess, read_cache_index
from polaris_planner.av2.dataset import Av2Dataset, collate_with_meta
from polaris_planner.av2.features import Av2FeatureConfig

from tests.synthetic import write_av2_scenario


@pytest.fixture
def raw(tmp_path: Path) -> Path:
    for name in ("a", "b"):
        write_av2_scenario(tmp_path / "raw", scenario_id=name)
    broken = write_av2_scenario(tmp_path / "raw", scenario_id="broken")
    (broken / "log_map_archive_broken.json").write_text("{")
    return tmp_path / "raw"


def test_failures_resume_and_index(raw: Path, tmp_path: Path):
    cache = tmp_path / "cache"
    summary = preprocess(raw, cache, centers="scored", progress=False)
    assert summary.scenarios == 2 and summary.samples == 6  # focal + S + OFFS for a and b
    assert len(summary.failures) == 1 and "not valid JSON" in summary.failures[0]["error"]
    (cache / "samples" / "b.npz").unlink()  # an interrupted run: b's focal sample is missing
    again = preprocess(raw, cache, centers="scored", progress=False)
    assert again.skipped == 1 and again.scenarios == 1  # a reused, b redone (broken fails again)
    index = read_cache_index(cache)
    assert [e["file"] for e in index["samples"] if e["scenario_id"] == "b"] == ["b.npz", "b__OFFS.npz", "b__S.npz"]


def test_datasets(raw: Path, tmp_path: Path):
    cache = tmp_path / "cache"
    preprocess(raw, cache, centers="scored", progress=False)
    assert len(Av2Dataset(cache)) == 2 and len(Av2Dataset(cache, centers="scored")) == 6
    items = Av2Dataset(cache, centers="scored", with_meta=True)
    batch, metas = collate_with_meta([items[i] for i in range(3)])
    assert batch.batch_size == 3 and {m.center_track_id for m in metas} == {"F", "S", "OFFS"}
    with pytest.raises(Av2CacheError, match="preprocessed with"):
        Av2Dataset(cache, expected_config=Av2FeatureConfig.published())
    focal_only = tmp_path / "focal"
    preprocess(raw, focal_only, progress=False)
    with pytest.raises(Av2CacheError, match="--centers scored"):
        Av2Dataset(focal_only, centers="scored")
    (focal_only / "samples" / "a.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(Av2CacheError, match="a.npz: unreadable cache sample"):
        Av2Dataset(focal_only)[0]
    with pytest.raises(Av2CacheError, match="run `polaris-planner av2 preprocess` first"):
        Av2Dataset(tmp_path)

