"""Reuse one `SnapshotMap` across closed-loop steps while the ego stays near where it was fetched.

Front doors whose map arrives as "objects near a point" (nuPlan's `get_proximal_map_objects`) would
otherwise convert the map and rebuild its index every step, which costs more than the features. A
window fetched with radius `map_radius + refresh_distance` around a centre contains every element
within `map_radius` of any ego position up to `refresh_distance` from that centre, so it stays exact
until the ego has moved that far.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import numpy as np

from polaris_planner.features.map_element import MapElement
from polaris_planner.features.snapshot import SnapshotMap

# fetch(centre_xy (2,), radius) -> every map element touching the disc
MapFetcher = Callable[[np.ndarray, float], Sequence[MapElement]]


class MapWindow:
    """A `SnapshotMap` refreshed only when the ego leaves the disc it is valid for."""

    def __init__(self, fetch: MapFetcher, map_radius: float, refresh_distance: float = 50.0) -> None:
        if not map_radius > 0 or not refresh_distance >= 0:
            raise ValueError(f"map_radius must be > 0 and refresh_distance >= 0, got {map_radius}, {refresh_distance}")
        self.fetch = fetch
        self.map_radius = float(map_radius)
        self.refresh_distance = float(refresh_distance)
        self.fetch_radius = self.map_radius + self.refresh_distance
        self.centre: Optional[np.ndarray] = None
        self.map: Optional[SnapshotMap] = None
        self.fetch_count = 0

    def get(self, ego_xy: np.ndarray) -> SnapshotMap:
        """The map to use with an ego at `ego_xy` (global)."""
        ego_xy = np.asarray(ego_xy, dtype=np.float64)[:2]
        if self.map is None or np.hypot(*(ego_xy - self.centre)) > self.refresh_distance:
            self.map = SnapshotMap(self.fetch(ego_xy.copy(), self.fetch_radius))
            self.centre = ego_xy.copy()
            self.fetch_count += 1
        return self.map
