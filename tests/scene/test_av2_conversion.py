"""Converts the real Argoverse 2 scenario in ../shared/data through the writer API (scripts/convert_av2_scenario.py)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from polaris_planner.scene import ScenarioFormatError, load_scenario, save_scenario, scenario_differences
from polaris_planner.scene.polylines import resample

REPO_ROOT = Path(__file__).resolve().parents[2]
AV2_ROOT = REPO_ROOT.parent / "shared" / "data" / "av2_forecasting"
SCENARIO_DIRS = sorted(path for path in AV2_ROOT.glob("*") if path.is_dir()) if AV2_ROOT.is_dir() else []

pytestmark = pytest.mark.skipif(not SCENARIO_DIRS, reason=f"no Argoverse 2 scenario folder under {AV2_ROOT} (the shared data is absent)")


def _converter():
    spec = importlib.util.spec_from_file_location("convert_av2_scenario", REPO_ROOT / "scripts" / "convert_av2_scenario.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def converter():
    return _converter()


@pytest.fixture(scope="module")
def scenario_dir() -> Path:
    return SCENARIO_DIRS[0]


@pytest.fixture(scope="module")
def scenario(converter, scenario_dir):
    return converter.convert_av2_scenario(scenario_dir)


def test_converted_log_saves_loads_and_validates_as_a_simulatable_log(scenario, tmp_path):
    """4.9 s of history and 6 s after the start: enough for the bridge to simulate (not for 8 s open loop)."""
    path = save_scenario(scenario, tmp_path / f"{scenario.metadata.token}.polaris.npz")
    assert scenario_differences(scenario, load_scenario(path)) == []
    truncated = tmp_path / "truncated.polaris.npz"
    with pytest.raises(ScenarioFormatError, match="log too short"):
        save_scenario(dataclasses.replace(scenario, start_index=scenario.num_steps - 1), truncated)
    assert not truncated.exists()


def test_converted_log_keeps_the_recorded_content(converter, scenario, scenario_dir):
    """Checked against the file's raw columns (pyarrow), not through the reader the converter uses."""
    table = pq.read_table(scenario_dir / f"scenario_{scenario_dir.name}.parquet").to_pydict()
    archive = json.loads((scenario_dir / f"log_map_archive_{scenario_dir.name}.json").read_text())
    track_ids = np.array(table["track_id"])
    steps = int(table["num_timestamps"][0])
    assert scenario.num_steps == steps and scenario.start_index == converter.AV2_CURRENT_STEP
    assert int(scenario.timestamps_us[0]) == round(float(table["start_timestamp"][0]) / 1000.0)
    assert scenario.tracks.count == len(set(table["track_id"])) - 1  # the AV became the ego
    assert scenario.tracks.valid.sum() == len(track_ids) - steps
    ego = track_ids == converter.EGO_TRACK_ID
    order = np.argsort(np.array(table["timestep"])[ego])
    ego_xy = np.column_stack([np.array(table["position_x"])[ego], np.array(table["position_y"])[ego]])[order]
    np.testing.assert_array_equal(scenario.ego.pose[:, :2], ego_xy)
    speed = np.hypot(np.array(table["velocity_x"])[ego], np.array(table["velocity_y"])[ego])[order]
    np.testing.assert_allclose(np.hypot(*scenario.ego.velocity.T), speed, rtol=1e-12)
    drivable = [s for s in archive["lane_segments"].values() if s["lane_type"] in converter.DRIVABLE_LANE_TYPES]
    assert len(scenario.map.lanes) == len(drivable)
    assert len(scenario.map.crosswalks) == len(archive["pedestrian_crossings"])
    assert len(scenario.map.drivable_areas) == len(archive["drivable_areas"])
    assert scenario.map.roadblocks and scenario.route_roadblock_ids
    assert {lane.is_connector for lane in scenario.map.lanes} == {True, False}  # AV2 intersections -> connectors


def test_centerlines_derived_from_boundaries_match_the_recorded_ones(converter, scenario, scenario_dir):
    derived = converter.convert_av2_scenario(scenario_dir, recompute_centerlines=True)
    for recorded, computed in zip(scenario.map.lanes, derived.map.lanes):
        gap = np.linalg.norm(resample(recorded.centerline, 50) - resample(computed.centerline, 50), axis=1)
        assert gap.max() < 0.3, recorded.id
