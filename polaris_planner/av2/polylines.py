"""Map polylines of an AV2 archive -> fixed-size point sets (lane centerlines, crosswalk outlines)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from polaris_planner.av2.reader import Av2LaneSegment, Av2PedestrianCrossing


def resample_polylines(polylines: Sequence[np.ndarray], count: int) -> np.ndarray:
    """(N, count, D): each (K_i, D) polyline resampled to `count` points equally spaced by arc length,
    both ends included.

    Arc length is measured in all D coordinates (3D for AV2 boundaries, as AV2's own interpolation
    does); zero-length segments are skipped and a polyline of zero length resamples to its one point.
    All polylines are processed at once on one concatenated array (a map has ~100 of them, and a
    per-polyline loop dominated the feature time).
    """
    if count < 2:
        raise ValueError(f"need at least 2 resampled points, got {count}")
    if len(polylines) == 0:
        raise ValueError("no polylines to resample")
    for points in polylines:
        if points.ndim != 2 or len(points) == 0 or points.shape[1] != polylines[0].shape[1]:
            raise ValueError(f"expected non-empty (K, D) polylines of one D, got shape {points.shape}")
    sizes = np.array([len(p) for p in polylines])
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    last = first + sizes - 1
    flat = np.concatenate(polylines, axis=0)
    step = np.linalg.norm(np.diff(flat, axis=0), axis=1)
    step[last[:-1]] = 0.0  # no length between the end of one polyline and the start of the next
    arc = np.concatenate([[0.0], np.cumsum(step)])  # global, non-decreasing
    start, total = arc[first], arc[last] - arc[first]
    stations = start[:, None] + total[:, None] * np.linspace(0.0, 1.0, count)[None]
    index = np.searchsorted(arc, stations, side="right") - 1
    index = np.clip(index, first[:, None], np.maximum(last - 1, first)[:, None])
    following = np.minimum(index + 1, last[:, None])
    span = arc[following] - arc[index]
    fraction = np.divide(stations - arc[index], span, out=np.zeros_like(span), where=span > 0)
    fraction = np.clip(fraction, 0.0, 1.0)[..., None]
    return flat[index] + fraction * (flat[following] - flat[index])


def lane_centerlines(lanes: Sequence[Av2LaneSegment], count: int) -> np.ndarray:
    """(L, count, 2) centerlines: the mean of both boundaries, each resampled to `count` points.

    Derived from the boundaries (not the archive's optional `centerline` key) because every lane
    segment has them; a boundary of a single point (cul-de-sac) acts as a pivot.
    """
    if not lanes:
        return np.zeros((0, count, 2), dtype=np.float64)
    boundaries = [lane.left_boundary for lane in lanes] + [lane.right_boundary for lane in lanes]
    resampled = resample_polylines(boundaries, count)[..., :2]
    return 0.5 * (resampled[: len(lanes)] + resampled[len(lanes):])


def crosswalk_outlines(crossings: Sequence[Av2PedestrianCrossing], count: int) -> np.ndarray:
    """(C, count, 2) closed outlines: along edge1, across, back along edge2, across to the start."""
    if not crossings:
        return np.zeros((0, count, 2), dtype=np.float64)
    rings = [np.concatenate([c.edge1, c.edge2[::-1], c.edge1[:1]], axis=0) for c in crossings]
    return resample_polylines(rings, count)[..., :2]
