"""Map encoder: PointNet on lane points + PointNet on adjacent-point changes, fused by an MLP."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from polaris_planner.model.blocks import mlp
from polaris_planner.model.config import PolarisConfig
from polaris_planner.model.inputs import map_point_dim


class PointNet(nn.Module):
    """Per-point MLP, max-pool, concatenate the pooled feature to every point, MLP, max-pool.

    Pools only over valid points, so padded points within an element carry no signal: each invalid
    point is replaced by a copy of its element's first valid point before the (pointwise) MLPs, which
    leaves every max exactly the max over the valid points and needs no masking of the wide hidden
    features. Elements without any valid point give 0. The second MLP's first linear on
    [point, pooled] is split into a per-point and a per-element term (exact), which halves its cost.
    """

    def __init__(self, in_dim: int, point_dim: int, pool_dim: int, out_dim: int) -> None:
        super().__init__()
        self.first = nn.Sequential(
            nn.Linear(in_dim, point_dim), nn.LayerNorm(point_dim), nn.GELU(), nn.Linear(point_dim, pool_dim)
        )
        self.second = nn.Sequential(
            nn.Linear(2 * pool_dim, pool_dim), nn.LayerNorm(pool_dim), nn.GELU(), nn.Linear(pool_dim, out_dim)
        )
        self.pool_dim = pool_dim

    def forward(self, points: Tensor, valid: Tensor) -> Tensor:
        """points (E, P, C), valid (E, P) -> (E, out_dim)."""
        h = self.first(fill_invalid_with_first_valid(points, valid))
        pooled = h.amax(dim=1)
        fuse, norm = self.second[0], self.second[1]
        w_point, w_pooled = fuse.weight[:, : self.pool_dim], fuse.weight[:, self.pool_dim :]
        h = F.linear(h, w_point)
        h += F.linear(pooled, w_pooled, fuse.bias)[:, None, :]
        out = self.second[3](F.gelu(norm(h))).amax(dim=1)
        return torch.where(valid.any(dim=1, keepdim=True), out, 0.0)


def fill_invalid_with_first_valid(points: Tensor, valid: Tensor) -> Tensor:
    """(E, P, C): invalid points replaced by their element's first valid point (duplicates do not
    change a max)."""
    if bool(valid.all()):
        return points
    first = valid.to(torch.uint8).argmax(dim=1)  # index of the first True (0 where none)
    first_point = points[torch.arange(points.shape[0], device=points.device), first]
    return torch.where(valid[..., None], points, first_point[:, None, :])


class MapEncoder(nn.Module):
    """(B, M, P, C) point features (+ changes) and attributes -> (B, M, D) map tokens."""

    def __init__(self, config: PolarisConfig) -> None:
        super().__init__()
        d = config.hidden_dim
        in_dim = map_point_dim(config.coordinates)
        self.lane_embed = PointNet(in_dim, config.lane_point_dim, config.lane_pool_dim, d)
        self.lane_change = config.lane_change_embedding
        if self.lane_change:
            self.lane_change_embed = PointNet(in_dim, config.lane_point_dim, config.lane_pool_dim, d)
        self.fuse = mlp(2 * d if self.lane_change else d, d, d)
        self.type_embed = nn.Parameter(torch.empty(config.num_map_types, d))
        nn.init.normal_(self.type_embed, std=0.02)
        self.attributes = config.map_attributes
        if self.attributes:
            self.speed_limit_scale = config.speed_limit_scale
            self.on_route_embed = nn.Embedding(2, d)
            self.traffic_light_embed = nn.Embedding(config.num_traffic_light_states, d)
            self.speed_limit_embed = nn.Linear(2, d)

    def forward(
        self,
        points: Tensor,
        point_valid: Tensor,
        changes: Tensor | None,
        element_type: Tensor,
        on_route: Tensor,
        speed_limit: Tensor,
        has_speed_limit: Tensor,
        traffic_light: Tensor,
    ) -> Tensor:
        b, m, p, _ = points.shape
        feat = self.lane_embed(points.reshape(b * m, p, points.shape[-1]), point_valid.reshape(b * m, p))
        if self.lane_change:
            assert changes is not None
            change_valid = (point_valid[..., 1:] & point_valid[..., :-1]).reshape(b * m, p - 1)
            change_feat = self.lane_change_embed(changes.reshape(b * m, p - 1, changes.shape[-1]), change_valid)
            feat = torch.cat([feat, change_feat], dim=-1)
        x = self.fuse(feat).view(b, m, self.type_embed.shape[1]) + self.type_embed[element_type]
        if self.attributes:
            limit = torch.where(has_speed_limit, speed_limit / self.speed_limit_scale, 0.0)
            limit_input = torch.stack([limit, has_speed_limit.to(limit.dtype)], dim=-1)
            x = x + self.on_route_embed(on_route.long()) + self.traffic_light_embed(traffic_light)
            x = x + self.speed_limit_embed(limit_input)
        return x
