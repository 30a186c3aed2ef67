"""What the mode scorer reads, in the ego frame (the current rear axle): the simulated ego futures, the
other agents' boxes over the same steps, the lanes the network saw, and the drivable area.

Built from the network's own input contract and outputs, so the scorer judges each mode against the
scene the network planned in; only the drivable area comes from elsewhere (the map's polygons).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from polaris_planner.contract import AgentType, MapElementType, PolarisSample
from polaris_planner.geometry.paths import PathHeadingConfig, path_headings


@dataclass(frozen=True)
class EgoRollouts:
    """K simulated ego futures: rear-axle states (K, S) `dt` apart, state 0 the current one."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray  # longitudinal, m/s
    acceleration: np.ndarray  # longitudinal, m/s^2
    yaw_rate: np.ndarray  # rad/s
    dt: float

    @property
    def steps(self) -> int:
        return self.x.shape[1]


@dataclass(frozen=True)
class EgoShape:
    """The ego's box relative to its rear axle."""

    length: float
    width: float
    rear_axle_to_center: float


@dataclass(frozen=True)
class AgentBoxes:
    """N other agents' boxes over the rollouts' S steps."""

    xy: np.ndarray  # (N, S, 2) centres
    heading: np.ndarray  # (N, S)
    length: np.ndarray  # (N,)
    width: np.ndarray  # (N,)
    static_object: np.ndarray  # (N,) bool: a collision with it costs half (nuPlan's static-object rule)

    @property
    def count(self) -> int:
        return self.xy.shape[0]


@dataclass(frozen=True)
class LanePoints:
    """The lanes and lane connectors of the network's input as points with a travel direction."""

    xy: np.ndarray  # (Q, 2)
    direction: np.ndarray  # (Q, 2) unit vectors
    speed_limit: np.ndarray  # (Q,) m/s, inf where the lane has none
    on_route: np.ndarray  # (Q,) bool


class DrivableArea:
    """Drivable geometry in some frame (e.g. global) and the ego frame's pose in it, so one prepared
    geometry serves every step while the map is unchanged."""

    def __init__(self, geometry: BaseGeometry, origin: np.ndarray) -> None:
        self.geometry = geometry
        shapely.prepare(geometry)
        self.origin = np.asarray(origin, dtype=np.float64)

    def outside_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of ego-frame points (..., 2) outside the area, 0 inside."""
        x0, y0, h = self.origin
        c, s = np.cos(h), np.sin(h)
        flat = points.reshape(-1, 2)
        gx, gy = x0 + c * flat[:, 0] - s * flat[:, 1], y0 + s * flat[:, 0] + c * flat[:, 1]
        distance = np.zeros(len(flat))
        outside = ~shapely.contains_xy(self.geometry, gx, gy)
        if outside.any():
            distance[outside] = shapely.distance(self.geometry, shapely.points(gx[outside], gy[outside]))
        return distance.reshape(points.shape[:-1])


def lane_points(sample: PolarisSample) -> LanePoints:
    """Every valid point of the sample's lanes and connectors, with the direction of its polyline."""
    lanes = sample.map_type != int(MapElementType.CROSSWALK)
    xy, valid = sample.map_points_xy[lanes].astype(np.float64), sample.map_points_valid[lanes]
    ahead = np.concatenate([xy[:, 1:], xy[:, -1:]], axis=1)
    behind = np.concatenate([xy[:, :1], xy[:, :-1]], axis=1)
    ahead_valid = np.concatenate([valid[:, 1:], np.zeros_like(valid[:, :1])], axis=1)
    behind_valid = np.concatenate([np.zeros_like(valid[:, :1]), valid[:, :-1]], axis=1)
    chord = np.where(ahead_valid[..., None], ahead, xy) - np.where(behind_valid[..., None], behind, xy)
    norm = np.linalg.norm(chord, axis=-1)
    keep = valid & (norm > 1e-6)
    limit = np.where(sample.map_has_speed_limit[lanes], sample.map_speed_limit[lanes], np.inf).astype(np.float64)
    element = np.broadcast_to(np.arange(len(xy))[:, None], valid.shape)[keep]
    return LanePoints(
        xy=xy[keep], direction=chord[keep] / norm[keep][:, None],
        speed_limit=limit[element], on_route=sample.map_on_route[lanes][element].astype(bool),
    )


def agent_boxes(sample: PolarisSample, predicted_xy: Optional[np.ndarray], steps: int, dt: float,
                headings: PathHeadingConfig = PathHeadingConfig(min_span_m=0.5)) -> AgentBoxes:
    """The sample's other agents seen now, over `steps` states `dt` apart (state 0: now).

    `predicted_xy` (A, F, 2): the network's agent futures, contract rows (row 0, the ego, is skipped),
    `dt` apart; headings follow the predicted path. `None`: constant velocity and heading. Static objects
    stand still either way.
    """
    current_valid = sample.agent_valid & sample.agent_history_valid[:, -1]
    rows = np.flatnonzero(current_valid[1:]) + 1
    now = sample.agent_history_xy[rows, -1].astype(np.float64)
    heading_now = sample.agent_history_heading[rows, -1].astype(np.float64)
    static = sample.agent_type[rows] == int(AgentType.OTHER)
    times = np.arange(1, steps) * dt
    if predicted_xy is None:
        velocity = sample.agent_history_velocity[rows, -1].astype(np.float64)
        future = now[:, None] + velocity[:, None] * times[None, :, None]
        future_heading = np.repeat(heading_now[:, None], steps - 1, axis=1)
    else:
        future = np.asarray(predicted_xy, dtype=np.float64)[rows, : steps - 1]
        if future.shape[1] < steps - 1:
            raise ValueError(f"agent predictions have {future.shape[1]} steps, scoring needs {steps - 1}")
        future_heading = np.stack([path_headings(f - n, h, headings) for f, n, h in zip(future, now, heading_now)]) \
            if len(rows) else np.zeros((0, steps - 1))
    future = np.where(static[:, None, None], now[:, None], future)
    future_heading = np.where(static[:, None], heading_now[:, None], future_heading)
    size = sample.agent_size[rows].astype(np.float64)
    return AgentBoxes(
        xy=np.concatenate([now[:, None], future], axis=1),
        heading=np.concatenate([heading_now[:, None], future_heading], axis=1),
        length=size[:, 0], width=size[:, 1], static_object=static,
    )
