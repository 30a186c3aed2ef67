"""list_scenarios: metadata of a folder of files without loading their arrays."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from polaris_planner.scene import ScenarioFormatError, list_scenarios, save_scenario
from tests.synthetic import NO_SIMULATED_STEP, STEPS, START_INDEX, T0_US, synthetic_scenario


@pytest.fixture
def folder(tmp_path):
    save_scenario(synthetic_scenario(token="bbbb"), tmp_path / "b.polaris.npz")
    (tmp_path / "nested").mkdir()
    save_scenario(synthetic_scenario(token="aaaa"), tmp_path / "nested" / "a.polaris.npz")
    save_scenario(synthetic_scenario(steps=NO_SIMULATED_STEP, token="cccc"), tmp_path / "c.polaris.npz", require_simulation_length=False)
    (tmp_path / "notes.txt").write_text("not a scenario")
    return tmp_path


def test_index_lists_metadata_sorted_by_path(folder):
    infos = list_scenarios(folder)
    assert [info.path.relative_to(folder).as_posix() for info in infos] == ["b.polaris.npz", "c.polaris.npz", "nested/a.polaris.npz"]
    first = infos[0]
    assert (first.token, first.scenario_type, first.log_name, first.map_name) == ("bbbb", "following_lane_with_lead", "synthetic_log", "synthetic_map")
    assert (first.source, first.seed, first.num_steps, first.start_index) == ("test", 7, STEPS, START_INDEX)
    assert (first.start_timestamp_us, first.num_tracks, first.num_lanes) == (T0_US, 3, 6)
    assert first.duration_s == pytest.approx(25.0)
    assert [info.simulatable for info in infos] == [True, False, True]


def test_index_can_stay_in_one_folder(folder):
    assert [info.token for info in list_scenarios(folder, recursive=False)] == ["bbbb", "cccc"]


def test_index_never_reads_arrays(folder, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the index must not read arrays")

    monkeypatch.setattr(np.lib.format, "read_array", refuse)
    assert len(list_scenarios(folder)) == 3


def test_duplicate_tokens_are_named(folder):
    save_scenario(synthetic_scenario(token="aaaa"), folder / "copy.polaris.npz")
    with pytest.raises(ScenarioFormatError, match=r"token 'aaaa' is also used by .*copy.polaris.npz"):
        list_scenarios(folder)


def test_unreadable_file_raises_or_is_skipped_with_a_warning(folder, caplog):
    (folder / "broken.polaris.npz").write_bytes(b"PK\x03\x04 cut short")
    with pytest.raises(ScenarioFormatError, match=r"broken.polaris.npz: not a readable zip archive"):
        list_scenarios(folder)
    with caplog.at_level(logging.WARNING):
        infos = list_scenarios(folder, skip_invalid=True)
    assert len(infos) == 3
    assert "broken.polaris.npz" in caplog.text


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(NotADirectoryError, match="does not exist"):
        list_scenarios(tmp_path / "absent")
