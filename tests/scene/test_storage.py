"""The file format: exact round trips, atomic writes, and a named error for each kind of bad file."""

from __future__ import annotations

import copy
import io
import json
import zipfile
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from polaris_planner.scene import (
    ScenarioFormatError,
    load_scenario,
    read_header,
    save_scenario,
    scenario_differences,
)
from polaris_planner.scene import storage
from polaris_planner.scene.schema import FORMAT_VERSION
from tests.synthetic import NO_SIMULATED_STEP, ORIGIN, synthetic_scenario


@pytest.fixture(scope="module")
def scenario():
    return synthetic_scenario()


@pytest.fixture
def saved(scenario, tmp_path) -> Path:
    return save_scenario(scenario, tmp_path / "one.polaris.npz")


def _rewrite(source: Path, target: Path, edit: Callable[[str, bytes], Optional[bytes]]) -> Path:
    """Copy an archive member by member; `edit` returns new bytes, the same bytes, or None to drop."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as new:
        for name in old.namelist():
            content = edit(name, old.read(name))
            if content is not None:
                new.writestr(name, content)
    return target


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _edit_json(member: str, change: Callable[[Dict], None]) -> Callable[[str, bytes], Optional[bytes]]:
    def edit(name: str, content: bytes) -> bytes:
        if name != member:
            return content
        data = json.loads(content)
        change(data)
        return json.dumps(data).encode()

    return edit


def test_round_trip_is_bit_identical(scenario, saved):
    loaded = load_scenario(saved)
    assert scenario_differences(scenario, loaded) == []
    assert loaded.ego.pose.dtype == np.float64
    assert loaded.ego.pose[0, 0] == scenario.ego.pose[0, 0] and abs(loaded.ego.pose[0, 0] - ORIGIN[0] - 10.0) < 1e-9


def _random_finite_floats(rng: np.random.Generator, shape) -> np.ndarray:
    """Arbitrary finite float64 bit patterns (subnormals, -0.0, huge and tiny values included)."""
    values = rng.integers(0, 2**64, size=shape, dtype=np.uint64, endpoint=False).view(np.float64)
    return np.where(np.isfinite(values), values, -0.0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_any_finite_float64_survives_bit_for_bit(scenario, tmp_path_factory, seed):
    rng = np.random.default_rng(seed)
    changed = copy.deepcopy(scenario)
    changed.tracks.pose = _random_finite_floats(rng, changed.tracks.pose.shape)
    changed.ego.acceleration = _random_finite_floats(rng, changed.ego.acceleration.shape)
    lane = changed.map.lanes[0]
    lane.centerline = ORIGIN + rng.normal(0.0, 1e-7, lane.centerline.shape)
    path = save_scenario(changed, tmp_path_factory.mktemp("bits") / "r.polaris.npz")
    assert scenario_differences(changed, load_scenario(path)) == []


def test_identical_scenarios_give_identical_bytes(scenario, tmp_path):
    first = save_scenario(scenario, tmp_path / "a.polaris.npz").read_bytes()
    second = save_scenario(scenario, tmp_path / "b.polaris.npz").read_bytes()
    assert first == second


def test_file_is_readable_with_numpy_and_json_alone(scenario, saved):
    with np.load(saved) as archive:
        header = json.loads(archive["header.json"].decode("utf-8"))
        meta = json.loads(archive["meta.json"].decode("utf-8"))
        points, offsets = archive["lane_centerline_points"], archive["lane_centerline_offsets"]
        assert header["format"] == "polaris-scenario" and header["format_version"] == FORMAT_VERSION
        assert meta["lanes"][2]["id"] == scenario.map.lanes[2].id
        np.testing.assert_array_equal(points[offsets[2] : offsets[3]], scenario.map.lanes[2].centerline)
        np.testing.assert_array_equal(archive["track_pose"], scenario.tracks.pose)


def test_short_log_needs_the_flag_on_load(tmp_path):
    short = synthetic_scenario(steps=NO_SIMULATED_STEP)
    path = save_scenario(short, tmp_path / "short.polaris.npz", require_simulation_length=False)
    with pytest.raises(ScenarioFormatError, match="log too short.*require_simulation_length=False"):
        load_scenario(path)
    assert scenario_differences(short, load_scenario(path, require_simulation_length=False)) == []


def test_save_refuses_invalid_scenario_and_writes_nothing(tmp_path):
    short = synthetic_scenario(steps=NO_SIMULATED_STEP)
    with pytest.raises(ScenarioFormatError, match="log too short"):
        save_scenario(short, tmp_path / "short.polaris.npz")
    assert list(tmp_path.iterdir()) == []


def test_save_requires_the_suffix(scenario, tmp_path):
    with pytest.raises(ValueError, match="must end in '.polaris.npz'"):
        save_scenario(scenario, tmp_path / "one.npz")


def test_crash_during_write_keeps_the_old_file_and_leaves_no_temporary(scenario, saved, monkeypatch):
    before = saved.read_bytes()

    def crash(handle, scenario, options):
        handle.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(storage, "_write_archive", crash)
    with pytest.raises(KeyboardInterrupt):
        save_scenario(scenario, saved)
    assert saved.read_bytes() == before
    assert sorted(p.name for p in saved.parent.iterdir()) == [saved.name]


def test_crash_before_first_write_leaves_no_file(scenario, tmp_path, monkeypatch):
    def fail(handle, scenario, options):
        raise OSError("disk full")

    monkeypatch.setattr(storage, "_write_archive", fail)
    with pytest.raises(OSError, match="disk full"):
        save_scenario(scenario, tmp_path / "new.polaris.npz")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("keep", [0.0, 0.02, 0.5, 0.98])
def test_truncated_file_is_named(saved, keep):
    content = saved.read_bytes()
    saved.write_bytes(content[: int(len(content) * keep)])
    with pytest.raises(ScenarioFormatError, match=r"truncated or corrupt") as error:
        load_scenario(saved)
    assert str(saved) in str(error.value)


def test_flipped_bytes_in_a_member_are_named(saved):
    with zipfile.ZipFile(saved) as archive:
        info = archive.getinfo("track_pose.npy")
    content = bytearray(saved.read_bytes())
    data_start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    middle = data_start + info.compress_size // 2
    content[middle : middle + 8] = bytes(255 - b for b in content[middle : middle + 8])
    saved.write_bytes(bytes(content))
    with pytest.raises(ScenarioFormatError, match=r"array 'track_pose.npy' is corrupt"):
        load_scenario(saved)


def test_missing_file_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "absent.polaris.npz")


def test_missing_array_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", lambda name, content: None if name == "ego_pose.npy" else content)
    with pytest.raises(ScenarioFormatError, match=r"missing array 'ego_pose.npy'"):
        load_scenario(bad)


def test_missing_json_member_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", lambda name, content: None if name == "meta.json" else content)
    with pytest.raises(ScenarioFormatError, match=r"missing member 'meta.json'"):
        load_scenario(bad)


def test_float32_coordinates_are_rejected(scenario, saved, tmp_path):
    pose32 = _npy(scenario.ego.pose.astype(np.float32))
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", lambda name, content: pose32 if name == "ego_pose.npy" else content)
    with pytest.raises(ScenarioFormatError, match=r"array 'ego_pose': dtype float32, expected float64"):
        load_scenario(bad)


def test_wrong_shape_is_named(scenario, saved, tmp_path):
    cut = _npy(scenario.tracks.pose[:, :-1])
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", lambda name, content: cut if name == "track_pose.npy" else content)
    with pytest.raises(ScenarioFormatError, match=r"array 'track_pose': shape \(3, 250, 3\), expected \(3, 251, 3\)"):
        load_scenario(bad)


def test_bad_offsets_are_named(saved, tmp_path):
    def edit(name, content):
        return _npy(np.array([0, 5, 3, 11, 22, 27, 32], dtype=np.int64)) if name == "lane_centerline_offsets.npy" else content

    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", edit)
    with pytest.raises(ScenarioFormatError, match=r"array 'lane_centerline_offsets': offsets must start at 0, never decrease"):
        load_scenario(bad)


def test_unknown_format_version_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("header.json", lambda h: h.update(format_version=99)))
    with pytest.raises(ScenarioFormatError, match=r"unknown format_version 99 \(this reader supports 1\)"):
        load_scenario(bad)
    with pytest.raises(ScenarioFormatError, match=r"unknown format_version 99"):
        read_header(bad)


def test_foreign_archive_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("header.json", lambda h: h.update(format="other")))
    with pytest.raises(ScenarioFormatError, match=r"format is 'other', expected 'polaris-scenario'"):
        load_scenario(bad)


def test_missing_header_key_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("header.json", lambda h: h["counts"].pop("lanes")))
    with pytest.raises(ScenarioFormatError, match=r"header.json.counts: missing key 'lanes'"):
        load_scenario(bad)


def test_missing_lane_key_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("meta.json", lambda m: m["lanes"][1].pop("successors")))
    with pytest.raises(ScenarioFormatError, match=r"meta.json.lanes\[1\]: missing key 'successors'"):
        load_scenario(bad)


def test_count_mismatch_between_header_and_meta_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("meta.json", lambda m: m["track_ids"].pop()))
    with pytest.raises(ScenarioFormatError, match=r"meta.json.track_ids: 2 entries, header.json counts say 3"):
        load_scenario(bad)


def test_invalid_json_is_named(saved, tmp_path):
    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", lambda name, content: b"{not json" if name == "meta.json" else content)
    with pytest.raises(ScenarioFormatError, match=r"meta.json is not valid UTF-8 JSON"):
        load_scenario(bad)


def test_content_errors_in_a_file_name_the_file(saved, tmp_path):
    def dangling(meta):
        meta["lanes"][0]["successors"] = ["nowhere"]

    bad = _rewrite(saved, tmp_path / "bad.polaris.npz", _edit_json("meta.json", dangling))
    with pytest.raises(ScenarioFormatError, match=r"bad.polaris.npz: lane 'a1': successor 'nowhere' is not a lane"):
        load_scenario(bad)
