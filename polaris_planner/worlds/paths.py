"""Driving paths: the uniformly sampled curves that simulated vehicles move along.

A path is cut from a lane sequence (with a few lanes behind it, so that others can be located behind
the driver too) and extended by straight stubs at both ends, so that projections never fall off.
Lane changes replace a path by a blend that moves from one lane to its neighbour along a quintic
smoothstep: curvature stays continuous and bounded, which a kinematic bicycle can follow.
Events along a path (stop lines of signal groups, crosswalk spans) are kept in path arc length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from polaris_planner.worlds.geometry import arc_length, smoothstep5, tangents, turning
from polaris_planner.worlds.mapbuild import WorldMap

PATH_SPACING = 0.5  # m between path samples
EXTENSION = 60.0  # m of straight stub before and after the real path


@dataclass
class Path:
    """Samples at arc lengths s_origin + k * PATH_SPACING; the driven part is [start, end]."""

    xy: np.ndarray
    tangent: np.ndarray
    curvature: np.ndarray
    speed_limit: np.ndarray
    s_origin: float
    start: float
    end: float
    lane_spans: List[Tuple[float, float, str]]
    stops: List[Tuple[float, int]] = field(default_factory=list)  # (s of the stop line, signal group)
    crossings: List[Tuple[float, float, int]] = field(default_factory=list)  # (s in, s out, crossing index)
    dead_end: bool = False  # the path ends where driving on is impossible: its end is a stop
    cache: Dict[Tuple, np.ndarray] = field(default_factory=dict, repr=False, compare=False)  # derived arrays

    @property
    def s(self) -> np.ndarray:
        return self.s_origin + PATH_SPACING * np.arange(len(self.xy))

    def lane_at(self, s: float) -> str:
        for start, end, lane_id in self.lane_spans:
            if s < end:
                return lane_id
        return self.lane_spans[-1][2]

    def sample(self, s: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Positions (..., 2) and unit tangents (..., 2) at arc lengths `s` (linear interpolation)."""
        f = np.clip((np.asarray(s) - self.s_origin) / PATH_SPACING, 0.0, len(self.xy) - 1.000001)
        i = f.astype(np.int64)
        w = (f - i)[..., None]
        xy = self.xy[i] * (1 - w) + self.xy[i + 1] * w
        tangent = self.tangent[i] * (1 - w) + self.tangent[i + 1] * w
        return xy, tangent

    def project(self, points: np.ndarray, s_guess: np.ndarray, iterations: int = 3) -> Tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left positive) of points near the path, refined from a guess."""
        s = np.asarray(s_guess, dtype=np.float64)
        for _ in range(iterations):
            xy, tangent = self.sample(s)
            delta = points - xy
            s = s + delta[..., 0] * tangent[..., 0] + delta[..., 1] * tangent[..., 1]
        xy, tangent = self.sample(s)
        delta = points - xy
        lateral = tangent[..., 0] * delta[..., 1] - tangent[..., 1] * delta[..., 0]
        return s, lateral

    def nearest_s(self, point: np.ndarray) -> float:
        """Arc length of the sample nearest to `point` within the driven part (brute force, then refined)."""
        s = self.s
        inside = (s >= self.start - PATH_SPACING) & (s <= self.end + PATH_SPACING)
        candidates = np.nonzero(inside)[0]
        k = candidates[int(np.argmin(np.linalg.norm(self.xy[candidates] - point, axis=1)))]
        refined, _ = self.project(np.asarray(point, dtype=np.float64)[None], np.array([s[k]]))
        return float(refined[0])


def _extend(xy: np.ndarray, before: float, after: float) -> Tuple[np.ndarray, int]:
    """Straight stubs before and after a uniformly sampled polyline; returns it and the stub length in samples."""
    n_before, n_after = int(round(before / PATH_SPACING)), int(round(after / PATH_SPACING))
    t0 = xy[1] - xy[0]
    t1 = xy[-1] - xy[-2]
    t0, t1 = t0 / np.hypot(*t0), t1 / np.hypot(*t1)
    head = xy[0] - PATH_SPACING * np.arange(n_before, 0, -1)[:, None] * t0
    tail = xy[-1] + PATH_SPACING * np.arange(1, n_after + 1)[:, None] * t1
    return np.concatenate([head, xy, tail]), n_before


def _finish(xy_fine: np.ndarray, s_fine: np.ndarray, limit_fine: np.ndarray, start: float, end: float) -> Tuple:
    """Uniform samples of a polyline whose arc lengths (`s_fine`, increasing) are already in path units."""
    grid = start + PATH_SPACING * np.arange(int(math.floor((end - start) / PATH_SPACING + 1e-9)) + 1)
    xy = np.stack([np.interp(grid, s_fine, xy_fine[:, 0]), np.interp(grid, s_fine, xy_fine[:, 1])], axis=1)
    limits = np.interp(grid, s_fine, limit_fine)
    full, n_before = _extend(xy, EXTENSION, EXTENSION)
    limits = np.concatenate([np.full(n_before, limits[0]), limits, np.full(len(full) - n_before - len(grid), limits[-1])])
    tangent = tangents(full)
    curvature = turning(tangent) / (2.0 * PATH_SPACING)
    # A short moving average removes the sampling noise that differentiating twice would amplify
    # (explicit slices rather than np.convolve, which may go through BLAS).
    padded = np.pad(curvature, 2, mode="edge")
    curvature = (padded[:-4] + padded[1:-3] + padded[2:-2] + padded[3:-1] + padded[4:]) / 5.0
    s_origin = grid[0] - n_before * PATH_SPACING
    return full, tangent, curvature, limits, s_origin, float(grid[-1])


def crossing_spans(xy: np.ndarray, s: np.ndarray, crossings: Sequence[Polygon]) -> List[Tuple[float, float, int]]:
    """(s in, s out, index) for every crossing polygon the path samples pass through."""
    spans = []
    for k, polygon in enumerate(crossings):
        inside = shapely.contains_xy(polygon, xy[:, 0], xy[:, 1])
        if inside.any():
            hits = np.nonzero(inside)[0]
            spans.append((float(s[hits[0]]) - PATH_SPACING, float(s[hits[-1]]) + PATH_SPACING, k))
    return spans


def _concat(pieces: Sequence[np.ndarray], values: Sequence[np.ndarray]) -> Tuple[np.ndarray, np.ndarray]:
    """Join polylines (and a per-point value) end to start, dropping the duplicated join points."""
    xy, value = np.concatenate(pieces), np.concatenate(values)
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6
    return xy[keep], value[keep]


def path_from_lanes(
    world: WorldMap,
    lanes: Sequence[str],
    behind: Sequence[str],
    dead_end: bool,
    crossings: Sequence[Polygon],
) -> Path:
    """A path along `lanes` (s = 0 at the start of the first), preceded by the `behind` lanes."""
    all_lanes = list(behind) + list(lanes)
    pieces = [world.lanes[i].centerline for i in all_lanes]
    limits = [np.full(len(p), world.lanes[i].speed_limit) for p, i in zip(pieces, all_lanes)]
    xy_fine, limit_fine = _concat(pieces, limits)
    lengths = [float(arc_length(p)[-1]) for p in pieces]
    s0 = -sum(lengths[: len(behind)])
    s_fine = arc_length(xy_fine) + s0
    spans, cursor = [], s0
    for lane_id, length in zip(all_lanes, lengths):
        spans.append((cursor, cursor + length, lane_id))
        cursor += length
    xy, tangent, curvature, limit, s_origin, end = _finish(xy_fine, s_fine, limit_fine, s0, s_fine[-1])
    stops = [(a, world.signal_group[i]) for a, _, i in spans if i in world.signal_group and a >= 0.0]
    path = Path(xy, tangent, curvature, limit, s_origin, s0, end, spans, stops, [], dead_end)
    path.crossings = crossing_spans(path.xy, path.s, crossings)
    return path


def blend_paths(
    current: Path,
    target: Path,
    s_from: float,
    length: float,
    crossings: Sequence[Polygon],
    events_from: Optional[float] = None,
) -> Path:
    """Leave `current` at arc length `s_from` and join `target` over `length` metres.

    Arc length is kept continuous at `s_from`, so a vehicle's position on the new path is unchanged.
    The target's lanes and stop lines count from `events_from` on (default: the blend's middle, where
    a lane change crosses into the target lane; a return to a lane counts them from `s_from`)."""
    u = s_from + np.linspace(0.0, length, max(3, int(math.ceil(length / PATH_SPACING)) + 1))
    source_xy, _ = current.sample(u)
    s_guess = np.full(len(u), target.nearest_s(source_xy[0])) + (u - u[0])
    s_target, _ = target.project(source_xy, s_guess)
    target_xy, _ = target.sample(s_target)
    weight = smoothstep5((u - s_from) / length)[:, None]
    blend = source_xy + weight * (target_xy - source_xy)
    # Samples within a millimetre of the blend's ends would make zero-length segments: leave them out.
    before = (current.s < s_from - 1e-3) & (current.s >= current.start)
    after = (target.s > s_target[-1] + 1e-3) & (target.s <= target.end)
    xy_fine = np.concatenate([current.xy[before], blend, target.xy[after]])
    limit_fine = np.concatenate(
        [current.speed_limit[before], np.minimum(_limits_at(current, u), _limits_at(target, s_target)), target.speed_limit[after]]
    )
    s_fine = arc_length(xy_fine)
    s_fine = s_fine - s_fine[int(before.sum())] + s_from
    xy, tangent, curvature, limit, s_origin, end = _finish(xy_fine, s_fine, limit_fine, s_fine[0], s_fine[-1])
    shift = float(s_fine[int(before.sum()) + len(blend) - 1] - s_target[-1])  # target arc length -> new
    middle = s_from + length / 2.0 if events_from is None else events_from
    spans = [(a, min(b, middle), lane) for a, b, lane in current.lane_spans if a < middle]
    spans += [(max(a + shift, middle), b + shift, lane) for a, b, lane in target.lane_spans if b + shift > middle]
    stops = [(s, g) for s, g in current.stops if s < s_from] + [(s + shift, g) for s, g in target.stops if s + shift >= middle]
    path = Path(xy, tangent, curvature, limit, s_origin, float(s_fine[0]), end, spans, stops, [], target.dead_end)
    path.crossings = crossing_spans(path.xy, path.s, crossings)
    return path


def offset_path(target: Path, s_at: float, lateral: np.ndarray) -> Path:
    """A path beside `target`, `lateral[k]` metres to its left at arc length s_at + k * PATH_SPACING
    (where a vehicle off its lane heads now; blending it into `target` is the return to the lane).
    Lanes and speed limits are the target's alongside."""
    u = s_at + PATH_SPACING * np.arange(len(lateral))
    xy, tangent = target.sample(u)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) / np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    xy_fine = xy + np.asarray(lateral)[:, None] * normal
    s_fine = s_at + arc_length(xy_fine)
    xy_s, tangents_s, curvature, limit, s_origin, end = _finish(xy_fine, s_fine, _limits_at(target, u), s_at, s_fine[-1])
    spans = [(max(a, s_at), b, lane) for a, b, lane in target.lane_spans if b > s_at]
    return Path(xy_s, tangents_s, curvature, limit, s_origin, s_at, end, spans)


def _limits_at(path: Path, s: np.ndarray) -> np.ndarray:
    f = np.clip((s - path.s_origin) / PATH_SPACING, 0, len(path.xy) - 1)
    return path.speed_limit[np.round(f).astype(np.int64)]
