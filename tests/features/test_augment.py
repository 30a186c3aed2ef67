"""Copycat counter-measures: ego perturbation keeps the world (and targets) where it was; history dropout."""

import numpy as np
import pytest

from polaris_planner.contract import FIELDS
from polaris_planner.features import (
    AugmentationConfig,
    augment_sample,
    build_sample,
    drop_ego_history,
    perturb_ego,
    snapshot_from_scenario,
)
from polaris_planner.geometry.polar import from_local_frame, pose_to_global, wrap_angle
from tests.features.scenes import intersection_scenario


@pytest.fixture(scope="module")
def snapshot():
    return snapshot_from_scenario(intersection_scenario(num_vehicles=30, num_pedestrians=5, seed=5), 35)


@pytest.fixture(scope="module")
def sample(snapshot):
    return build_sample(snapshot)


def test_perturbation_re_expresses_world_and_targets_consistently(snapshot, sample):
    offset = (0.7, -0.4, 0.12)
    moved = perturb_ego(sample, *offset, speed_scale=0.9)
    origin = snapshot.ego.pose[-1]
    new_origin = pose_to_global(np.array(offset), origin)  # where the ego now stands, globally
    # The expert's future is still the same place in the world.
    np.testing.assert_allclose(from_local_frame(moved.target_xy[0].astype(np.float64), new_origin),
                               snapshot.future.ego_pose[:, :2], atol=1e-4)
    np.testing.assert_allclose(wrap_angle(moved.target_heading[0] + new_origin[2] - snapshot.future.ego_pose[:, 2]),
                               0.0, atol=1e-5)
    # So are the map and the other agents.
    for name, valid in (("map_points_xy", sample.map_points_valid), ("agent_keypoint_xy", sample.agent_valid),
                        ("map_keypoint_xy", sample.map_valid)):
        before = from_local_frame(getattr(sample, name).astype(np.float64), origin)
        after = from_local_frame(getattr(moved, name).astype(np.float64), new_origin)
        rows = valid.copy()
        if name == "agent_keypoint_xy":
            rows[0] = False
        np.testing.assert_allclose(after[rows], before[rows], atol=1e-4, err_msg=name)
    others = sample.agent_history_valid[1:]
    np.testing.assert_allclose(wrap_angle(moved.agent_history_heading[1:][others] + offset[2]
                                          - sample.agent_history_heading[1:][others]), 0.0, atol=1e-5)
    # The ego keeps its own past (moved rigidly with it) and its scaled current velocity.
    np.testing.assert_array_equal(moved.agent_history_xy[0], sample.agent_history_xy[0])
    np.testing.assert_allclose(moved.agent_history_velocity[0, -1], 0.9 * sample.agent_history_velocity[0, -1])
    np.testing.assert_array_equal(moved.agent_keypoint_xy[0], sample.agent_keypoint_xy[0])
    # Padding stays padding, masks are unchanged, the input is untouched.
    assert not moved.target_xy[~moved.target_valid].any()
    assert not moved.agent_history_xy[~moved.agent_history_valid].any()
    for name, spec in FIELDS.items():
        if spec.dtype.kind != "f":
            np.testing.assert_array_equal(getattr(moved, name), getattr(sample, name), err_msg=name)
    assert not np.array_equal(moved.target_xy, sample.target_xy)
    np.testing.assert_array_equal(sample.target_xy, build_sample(snapshot).target_xy)


def test_drifting_past_starts_on_the_experts_path_and_ends_at_the_new_pose(snapshot, sample):
    offset = (0.2, 0.9, -0.1)
    rigid = perturb_ego(sample, *offset, speed_scale=1.0)
    drift = perturb_ego(sample, *offset, speed_scale=1.0, history="drift")
    new_origin = pose_to_global(np.array(offset), snapshot.ego.pose[-1])
    past = drift.agent_history_xy[0].astype(np.float64)
    # The oldest step is where the expert really was; the present is the perturbed pose itself.
    np.testing.assert_allclose(from_local_frame(past[:1], new_origin), snapshot.ego.pose[:1, :2], atol=1e-4)
    np.testing.assert_allclose(wrap_angle(drift.agent_history_heading[0, 0] + new_origin[2] - snapshot.ego.pose[0, 2]),
                               0.0, atol=1e-5)
    np.testing.assert_array_equal(drift.agent_history_xy[0, -1], rigid.agent_history_xy[0, -1])
    # Halfway (step 10 of 0..20) it lies halfway between the expert's past and the rigidly moved one.
    assert sample.agent_history_valid[0].all()
    rigid_mid = rigid.agent_history_xy[0, 10].astype(np.float64)
    true_mid = snapshot.ego.pose[10, :2]
    local_true_mid = drift.agent_history_xy[0, 10].astype(np.float64) * 2 - rigid_mid
    np.testing.assert_allclose(from_local_frame(local_true_mid[None], new_origin)[0], true_mid, atol=1e-3)
    # Speeds are kept, only turned; the world and the targets are those of the rigid perturbation.
    np.testing.assert_allclose(np.linalg.norm(drift.agent_history_velocity[0], axis=-1),
                               np.linalg.norm(sample.agent_history_velocity[0], axis=-1), atol=1e-4)
    for name in FIELDS:
        if not name.startswith("agent_history"):
            np.testing.assert_array_equal(getattr(drift, name), getattr(rigid, name), err_msg=name)
    np.testing.assert_array_equal(drift.agent_history_xy[1:], rigid.agent_history_xy[1:])
    with pytest.raises(ValueError, match="history"):
        perturb_ego(sample, *offset, speed_scale=1.0, history="bent")
    with pytest.raises(ValueError, match="perturb_history"):
        AugmentationConfig(perturb_history="bent")


def test_zero_perturbation_is_identity(sample):
    same = perturb_ego(sample, 0.0, 0.0, 0.0, 1.0)
    for name in FIELDS:
        a, b = getattr(same, name), getattr(sample, name)
        if "heading" in name:  # pi and -pi are the same heading
            a, b = wrap_angle(a.astype(np.float64) - b), np.zeros(b.shape)
        np.testing.assert_allclose(a, b, atol=1e-6, err_msg=name)


def test_history_dropout_keeps_only_the_present(sample):
    dropped = drop_ego_history(sample)
    np.testing.assert_array_equal(dropped.agent_history_valid[0], np.arange(21) == 20)
    assert not dropped.agent_history_xy[0, :-1].any() and not dropped.agent_history_velocity[0, :-1].any()
    np.testing.assert_array_equal(dropped.agent_history_velocity[0, -1], sample.agent_history_velocity[0, -1])
    np.testing.assert_array_equal(dropped.agent_history_xy[1:], sample.agent_history_xy[1:])
    assert sample.agent_history_valid[0].all()


@pytest.mark.parametrize("keep", [1, 5, 20, 30])
def test_history_dropout_can_keep_the_latest_steps(sample, keep):
    kept = drop_ego_history(sample, keep_steps=keep)
    visible = np.arange(21) >= 20 - keep
    np.testing.assert_array_equal(kept.agent_history_valid[0], visible)
    np.testing.assert_array_equal(kept.agent_history_xy[0, visible], sample.agent_history_xy[0, visible])
    assert not kept.agent_history_xy[0, ~visible].any() and not kept.agent_history_heading[0, ~visible].any()
    with pytest.raises(ValueError, match="keep_steps"):
        drop_ego_history(sample, keep_steps=-1)


def test_augment_draws_are_bounded_and_reproducible(snapshot, sample):
    config = AugmentationConfig(perturb_probability=1.0, max_position_offset=0.5, max_heading_offset=0.1,
                                max_speed_fraction=0.2, history_dropout_probability=0.5)
    first = augment_sample(sample, config, np.random.default_rng(7))
    again = augment_sample(sample, config, np.random.default_rng(7))
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    dropped = 0
    for seed in range(40):
        out = augment_sample(sample, config, np.random.default_rng(seed))
        # The ego's expert position one step ahead reveals the drawn offset: it is bounded.
        shift = out.target_xy[0, 0] - sample.target_xy[0, 0]
        assert np.abs(shift).max() < 0.5 * np.sqrt(2) + 1.0 * 0.1 + 1e-3
        speed = np.linalg.norm(out.agent_history_velocity[0, -1]) / np.linalg.norm(sample.agent_history_velocity[0, -1])
        assert 0.8 - 1e-6 <= speed <= 1.2 + 1e-6
        dropped += int(not out.agent_history_valid[0, 0])
    assert 5 < dropped < 35
    off = augment_sample(sample, AugmentationConfig(), np.random.default_rng(0))
    assert off is sample


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="perturb_probability"):
        AugmentationConfig(perturb_probability=1.5)
    with pytest.raises(ValueError, match="max_heading_offset"):
        AugmentationConfig(max_heading_offset=-0.1)
    assert not AugmentationConfig().enabled
