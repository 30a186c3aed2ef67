"""AV2 reader: the real scenario, a synthetic one with known contents, bad files, and `av2` itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from polaris_planner.av2.reader import (
    Av2FormatError,
    TrackCategory,
    find_scenarios,
    read_map,
    read_scenario,
    read_scenario_table,
    scenario_files,
)

from tests.synthetic import AV2_SCENARIO_ID, AV2_STEPS, av2_scenario_records, av2_to_global, write_av2_scenario


def test_real_scenario_contents(real_scenario):
    # Facts stated in shared/data/README.md.
    assert real_scenario.scenario_id == "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
    assert real_scenario.city == "austin"
    assert real_scenario.num_steps == 110
    assert real_scenario.tracks.count == 58
    assert len(real_scenario.map.lane_segments) == 71
    assert len(real_scenario.map.pedestrian_crossings) == 6
    focal = real_scenario.focal_index
    assert real_scenario.tracks.valid[focal, :50].all()
    assert real_scenario.tracks.categories[focal] == TrackCategory.FOCAL_TRACK
    assert real_scenario.tracks.valid.sum() == 2434  # one row per (track, step)


def test_synthetic_round_trip(synthetic_dir: Path):
    scenario = read_scenario(synthetic_dir)
    assert scenario.scenario_id == AV2_SCENARIO_ID
    assert scenario.focal_track_id == "F"
    assert scenario.tracks.track_ids == ["F", "S", "P", "STATIC", "FAR", "GONE", "OFF", "OFFS"]
    p = scenario.tracks.index("P")
    assert scenario.tracks.valid[p].sum() == 31 and scenario.tracks.valid[p, 30] and not scenario.tracks.valid[p, 29]
    assert scenario.tracks.object_types[scenario.tracks.index("OFFS")] == "bus"
    f = scenario.focal_index
    np.testing.assert_allclose(scenario.tracks.position[f, 49], av2_to_global(np.zeros((1, 2)))[0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(scenario.tracks.velocity[f, 0]), 10.0)
    assert [lane.id for lane in scenario.map.lane_segments] == [10, 20, 30, 40, 50]
    assert scenario.map.lane_segments[2].lane_type == "BIKE"
    assert scenario.map.lane_segments[3].is_intersection
    assert scenario.map.lane_segments[0].left_boundary.shape == (3, 3)
    assert scenario.map.pedestrian_crossings[0].edge1.shape == (2, 3)
    assert len(scenario.map.drivable_areas) == 1


def test_find_scenarios(tmp_path: Path):
    write_av2_scenario(tmp_path / "val", scenario_id="b")
    write_av2_scenario(tmp_path / "val", scenario_id="a")
    assert [p.name for p in find_scenarios(tmp_path)] == ["a", "b"]
    with pytest.raises(Av2FormatError, match="not a directory"):
        find_scenarios(tmp_path / "missing")


def test_missing_map_file(synthetic_dir: Path):
    (synthetic_dir / f"log_map_archive_{AV2_SCENARIO_ID}.json").unlink()
    with pytest.raises(Av2FormatError, match="map file"):
        scenario_files(synthetic_dir)


def test_missing_column(tmp_path: Path):
    folder = write_av2_scenario(tmp_path, drop_columns=("heading",))
    with pytest.raises(Av2FormatError, match="heading"):
        read_scenario(folder)


def test_duplicate_rows(tmp_path: Path):
    records = av2_scenario_records()
    folder = write_av2_scenario(tmp_path, records=records + [records[3]])
    with pytest.raises(Av2FormatError, match="two rows for the same timestep"):
        read_scenario(folder)


def test_timestep_out_of_range(tmp_path: Path):
    records = av2_scenario_records()
    records[0]["timestep"] = AV2_STEPS
    with pytest.raises(Av2FormatError, match="timestep outside"):
        read_scenario(write_av2_scenario(tmp_path, records=records))


def test_focal_track_without_rows(tmp_path: Path):
    records = [r for r in av2_scenario_records() if r["track_id"] != "F"]
    with pytest.raises(Av2FormatError, match="focal track"):
        read_scenario(write_av2_scenario(tmp_path, records=records))


def test_truncated_parquet(synthetic_dir: Path):
    path = synthetic_dir / f"scenario_{AV2_SCENARIO_ID}.parquet"
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(Av2FormatError, match="cannot read scenario table"):
        read_scenario_table(path)


def test_bad_map_json(synthetic_dir: Path):
    path = synthetic_dir / f"log_map_archive_{AV2_SCENARIO_ID}.json"
    path.write_text('{"lane_segments": {}, "pedestrian_crossings": {}}')
    with pytest.raises(Av2FormatError, match="drivable_areas"):
        read_map(path)
    path.write_text('{"lane_segments": {"1": {"id": 1}}, "pedestrian_crossings": {}, "drivable_areas": {}}')
    with pytest.raises(Av2FormatError, match="malformed map entry"):
        read_map(path)
    path.write_text("{")
    with pytest.raises(Av2FormatError, match="not valid JSON"):
        read_map(path)


def test_matches_av2_loaders(real_scenario_dir: Path, real_scenario):
    """Where the `av2` package is importable, its own loaders must read the same values."""
    serialization = pytest.importorskip("av2.datasets.motion_forecasting.scenario_serialization")
    map_api = pytest.importorskip("av2.map.map_api")
    parquet, map_path = scenario_files(real_scenario_dir)
    theirs = serialization.load_argoverse_scenario_parquet(parquet)
    tracks = real_scenario.tracks
    assert theirs.focal_track_id == real_scenario.focal_track_id
    assert sorted(t.track_id for t in theirs.tracks) == sorted(tracks.track_ids)
    for track in theirs.tracks:
        row = tracks.index(track.track_id)
        assert tracks.object_types[row] == track.object_type.value
        assert tracks.categories[row] == track.category.value
        steps = [s.timestep for s in track.object_states]
        assert np.flatnonzero(tracks.valid[row]).tolist() == sorted(steps)
        for state in track.object_states:
            np.testing.assert_array_equal(tracks.position[row, state.timestep], state.position)
            np.testing.assert_array_equal(tracks.velocity[row, state.timestep], state.velocity)
            assert tracks.heading[row, state.timestep] == state.heading
    static_map = map_api.ArgoverseStaticMap.from_json(map_path)
    ours = {lane.id: lane for lane in real_scenario.map.lane_segments}
    assert set(ours) == set(static_map.vector_lane_segments)
    for lane_id, lane in static_map.vector_lane_segments.items():
        np.testing.assert_array_equal(ours[lane_id].left_boundary, lane.left_lane_boundary.xyz)
        np.testing.assert_array_equal(ours[lane_id].right_boundary, lane.right_lane_boundary.xyz)
        assert ours[lane_id].lane_type == lane.lane_type.value
        assert ours[lane_id].is_intersection == lane.is_intersection
        assert ours[lane_id].successors == lane.successors
    crossings = {c.id: c for c in real_scenario.map.pedestrian_crossings}
    for crossing_id, crossing in static_map.vector_pedestrian_crossings.items():
        np.testing.assert_array_equal(crossings[crossing_id].edge1, crossing.edge1.xyz)
        np.testing.assert_array_equal(crossings[crossing_id].edge2, crossing.edge2.xyz)
