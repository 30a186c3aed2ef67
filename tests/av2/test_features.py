"""AV2 scenario -> input contract: selection rules, frame, targets, map typing, resampling."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from polaris_planner.av2.features import (
    OBJECT_TYPE_TO_AGENT_TYPE,
    Av2FeatureConfig,
    Av2SampleMeta,
    agent_type_of,
    build_sample,
    scored_track_ids,
)
from polaris_planner.av2.polylines import lane_centerlines, resample_polylines
from polaris_planner.av2.reader import read_scenario
from polaris_planner.contract import AgentType, MapElementType, collate

from tests.synthetic import write_av2_scenario


@pytest.fixture
def synthetic(synthetic_dir: Path):
    return read_scenario(synthetic_dir)


def test_agent_selection(synthetic):
    sample, meta = build_sample(synthetic)
    # FAR (out of radius), GONE (not observed now) and OFF (off the map) are dropped; OFFS is scored.
    assert meta.track_ids == ["F", "S", "P", "STATIC", "OFFS"]
    assert meta.center_track_id == "F"
    assert sample.agent_scored.tolist() == [True, True, False, False, True]
    assert sample.agent_type.tolist() == [AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN,
                                          AgentType.OTHER, AgentType.VEHICLE]
    unfiltered, meta_all = build_sample(synthetic, Av2FeatureConfig(max_lane_distance_m=None))
    assert meta_all.track_ids == ["F", "S", "P", "STATIC", "OFF", "OFFS"]
    capped, meta_capped = build_sample(synthetic, Av2FeatureConfig(max_agents=3))
    assert meta_capped.track_ids == ["F", "S", "P"]  # the two nearest (5.2 m, 8.7 m), in file order


def test_frame_and_history(synthetic):
    sample, meta = build_sample(synthetic)
    assert sample.dims() == {"A": 5, "T": 50, "F": 60, "M": 5, "P": 20}
    np.testing.assert_allclose(sample.agent_history_xy[0, -1], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sample.agent_history_xy[0, 0], [-49 * 1.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(sample.agent_history_heading[0], 0.0, atol=1e-6)
    np.testing.assert_allclose(sample.agent_history_velocity[0], np.tile([10.0, 0.0], (50, 1)), atol=1e-4)
    np.testing.assert_allclose(sample.agent_keypoint_xy[1], [-8.0, 3.5], atol=1e-4)
    np.testing.assert_allclose(sample.agent_keypoint_heading[3], 0.3, atol=1e-6)
    p_valid = sample.agent_history_valid[2]
    assert p_valid.sum() == 20 and p_valid[-20:].all()  # pedestrian observed from step 30
    assert np.all(sample.agent_history_xy[2][~p_valid] == 0.0)
    assert sample.agent_history_xy.dtype == np.float32
    np.testing.assert_allclose(meta.origin[2], 0.7, atol=1e-9)


def test_targets(synthetic):
    sample, _ = build_sample(synthetic)
    np.testing.assert_allclose(sample.target_xy[0, :, 0], np.arange(1, 61) * 1.0, atol=1e-4)
    assert sample.target_valid[0].all() and sample.target_valid[1].all()
    assert sample.target_valid[2].sum() == 11  # pedestrian observed until step 60
    assert not sample.target_valid[3].any()  # static objects are not supervised by default
    everything = Av2FeatureConfig(supervised_types=tuple(AgentType))
    assert build_sample(synthetic, everything)[0].target_valid[3].all()


def test_map_typing(synthetic):
    sample, _ = build_sample(synthetic)
    # lane 50 lies 400 m away; the crosswalk is appended after the lanes
    assert sample.map_type.tolist() == [MapElementType.LANE, MapElementType.LANE, MapElementType.LANE,
                                        MapElementType.LANE_CONNECTOR, MapElementType.CROSSWALK]
    authors, _ = build_sample(synthetic, Av2FeatureConfig(map_typing="av2_lane_type"))
    assert authors.map_type.tolist() == [0, 0, 1, 0]  # VEHICLE, VEHICLE, BIKE, VEHICLE; no crosswalk


def test_map_points_and_keypoints(synthetic):
    sample, _ = build_sample(synthetic, Av2FeatureConfig(radius_m=50.0, max_lane_distance_m=None))
    lane = sample.map_points_xy[0]
    valid = sample.map_points_valid[0]
    assert valid.sum() < 20 and np.all(np.abs(lane[valid]) < 50.0) and np.all(lane[~valid] == 0.0)
    # keypoint = mean of the two middle points of the UNMASKED centerline, which runs -100..100
    np.testing.assert_allclose(sample.map_keypoint_xy[0], [0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(sample.map_keypoint_heading[:3], 0.0, atol=1e-6)
    crosswalk = sample.map_points_xy[-1]
    assert np.all((crosswalk[:, 0] > 17.9) & (crosswalk[:, 0] < 22.1))


def test_invariant_to_global_frame(tmp_path: Path, synthetic):
    moved = read_scenario(write_av2_scenario(tmp_path / "moved", offset=np.array([-3.0e5, 8.0e5]), rotation=-2.5))
    a, meta_a = build_sample(synthetic)
    b, meta_b = build_sample(moved)
    assert meta_a.track_ids == meta_b.track_ids
    for name, value in a.as_dict().items():
        if value.dtype == np.float32:
            np.testing.assert_allclose(value, getattr(b, name), atol=2e-4, err_msg=name)
        else:
            np.testing.assert_array_equal(value, getattr(b, name), err_msg=name)


def test_other_center_agent(synthetic):
    sample, meta = build_sample(synthetic, center_track_id="S")
    assert meta.track_ids[0] == "S" and "F" in meta.track_ids
    np.testing.assert_allclose(sample.agent_keypoint_xy[0], 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="not observed at step 49"):
        build_sample(synthetic, center_track_id="GONE")
    with pytest.raises(KeyError, match="NOPE"):
        build_sample(synthetic, center_track_id="NOPE")
    assert scored_track_ids(synthetic) == ["F", "S", "OFFS"]


def test_config_validation():
    with pytest.raises(ValueError, match="history_steps"):
        Av2FeatureConfig(history_steps=51)
    with pytest.raises(ValueError, match="map_typing"):
        Av2FeatureConfig(map_typing="lanes")  # type: ignore[arg-type]


def test_object_types():
    assert agent_type_of("motorcyclist") == AgentType.CYCLIST
    assert agent_type_of("bus") == AgentType.VEHICLE
    assert agent_type_of("riderless_bicycle") == AgentType.OTHER
    assert len(OBJECT_TYPE_TO_AGENT_TYPE) == 10  # the AV2 taxonomy
    with pytest.raises(ValueError, match="unknown AV2 object_type"):
        agent_type_of("tractor")


def test_meta_round_trip(synthetic):
    _, meta = build_sample(synthetic)
    again = Av2SampleMeta.from_dict(meta.to_dict())
    assert again.track_ids == meta.track_ids and np.array_equal(again.origin, meta.origin)


def test_resample_polyline():
    out = resample_polylines([np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]])], 4)[0]
    np.testing.assert_allclose(out, [[0, 0], [1, 0], [1, 1], [1, 2]], atol=1e-12)
    np.testing.assert_allclose(resample_polylines([np.array([[3.0, 4.0]])], 3)[0], [[3, 4]] * 3)
    batch = resample_polylines([np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 0.0], [2.0, 0.0]])], 3)
    np.testing.assert_allclose(batch[1], [[0, 0], [1, 0], [2, 0]])
    with pytest.raises(ValueError, match="at least 2"):
        resample_polylines([np.zeros((2, 2))], 1)


def test_real_scenario_sample(real_scenario):
    sample, meta = build_sample(real_scenario)
    dims = sample.dims()
    assert dims["T"] == 50 and dims["F"] == 60 and dims["P"] == 20
    assert meta.track_ids[0] == real_scenario.focal_track_id
    assert sample.target_valid[0].all()
    radius = np.linalg.norm(sample.agent_keypoint_xy, axis=-1)
    assert np.all(radius < 150.0)
    # The focal agent heads along +x of its own frame at the current step.
    assert abs(sample.agent_history_heading[0, -1]) < 1e-6
    scored = [meta.track_ids[i] for i in np.flatnonzero(sample.agent_scored)]
    assert scored == scored_track_ids(real_scenario)
    batch = collate([sample, build_sample(real_scenario, center_track_id=scored[1])[0]])
    assert batch.batch_size == 2


def test_centerlines_match_av2(real_scenario):
    """Our centerline = av2's compute_midpoint_line (mean of arc-length resampled 3D boundaries)."""
    interpolate = pytest.importorskip("av2.geometry.interpolate")
    ours = lane_centerlines(real_scenario.map.lane_segments, 20)
    for lane, mine in zip(real_scenario.map.lane_segments, ours):
        theirs, _ = interpolate.compute_midpoint_line(lane.left_boundary, lane.right_boundary, num_interp_pts=20)
        np.testing.assert_allclose(mine, theirs[:, :2], atol=1e-9)


def test_heading_wraps(synthetic):
    sample, _ = build_sample(synthetic)
    assert np.all(np.abs(sample.agent_history_heading) <= math.pi)


def test_published_inputs(synthetic):
    config = Av2FeatureConfig.published()
    assert config.map_typing == "av2_lane_type" and config.velocity_frame == "global"
    sample, meta = build_sample(synthetic, config)
    # velocities stay in map axes: the focal agent drives +x locally, i.e. along the 0.7 rad direction
    np.testing.assert_allclose(sample.agent_history_velocity[0, -1], [10 * math.cos(0.7), 10 * math.sin(0.7)], atol=1e-4)
    assert config.history_length == 50
