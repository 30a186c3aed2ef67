"""Plane geometry for the world generator: polylines, smooth curves, oriented boxes (numpy only).

The world package must not pull torch (see `polaris_planner.geometry`), so the few frame helpers it
needs live here, written for the generator's batched use.
"""

from __future__ import annotations

import math

import numpy as np

from polaris_planner.scene.polylines import arc_length


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return np.remainder(np.asarray(angle) + math.pi, 2.0 * math.pi) - math.pi


def unit(heading: np.ndarray | float) -> np.ndarray:
    """(..., 2) unit vectors of headings."""
    heading = np.asarray(heading, dtype=np.float64)
    return np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def left_normal(heading: np.ndarray | float) -> np.ndarray:
    """(..., 2) unit normals pointing to the left of the headings."""
    heading = np.asarray(heading, dtype=np.float64)
    return np.stack([-np.sin(heading), np.cos(heading)], axis=-1)


def drop_duplicates(xy: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """Remove consecutive points closer than `tolerance` (joins of concatenated polylines)."""
    step = np.hypot(xy[1:, 0] - xy[:-1, 0], xy[1:, 1] - xy[:-1, 1])
    if step.min(initial=np.inf) > tolerance:
        return xy
    return xy[np.concatenate([[True], step > tolerance])]


def resample(xy: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline at (nearly) uniform arc-length spacing, keeping both end points."""
    xy = drop_duplicates(np.asarray(xy, dtype=np.float64))
    s = arc_length(xy)
    count = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    targets = np.linspace(0.0, s[-1], count)
    out = np.empty((count, 2))
    out[:, 0] = np.interp(targets, s, xy[:, 0])
    out[:, 1] = np.interp(targets, s, xy[:, 1])
    return out


# Why no np.arctan2 here: on CPUs with AVX-512, numpy evaluates arctan2 (also exp, tan) with SIMD
# kernels whose last bit depends on the memory alignment of the input, so the same data would give
# different bits from one run to the next. The generator promises bit-identical results per seed, so
# its geometry works with unit vectors and uses `atan2` below (only exactly rounded + - * / sqrt).
_ATAN_REDUCE = math.tan(math.pi / 12)  # arguments above this are rotated by pi/6 first
_SQRT3_INV = 1.0 / math.sqrt(3.0)
_ATAN_TERMS = 16  # Taylor terms of atan(u) for |u| <= tan(pi/12): error below 1e-17


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Elementwise arctan2 in [-pi, pi] from exactly rounded operations only (bit-stable, ~1e-16 accurate)."""
    y, x = np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64)
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    big, small = np.where(swap, ay, ax), np.where(swap, ax, ay)
    ratio = np.divide(small, big, out=np.zeros_like(big), where=big > 0)  # in [0, 1]
    reduced = ratio > _ATAN_REDUCE
    u = np.where(reduced, (ratio - _SQRT3_INV) / (1.0 + ratio * _SQRT3_INV), ratio)
    u2 = u * u
    series = np.full_like(u, 1.0 / (2 * _ATAN_TERMS - 1))
    for k in range(_ATAN_TERMS - 2, -1, -1):
        series = (1.0 / (2 * k + 1)) - u2 * series
    angle = u * series + np.where(reduced, math.pi / 6, 0.0)
    angle = np.where(swap, math.pi / 2 - angle, angle)
    angle = np.where(x < 0, math.pi - angle, angle)
    return np.where(y < 0, -angle, angle)


def tangents(xy: np.ndarray) -> np.ndarray:
    """(K, 2) unit tangents of a smooth polyline (second-order central differences)."""
    delta = np.gradient(xy, axis=0)
    return delta / np.hypot(delta[:, 0], delta[:, 1])[:, None]


def turning(t: np.ndarray) -> np.ndarray:
    """(K,) signed heading change (rad) between the neighbours of each sample of unit tangents `t`
    (2 tan(angle / 2) = 2 cross / (1 + dot), which is the angle to within angle^3 / 12)."""
    change = np.zeros(len(t))
    a, b = t[:-2], t[2:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]
    change[1:-1] = 2.0 * cross / (1.0 + dot)
    if len(t) > 2:
        change[0], change[-1] = change[1], change[-2]
    return change


def curvature(xy: np.ndarray) -> np.ndarray:
    """(K,) signed curvature (1/m, positive = turning left) of a smooth polyline."""
    if len(xy) < 3:
        return np.zeros(len(xy))
    s = arc_length(xy)
    span = np.empty(len(xy))
    span[1:-1] = s[2:] - s[:-2]
    span[0], span[-1] = span[1], span[-2]
    return turning(tangents(xy)) / span


def catmull_rom(xy: np.ndarray, factor: int) -> np.ndarray:
    """A smooth polyline through the points of a coarsely stored one (uniform Catmull-Rom spline,
    `factor` samples per segment): curvature estimated on it is not spiked at every stored vertex."""
    if len(xy) < 3 or factor <= 1:
        return np.asarray(xy, dtype=np.float64)
    padded = np.concatenate([2 * xy[:1] - xy[1:2], xy, 2 * xy[-1:] - xy[-2:-1]])
    u = (np.arange(factor) / factor)[:, None, None]
    p0, p1, p2, p3 = padded[:-3], padded[1:-2], padded[2:-1], padded[3:]
    points = 0.5 * (2 * p1 + (p2 - p0) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2 + (3 * p1 - p0 - 3 * p2 + p3) * u**3)
    return np.concatenate([points.transpose(1, 0, 2).reshape(-1, 2), xy[-1:]])


def offset_polyline(xy: np.ndarray, offset: float) -> np.ndarray:
    """Shift a smooth polyline sideways by `offset` metres (positive = to its left)."""
    t = tangents(xy)
    return xy + offset * np.stack([-t[:, 1], t[:, 0]], axis=1)


def integrate_curvature(start: np.ndarray, heading: float, kappa: np.ndarray, spacing: float) -> np.ndarray:
    """Trace a curve from `start` with the given curvature per arc-length step (midpoint rule)."""
    headings = heading + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * spacing)])
    mid = 0.5 * (headings[1:] + headings[:-1])
    steps = spacing * np.stack([np.cos(mid), np.sin(mid)], axis=1)
    return np.asarray(start, dtype=np.float64) + np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])


def smoothstep5(u: np.ndarray) -> np.ndarray:
    """Quintic smoothstep: 0 -> 1 with zero slope and zero second derivative at both ends, so a
    lateral blend built on it keeps curvature continuous."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def quintic_bezier(
    start: np.ndarray,
    start_heading: float,
    end: np.ndarray,
    end_heading: float,
    handle_start: float,
    handle_end: float,
    count: int,
) -> np.ndarray:
    """A quintic Bezier whose first and last three control points are collinear with the end
    tangents: curvature is exactly zero at both ends, so it joins straight lanes without a jump."""
    t0, t1 = unit(start_heading), unit(end_heading)
    control = np.stack(
        [
            start,
            start + handle_start * t0,
            start + 2.0 * handle_start * t0,
            end - 2.0 * handle_end * t1,
            end - handle_end * t1,
            end,
        ]
    )
    t = np.linspace(0.0, 1.0, count)[:, None]
    binomial = np.array([1.0, 5.0, 10.0, 10.0, 5.0, 1.0])
    powers = np.arange(6)
    basis = binomial * t**powers * (1.0 - t) ** (5 - powers)
    # An explicit sum, not a BLAS product: results must not depend on the BLAS build or threads.
    return (basis[:, :, None] * control[None]).sum(axis=1)


def box_corners(center: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(..., 4, 2) corners of oriented boxes (front-left, rear-left, rear-right, front-right)."""
    center = np.asarray(center, dtype=np.float64)
    forward = unit(heading) * (np.asarray(length) / 2.0)[..., None]
    left = left_normal(heading) * (np.asarray(width) / 2.0)[..., None]
    corners = [forward + left, -forward + left, -forward - left, forward - left]
    return center[..., None, :] + np.stack(corners, axis=-2)


def boxes_overlap(corners_a: np.ndarray, corners_b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Separating-axis test for broadcastable (..., 4, 2) rectangles. `margin` > 0 also reports boxes
    closer than that along every axis (a safety distance); < 0 tolerates that much penetration."""
    overlap = np.ones(np.broadcast_shapes(corners_a.shape, corners_b.shape)[:-2], dtype=bool)
    for corners in (corners_a, corners_b):
        for edge in (corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 1, :]):
            axis = edge / np.maximum(np.linalg.norm(edge, axis=-1, keepdims=True), 1e-12)
            # Explicit products, not einsum: its SIMD kernels may fuse multiply-adds depending on memory
            # alignment, which would make results differ in the last bit from run to run.
            proj_a = corners_a[..., 0] * axis[..., None, 0] + corners_a[..., 1] * axis[..., None, 1]
            proj_b = corners_b[..., 0] * axis[..., None, 0] + corners_b[..., 1] * axis[..., None, 1]
            separated = (proj_a.min(-1) > proj_b.max(-1) + margin) | (proj_b.min(-1) > proj_a.max(-1) + margin)
            overlap &= ~separated
    return overlap


def to_frame(xy: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Express (..., 2) points in frames at `origin` (..., 2) with `heading` (...): x forward, y left."""
    delta = xy - origin
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * delta[..., 0] + s * delta[..., 1], -s * delta[..., 0] + c * delta[..., 1]], axis=-1)


def polygon_ring(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Exterior ring (not closed) of the area between a left and a right boundary of equal direction."""
    return np.concatenate([left, right[::-1]], axis=0)


