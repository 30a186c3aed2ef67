"""Polylines (baseline paths and lane boundaries) as the devkit's PolylineMapObject.

Headings, nearest poses and curvature use the same estimators as the devkit's own map so planners and
metrics see identical numbers whichever map they run on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import List

import numpy as np
from nuplan.common.actor_state.state_representation import Point2D, StateSE2
from nuplan.common.maps.abstract_map_objects import PolylineMapObject
from nuplan.common.maps.nuplan_map.utils import estimate_curvature_along_path, extract_discrete_polyline
from shapely.geometry import LineString, Point


@dataclass(frozen=True)
class PolylineSettings:
    """Look-ahead distances of the devkit's NuPlanPolylineMapObject (same defaults)."""

    curvature_distance: float = 2.0  # [m] spacing of the 3 points of the curvature estimate
    heading_distance: float = 0.5  # [m] look-ahead used for the heading of a nearest pose
    # [m] longest step of `discrete_path`, as dense as nuPlan's baselines: the devkit's IDM agents drop
    # a path's last pose (`create_path_from_se2`) and fail on a recorded lane given by its two ends.
    discrete_spacing: float = 1.0


DEFAULT_POLYLINE_SETTINGS = PolylineSettings()


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline with every segment longer than `spacing` split evenly (shorter ones kept as they are)."""
    pieces = [points[:1]]
    for start, end in zip(points[:-1], points[1:]):
        parts = max(1, int(math.ceil(float(np.linalg.norm(end - start)) / spacing)))
        fractions = np.arange(1, parts + 1)[:, None] / parts
        pieces.append(start + fractions * (end - start))
    return np.concatenate(pieces)


def drop_repeated_points(points: np.ndarray) -> np.ndarray:
    """Consecutive duplicates removed: they give zero-length segments and undefined headings."""
    points = np.asarray(points, dtype=np.float64)[:, :2]
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9
    return points[keep]


class PolarisPolyline(PolylineMapObject):
    """A polyline of a synthetic map (at least two distinct points)."""

    def __init__(self, polyline_id: str, points: np.ndarray, settings: PolylineSettings = DEFAULT_POLYLINE_SETTINGS):
        super().__init__(polyline_id)
        cleaned = drop_repeated_points(points)
        if len(cleaned) < 2:
            raise ValueError(f"polyline {polyline_id!r} needs at least two distinct points, got {len(cleaned)}")
        self._points = cleaned
        self._linestring = LineString(cleaned)
        self._settings = settings

    @property
    def points(self) -> np.ndarray:
        """(K, 2) vertices in driving direction."""
        return self._points

    @property
    def linestring(self) -> LineString:
        return self._linestring

    @property
    def length(self) -> float:
        return float(self._linestring.length)

    @cached_property
    def discrete_path(self) -> List[StateSE2]:
        """Poses along the polyline, no farther apart than `discrete_spacing` (the vertices stay)."""
        dense = densify(self._points, self._settings.discrete_spacing)
        return list(extract_discrete_polyline(LineString(dense)))

    def get_nearest_arc_length_from_position(self, point: Point2D) -> float:
        return float(self._linestring.project(Point(point.x, point.y)))

    def get_nearest_pose_from_position(self, point: Point2D) -> StateSE2:
        arc_length = self.get_nearest_arc_length_from_position(point)
        here = self._linestring.interpolate(arc_length)
        ahead = self._linestring.interpolate(arc_length + self._settings.heading_distance)
        if here.equals(ahead):  # at the end: look backwards instead
            behind = self._linestring.interpolate(arc_length - self._settings.heading_distance)
            heading = math.atan2(here.y - behind.y, here.x - behind.x)
        else:
            heading = math.atan2(ahead.y - here.y, ahead.x - here.x)
        return StateSE2(here.x, here.y, heading)

    def get_curvature_at_arc_length(self, arc_length: float) -> float:
        clipped = min(max(float(arc_length), 0.0), self.length)
        return float(estimate_curvature_along_path(self._linestring, clipped, self._settings.curvature_distance))
