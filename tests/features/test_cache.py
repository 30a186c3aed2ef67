"""Feature cache: round trip, resume, damaged entries, and config/version checks."""

import json
import logging
import pickle

import numpy as np
import pytest
from torch.utils.data import DataLoader

from polaris_planner.contract import CONTRACT_VERSION, FIELDS
from polaris_planner.features import AugmentationConfig, FeatureConfig, build_sample, snapshot_from_scenario
from polaris_planner.features.cache import (
    INDEX_FILE,
    CachedSampleDataset,
    CacheError,
    SamplingConfig,
    build_cache,
    read_index,
)
from polaris_planner.scene.storage import save_scenario
from polaris_planner.worlds import generate_scenario
from tests.features.scenes import intersection_scenario, load_pickled_scenario

CONFIG = FeatureConfig(max_agents=6, max_map_elements=20)
SAMPLING = SamplingConfig(stride=10)  # 121-step scenarios: steps 20, 30, 40


@pytest.fixture(scope="module")
def scenario_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scenarios")
    paths = []
    for seed in (1, 2):
        path = folder / f"scene{seed}.pkl"
        path.write_bytes(pickle.dumps(intersection_scenario(num_vehicles=15, num_pedestrians=3, seed=seed)))
        paths.append(path)
    broken = folder / "broken.pkl"
    broken.write_bytes(b"not a scenario")
    return paths, broken


@pytest.fixture()
def cache(tmp_path, scenario_files):
    paths, broken = scenario_files
    summary = build_cache(paths + [broken], tmp_path / "cache", CONFIG, SAMPLING, loader=load_pickled_scenario,
                          progress=False)
    return tmp_path / "cache", summary


def _equal(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_round_trip_equals_direct_extraction(cache, scenario_files):
    folder, summary = cache
    assert summary.num_scenarios == 2 and summary.num_samples == 6
    assert [f["path"] for f in summary.failures] == [str(scenario_files[1])]
    dataset = CachedSampleDataset(folder, expected_config=CONFIG)
    assert len(dataset) == 6
    index = read_index(folder)
    assert index["contract_version"] == CONTRACT_VERSION and index["feature_config"] == CONFIG.to_dict()
    for item, entry in enumerate(dataset.entries):
        scenario = load_pickled_scenario(entry["scenario"])
        assert entry["token"] == scenario.metadata.token
        expected = build_sample(snapshot_from_scenario(scenario, entry["step"]), CONFIG)
        _equal(dataset[item], expected)
    assert sorted(e["step"] for e in dataset.entries) == [20, 20, 30, 30, 40, 40]
    batch = next(iter(DataLoader(dataset, batch_size=4, collate_fn=CachedSampleDataset.collate_fn)))
    assert batch.batch_size == 4 and batch.agent_history_xy.shape[2] == 21


def test_resume_reuses_finished_scenarios(cache, scenario_files):
    folder, _ = cache
    files = [folder / e["file"] for e in read_index(folder)["entries"]]
    stamps = [f.stat().st_mtime_ns for f in files]
    again = build_cache(scenario_files[0], folder, CONFIG, SAMPLING, loader=load_pickled_scenario, progress=False)
    assert again.num_reused_scenarios == 2 and again.num_samples == 6 and not again.failures
    assert [f.stat().st_mtime_ns for f in files] == stamps


def test_damaged_entry_is_logged_and_skipped(cache, caplog):
    folder, _ = cache
    dataset = CachedSampleDataset(folder)
    damaged = folder / dataset.entries[1]["file"]
    damaged.write_bytes(damaged.read_bytes()[:100])  # truncated
    with caplog.at_level(logging.ERROR):
        sample = dataset[1]
    assert str(damaged) in caplog.text
    _equal(sample, dataset.read(2))
    assert len([dataset[i] for i in range(len(dataset))]) == 6
    (folder / dataset.entries[2]["file"]).write_bytes(b"garbage")
    _equal(dataset[1], dataset.read(3))
    assert len(dataset.bad_files) == 2


def test_config_and_version_mismatches_are_errors(cache, scenario_files):
    folder, _ = cache
    with pytest.raises(CacheError, match="max_agents"):
        CachedSampleDataset(folder, expected_config=FeatureConfig())
    with pytest.raises(CacheError, match="max_agents"):
        build_cache(scenario_files[0], folder, FeatureConfig(), SAMPLING, loader=load_pickled_scenario,
                    progress=False)
    index = json.loads((folder / INDEX_FILE).read_text())
    index["contract_version"] = CONTRACT_VERSION + 1
    (folder / INDEX_FILE).write_text(json.dumps(index))
    with pytest.raises(CacheError, match="contract"):
        CachedSampleDataset(folder)
    (folder / INDEX_FILE).unlink()
    with pytest.raises(CacheError, match="incomplete"):
        CachedSampleDataset(folder)


def test_dataset_augments_per_read(cache):
    folder, _ = cache
    dataset = CachedSampleDataset(folder, augmentation=AugmentationConfig(history_dropout_probability=1.0))
    sample = dataset[0]
    np.testing.assert_array_equal(sample.agent_history_valid[0], np.arange(21) == 20)
    assert dataset.read(0).agent_history_valid[0].all()


def test_worker_processes_give_the_same_cache(tmp_path, cache, scenario_files):
    folder, _ = cache
    summary = build_cache(scenario_files[0], tmp_path / "parallel", CONFIG, SAMPLING, workers=2,
                          loader=load_pickled_scenario, progress=False, compress=False)
    assert summary.num_samples == 6
    serial, parallel = CachedSampleDataset(folder), CachedSampleDataset(tmp_path / "parallel")
    for item in range(6):
        assert serial.entries[item]["step"] == parallel.entries[item]["step"]
        _equal(serial[item], parallel[item])


def test_sampling_steps():
    config = FeatureConfig()
    assert SamplingConfig(stride=10).steps(121, config) == [20, 30, 40]
    assert SamplingConfig(samples_per_scenario=3).steps(271, config) == [20, 105, 190]
    assert SamplingConfig().steps(90, config) == []
    with pytest.raises(ValueError, match="stride"):
        SamplingConfig(stride=0)
    assert SamplingConfig(stride=10).light_candidate_steps(121, config) == []
    assert SamplingConfig(stride=10, light_stride=4).light_candidate_steps(121, config) == [24, 28, 32, 36]
    with pytest.raises(ValueError, match="light_stride"):
        SamplingConfig(light_stride=0)


def test_light_stride_adds_exactly_the_steps_that_stand_at_a_light(tmp_path):
    """A start from a red light: the extra samples are the standing steps before it, and only those."""
    scenario = generate_scenario("starting_straight_traffic_light_intersection_traversal", 0)
    path = save_scenario(scenario, tmp_path / "start.polaris.npz")
    config, sampling = FeatureConfig(), SamplingConfig(stride=40, light_stride=5)
    summary = build_cache([path], tmp_path / "cache", config, sampling, progress=False)
    dataset = CachedSampleDataset(tmp_path / "cache", expected_config=config)
    cached = {entry["step"]: item for item, entry in enumerate(dataset.entries)}
    regular = sampling.steps(scenario.num_steps, config)
    assert set(regular) <= set(cached) and summary.num_samples == len(cached)
    standing = [step for step in sampling.light_candidate_steps(scenario.num_steps, config)
                if sampling.stands_at_light(build_sample(snapshot_from_scenario(scenario, step), config))]
    assert standing, "the ego of a start from a red light stands at it for a while"
    assert sorted(set(cached) - set(regular)) == standing
    _equal(dataset[cached[standing[0]]], build_sample(snapshot_from_scenario(scenario, standing[0]), config))


def test_default_loader_reads_scenario_files(tmp_path):
    scenario = intersection_scenario(num_vehicles=8, num_pedestrians=2, seed=9)
    path = save_scenario(scenario, tmp_path / "scene.polaris.npz", require_simulation_length=False)
    summary = build_cache([path], tmp_path / "cache", CONFIG, SamplingConfig(samples_per_scenario=2), progress=False)
    assert summary.num_samples == 2 and not summary.failures
    dataset = CachedSampleDataset(tmp_path / "cache", expected_config=CONFIG)
    _equal(dataset[1], build_sample(snapshot_from_scenario(scenario, 40), CONFIG))
