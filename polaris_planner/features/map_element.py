"""`MapElement`, one map polyline of a snapshot, and the checks every snapshot part shares.

Both the map index (which segments elements) and the snapshot (which holds them) import this module,
so that neither has to import the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from polaris_planner.contract import MapElementType


class SnapshotError(ValueError):
    """A snapshot is malformed; the message names the offending field."""


def checked_array(value, name: str, dtype, shape: Tuple[Optional[int], ...]) -> np.ndarray:
    """Coerce to `dtype` and check the rank and the fixed dimensions (None = any size)."""
    array = np.asarray(value, dtype=dtype)
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        expected = tuple("*" if s is None else s for s in shape)
        raise SnapshotError(f"{name}: expected shape {expected}, got {array.shape}")
    return array


@dataclass(eq=False)
class MapElement:
    """One map polyline. Lanes / lane connectors: centerline (K >= 2, driving direction);
    crosswalks: the outline ring (K >= 3, not closed). `roadblock_id` is the lane's roadblock
    (connector: its roadblock connector), None for crosswalks. `traffic_light_controlled` is carried
    for adapters and plots; the light STATE comes from `SceneSnapshot.traffic_lights`."""

    id: str
    element_type: MapElementType
    points: np.ndarray
    roadblock_id: Optional[str] = None
    speed_limit: Optional[float] = None  # m/s
    traffic_light_controlled: bool = False

    def __post_init__(self) -> None:
        self.id = str(self.id)  # devkit ids may be ints; lights and routes are matched as strings
        if self.roadblock_id is not None:
            self.roadblock_id = str(self.roadblock_id)
        self.element_type = MapElementType(self.element_type)
        self.points = checked_array(self.points, f"map element {self.id!r} points", np.float64, (None, 2))
        minimum = 3 if self.element_type == MapElementType.CROSSWALK else 2
        if self.points.shape[0] < minimum:
            raise SnapshotError(f"map element {self.id!r}: needs >= {minimum} points, got {self.points.shape[0]}")
        if not np.isfinite(self.points).all():
            raise SnapshotError(f"map element {self.id!r}: points are not finite")
        if self.speed_limit is not None and not (np.isfinite(self.speed_limit) and self.speed_limit >= 0):
            raise SnapshotError(f"map element {self.id!r}: speed limit must be finite and >= 0, got {self.speed_limit}")
