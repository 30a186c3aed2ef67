"""Headings of planned positions: the network predicts (r, theta) points only, OLS also scores heading."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PathHeadingConfig:
    """Below `min_span_m` of travel the direction is noise; the heading is held instead (standstill)."""

    min_span_m: float = 0.05


def path_headings(
    xy: np.ndarray, initial_heading: float = 0.0, config: PathHeadingConfig = PathHeadingConfig()
) -> np.ndarray:
    """Headings (..., F) of future positions (..., F, 2) that start next to the origin (the current pose).

    Each point takes the direction of the chord between its neighbours (central difference, the origin
    before the first point, a backward difference at the last); where that chord is shorter than
    `min_span_m` the previous heading is kept, starting from `initial_heading`.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim < 2 or xy.shape[-1] != 2 or xy.shape[-2] < 1:
        raise ValueError(f"positions must be (..., F, 2) with F >= 1, got shape {xy.shape}")
    origin = np.zeros(xy.shape[:-2] + (1, 2))
    padded = np.concatenate([origin, xy], axis=-2)  # index i+1 is point i
    ahead = np.concatenate([xy[..., 1:, :], xy[..., -1:, :]], axis=-2)
    chord = ahead - padded[..., :-1, :]
    heading = np.arctan2(chord[..., 1], chord[..., 0])
    moving = np.linalg.norm(chord, axis=-1) >= config.min_span_m
    steps = xy.shape[-2]
    # forward-fill: index of the last moving point at or before each step (-1 = none yet)
    source = np.where(moving, np.arange(steps), -1)
    source = np.maximum.accumulate(source, axis=-1)
    filled = np.take_along_axis(heading, np.maximum(source, 0), axis=-1)
    return np.where(source >= 0, filled, initial_heading)
