"""Contract batch (ego-frame Cartesian) -> the network's input features, polar or Cartesian.

The network reads nothing but a `PolarisBatch`; this module is the one place where its fields become
features, so the Cartesian ablation reads the very same data through the same masks. Values at
invalid steps or points are zeroed here, so padding values in the batch never reach the network.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from torch import Tensor

from polaris_planner.contract import PolarisBatch, PolarisSample, TrafficLightState, collate
from polaris_planner.geometry.polar import (
    cartesian_to_polar,
    heading_to_unit,
    polar_unit_features,
    relative_edges,
    relative_edges_cartesian,
)
from polaris_planner.model.config import Coordinates


def agent_step_dim(coordinates: Coordinates, motion_change: bool) -> int:
    """Width of one history step's feature: per vector 3 (polar r, cos, sin) or 2 (x, y), plus valid."""
    per_vector = 3 if coordinates == "polar" else 2
    return per_vector * (3 if motion_change else 1) + 1


def map_point_dim(coordinates: Coordinates) -> int:
    """Width of one lane point's (or lane-change step's) feature, valid flag included."""
    return (3 if coordinates == "polar" else 2) + 1


def token_position_dim(coordinates: Coordinates) -> int:
    """Width of a token's keypoint feature: position (3 polar / 2 Cartesian) + heading cos, sin."""
    return (3 if coordinates == "polar" else 2) + 2


def relation_dim(relation_coordinates: Coordinates) -> int:
    """Width of a pair's relative-edge input."""
    return 5 if relation_coordinates == "polar" else 4


def _vector_features(vectors: Tensor, coordinates: Coordinates) -> Tensor:
    return polar_unit_features(vectors) if coordinates == "polar" else vectors


def agent_step_features(batch: PolarisBatch, coordinates: Coordinates, motion_change: bool) -> Tensor:
    """(B, A, T, C) per-step motion states of every agent history.

    Position relative to the agent's keypoint (its last observed position), velocity (from the
    contract's measured velocities) and velocity change between consecutive valid steps, each as a
    polar (r, cos, sin) or Cartesian vector, then the valid flag.
    """
    valid = batch.agent_history_valid
    mask = valid[..., None]
    rel = torch.where(mask, batch.agent_history_xy - batch.agent_keypoint_xy[:, :, None, :], 0.0)
    parts = [_vector_features(rel, coordinates)]
    if motion_change:
        velocity = torch.where(mask, batch.agent_history_velocity, 0.0)
        change = torch.zeros_like(velocity)
        both = valid[..., 1:] & valid[..., :-1]
        change[..., 1:, :] = torch.where(both[..., None], velocity[..., 1:, :] - velocity[..., :-1, :], 0.0)
        parts += [_vector_features(velocity, coordinates), _vector_features(change, coordinates)]
    parts.append(valid[..., None].to(rel.dtype))
    return torch.cat(parts, dim=-1)


def map_point_features(batch: PolarisBatch, coordinates: Coordinates) -> Tensor:
    """(B, M, P, C) map polyline points in the scene frame: polar (r, cos, sin) or (x, y), then valid."""
    valid = batch.map_points_valid
    xy = torch.where(valid[..., None], batch.map_points_xy, 0.0)
    return torch.cat([_vector_features(xy, coordinates), valid[..., None].to(xy.dtype)], dim=-1)


def map_change_features(batch: PolarisBatch, coordinates: Coordinates) -> Tensor:
    """(B, M, P-1, C) the lane-change input: differences of adjacent points, then valid.

    Polar: (dr, cos dtheta, sin dtheta) of the points' polar coordinates about the scene origin (the
    paper's form; a radial/angular change, not the polar form of the Cartesian step). Cartesian: (dx, dy).
    """
    valid = batch.map_points_valid[..., 1:] & batch.map_points_valid[..., :-1]
    xy = batch.map_points_xy
    if coordinates == "polar":
        polar = cartesian_to_polar(xy)
        dr = polar[..., 1:, 0] - polar[..., :-1, 0]
        dtheta = polar[..., 1:, 1] - polar[..., :-1, 1]
        change = torch.stack([dr, torch.cos(dtheta), torch.sin(dtheta)], dim=-1)
    else:
        change = xy[..., 1:, :] - xy[..., :-1, :]
    change = torch.where(valid[..., None], change, 0.0)
    return torch.cat([change, valid[..., None].to(change.dtype)], dim=-1)


def route_light_ahead(batch: PolarisBatch) -> tuple[Tensor, Tensor]:
    """The light that governs the ego's route: (B,) state and (B, 2) entry point of the nearest map
    element that is on the route, has a known light state and whose entry (first valid point: where a
    connector leaves its stop line) lies ahead of the ego (x > 0). State UNKNOWN and entry (0, 0) where
    there is none. Lights are per connector, so every segment of one carries its state; the nearest
    entry ahead is the next stop line, or the connector segment ahead while crossing.
    """
    rows = torch.arange(batch.map_valid.shape[0], device=batch.map_valid.device)
    if batch.map_valid.shape[1] == 0:  # no map element at all (a map without lanes nearby)
        return torch.full_like(rows, int(TrafficLightState.UNKNOWN)), batch.map_points_xy.new_zeros(rows.shape[0], 2)
    first = batch.map_points_valid.to(torch.uint8).argmax(dim=-1)  # (B, M): index of the first valid point
    entry = torch.gather(batch.map_points_xy, 2, first[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
    has_point = batch.map_points_valid.any(dim=-1)
    state = batch.map_traffic_light.long()
    candidate = (batch.map_valid & has_point & batch.map_on_route & (state != int(TrafficLightState.UNKNOWN))
                 & (entry[..., 0] > 0.0))
    distance = torch.where(candidate, entry.norm(dim=-1), torch.inf)
    nearest = distance.argmin(dim=-1)  # (B,)
    found = candidate.any(dim=-1)
    chosen_state = torch.where(found, state[rows, nearest], int(TrafficLightState.UNKNOWN))
    chosen_entry = torch.where(found[:, None], entry[rows, nearest], 0.0)
    return chosen_state, chosen_entry


def standing_route_light(sample: PolarisSample, standing_speed: float) -> Optional[TrafficLightState]:
    """The route light (`route_light_ahead`) of one sample whose ego stands (current speed below
    `standing_speed`), UNKNOWN where none governs its route; None while the ego moves."""
    if float(np.linalg.norm(sample.agent_history_velocity[0, -1])) >= standing_speed:
        return None
    state, _ = route_light_ahead(collate([sample]))
    return TrafficLightState(int(state[0]))


def route_light_features(batch: PolarisBatch, num_states: int, distance_scale: float) -> Tensor:
    """(B, num_states + 2) input of the route-light query: one-hot state of `route_light_ahead` (the
    UNKNOWN column: no light governs the route) and its entry point's (x, y) / `distance_scale`."""
    state, entry = route_light_ahead(batch)
    one_hot = torch.nn.functional.one_hot(state, num_states).to(entry.dtype)
    return torch.cat([one_hot, entry / distance_scale], dim=-1)


def route_light_dim(num_states: int) -> int:
    return num_states + 2


@dataclass
class TokenGeometry:
    """Keypoints and headings of the scene tokens (agents first, then map elements) and their mask."""

    xy: Tensor  # (B, N, 2)
    polar: Tensor  # (B, N, 2) (r, theta)
    heading: Tensor  # (B, N)
    valid: Tensor  # (B, N) bool

    @classmethod
    def from_batch(cls, batch: PolarisBatch) -> "TokenGeometry":
        xy = torch.cat([batch.agent_keypoint_xy, batch.map_keypoint_xy], dim=1)
        heading = torch.cat([batch.agent_keypoint_heading, batch.map_keypoint_heading], dim=1)
        valid = torch.cat([batch.agent_valid, batch.map_valid], dim=1)
        xy = torch.where(valid[..., None], xy, 0.0)
        heading = torch.where(valid, heading, 0.0)
        return cls(xy=xy, polar=cartesian_to_polar(xy), heading=heading, valid=valid)

    def position_features(self, coordinates: Coordinates) -> Tensor:
        """(B, N, C) per-token keypoint input: (r, cos, sin) or (x, y), then heading (cos, sin)."""
        return torch.cat([_vector_features(self.xy, coordinates), heading_to_unit(self.heading)], dim=-1)


def pair_edges(relation_coordinates: Coordinates, query: TokenGeometry, key: TokenGeometry) -> Tensor:
    """(B, Q, N, E) relative-edge inputs from each query keypoint to every scene token."""
    if relation_coordinates == "polar":
        return relative_edges(query.polar, query.heading, key.polar, key.heading)
    return relative_edges_cartesian(query.xy, query.heading, key.xy, key.heading)
