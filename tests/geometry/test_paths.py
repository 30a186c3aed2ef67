"""Headings of planned paths: chord directions, held at standstill."""

import math

import numpy as np
import pytest

from polaris_planner.geometry.paths import path_headings


def test_path_headings_follow_a_circle_and_hold_at_standstill():
    radius, steps = 20.0, 40
    angles = np.arange(1, steps + 1) * 0.02
    xy = np.stack([radius * np.sin(angles), radius * (1 - np.cos(angles))], -1)
    np.testing.assert_allclose(path_headings(xy)[:-1], angles[:-1], atol=1e-3)
    still = np.zeros((5, 2))
    np.testing.assert_allclose(path_headings(still, initial_heading=0.3), 0.3)
    creeping = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    assert path_headings(creeping)[2] == pytest.approx(math.pi / 2)
    assert path_headings(creeping)[0] == pytest.approx(0.0)
