"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from polaris_planner.evaluation.metrics import (
    OpenLoopConfig,
    forecast_errors,
    forecast_metrics,
    open_loop_errors,
    open_loop_scores,
)


def _straight(speed: float, steps: int = 4, offset=(0.0, 0.0)) -> np.ndarray:
    t = np.arange(1, steps + 1, dtype=np.float64)
    return np.stack([speed * t + offset[0], np.full_like(t, offset[1])], axis=-1)


def test_min_fde_picks_endpoint_not_ade():
    gt = _straight(1.0)[None]  # (1, 4, 2): x = 1, 2, 3, 4
    # mode 0: off by 1 m laterally everywhere (ADE 1, FDE 1)
    # mode 1: exact except a 3 m error at the first step and 0.5 m at the end (ADE 0.875, FDE 0.5)
    m0 = _straight(1.0, offset=(0.0, 1.0))
    m1 = _straight(1.0).copy()
    m1[0, 1] += 3.0
    m1[-1, 1] += 0.5
    pred = np.stack([m0, m1])[None]
    probs = np.array([[0.7, 0.3]])
    k1 = forecast_errors(pred, probs, gt, k=1)
    assert k1.min_fde[0] == pytest.approx(1.0)
    assert k1.min_ade[0] == pytest.approx(1.0)
    assert k1.brier_min_fde[0] == pytest.approx(1.0)  # single mode normalised to p = 1
    k2 = forecast_errors(pred, probs, gt, k=2)
    assert k2.best_mode[0] == 1
    assert k2.min_fde[0] == pytest.approx(0.5)
    assert k2.min_ade[0] == pytest.approx((3.0 + 0 + 0 + 0.5) / 4)  # ADE of the best-FDE mode
    assert k2.brier_min_fde[0] == pytest.approx(0.5 + (1 - 0.3) ** 2)
    assert not k2.miss[0]


def test_top_k_uses_the_most_probable_modes_and_normalises():
    gt = _straight(1.0)[None]
    far = _straight(1.0, offset=(0.0, 5.0))
    near = _straight(1.0)
    pred = np.stack([far, far, near])[None]  # the exact mode has the lowest probability
    probs = np.array([[2.0, 1.0, 1.0]])
    k2 = forecast_errors(pred, probs, gt, k=2)
    assert k2.min_fde[0] == pytest.approx(5.0)
    assert k2.miss[0]
    assert k2.brier_min_fde[0] == pytest.approx(5.0 + (1 - 2.0 / 3.0) ** 2)
    k3 = forecast_errors(pred, probs, gt, k=3)
    assert k3.min_fde[0] == pytest.approx(0.0)
    assert k3.brier_min_fde[0] == pytest.approx((1 - 0.25) ** 2)


def test_validity_mask_moves_the_endpoint():
    gt = _straight(1.0)[None]
    pred = _straight(1.0)[None, None].copy()
    pred[0, 0, 2, 1] = 2.0  # error 2 at step 2
    pred[0, 0, 3, 1] = 9.0  # error 9 at step 3, which is not observed
    valid = np.array([[True, True, True, False]])
    err = forecast_errors(pred, np.ones((1, 1)), gt, k=1, gt_valid=valid)
    assert err.min_fde[0] == pytest.approx(2.0)
    assert err.min_ade[0] == pytest.approx(2.0 / 3.0)
    with pytest.raises(ValueError, match="no valid future step"):
        forecast_errors(pred, np.ones((1, 1)), gt, k=1, gt_valid=np.zeros((1, 4), bool))


def test_forecast_metrics_means_and_torch_input():
    gt = np.stack([_straight(1.0), _straight(2.0)])
    pred = np.stack([_straight(1.0, offset=(0.0, 1.0)), _straight(2.0, offset=(0.0, 3.0))])[:, None]
    out = forecast_metrics(torch.from_numpy(pred), torch.ones(2, 1), torch.from_numpy(gt))
    assert out["minFDE1"] == pytest.approx(2.0)
    assert out["minADE1"] == pytest.approx(2.0)
    assert out["MR1"] == pytest.approx(0.5)
    assert "minFDE6" not in out  # one mode only


@pytest.mark.parametrize(
    "bad", ["shape", "probs", "k"],
)
def test_forecast_errors_reject_bad_input(bad):
    gt = _straight(1.0)[None]
    pred = _straight(1.0)[None, None]
    probs = np.ones((1, 1))
    if bad == "shape":
        with pytest.raises(ValueError, match="ground truth"):
            forecast_errors(pred, probs, gt[:, :2], k=1)
    elif bad == "probs":
        with pytest.raises(ValueError, match="non-negative"):
            forecast_errors(pred, -probs, gt, k=1)
    else:
        with pytest.raises(ValueError, match="k must be"):
            forecast_errors(pred, probs, gt, k=2)


def test_comparison_indices_are_one_hertz_from_one_second():
    cfg = OpenLoopConfig()
    assert cfg.comparison_indices(3.0).tolist() == [9, 19, 29]
    assert cfg.comparison_indices(8.0)[-1] == 79


def _ols_inputs(lateral: float, heading_error: float, frames: int = 1):
    t = np.arange(1, 81) * 0.1
    gt = np.stack([10.0 * t, np.zeros_like(t)], -1)
    pred = gt + np.array([0.0, lateral])
    gt_h = np.zeros(80)
    pred_h = np.full(80, heading_error)
    rep = lambda a: np.repeat(a[None], frames, axis=0)  # noqa: E731
    return rep(pred), rep(pred_h), rep(gt), rep(gt_h)


def test_open_loop_score_by_hand():
    # constant 2 m lateral offset and 0.2 rad heading error at every point
    errors = open_loop_errors(*_ols_inputs(2.0, 0.2))
    np.testing.assert_allclose(errors.avg_l2, [[2.0, 2.0, 2.0]])
    np.testing.assert_allclose(errors.final_heading, [[0.2, 0.2, 0.2]])
    out = open_loop_scores(errors)
    l2_score = 1 - 2.0 / 8.0
    heading_score = 1 - 0.2 / 0.8
    expected = (1 * l2_score + 2 * heading_score + 1 * l2_score + 2 * heading_score) / 6
    assert out["OLS"][0] == pytest.approx(expected)
    assert out["miss_multiplier"][0] == 1.0


def test_open_loop_miss_zeroes_the_score_and_errors_saturate():
    # 7 m offset exceeds the 3 s horizon's 6 m miss threshold
    out = open_loop_scores(open_loop_errors(*_ols_inputs(7.0, 0.0)))
    assert out["OLS"][0] == 0.0
    assert out["avg_heading_score"][0] == pytest.approx(1.0)
    big = open_loop_scores(open_loop_errors(*_ols_inputs(0.0, 2.0)))
    assert big["avg_heading_score"][0] == 0.0  # floored at 0
    assert big["OLS"][0] == pytest.approx(2.0 / 6.0)  # only the two L2 terms remain


def test_open_loop_group_aggregation_differs_from_per_sample():
    # one scenario, 4 frames: one frame with 7 m offset (a miss), three exact ones
    frames = [_ols_inputs(7.0, 0.0), _ols_inputs(0.0, 0.0), _ols_inputs(0.0, 0.0), _ols_inputs(0.0, 0.0)]
    stacked = [np.concatenate([f[i] for f in frames]) for i in range(4)]
    errors = open_loop_errors(*stacked)
    per_sample = open_loop_scores(errors)
    assert per_sample["OLS"].tolist() == [0.0, 1.0, 1.0, 1.0]
    grouped = open_loop_scores(errors, groups=["s", "s", "s", "s"])
    # miss rate 1/4 <= 0.3: multiplier 1; mean L2 = 7/4 for both L2 terms, heading terms perfect
    l2 = 1 - (7.0 / 4) / 8.0
    assert grouped["OLS"].tolist() == pytest.approx([(l2 + 2 + l2 + 2) / 6])


def test_open_loop_rejects_short_trajectories():
    pred, pred_h, gt, gt_h = _ols_inputs(0.0, 0.0)
    with pytest.raises(ValueError, match="8 s horizon"):
        open_loop_errors(pred[:, :50], pred_h[:, :50], gt[:, :50], gt_h[:, :50])

