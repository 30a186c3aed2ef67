"""Pedestrians walking their waypoints, vectorised; crossing ones wait at the kerb until allowed.

Whether a pedestrian may step out is the simulation's call (it knows the traffic); this module only
keeps positions, directions and the kerb logic.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from polaris_planner.time_sampling import DT
from polaris_planner.worlds.agents import Pedestrian

MayCross = Callable[[Pedestrian, float], bool]  # (pedestrian, seconds its crossing takes) -> allowed


class Crowd:
    """All pedestrians of a scenario. Waypoint polylines are padded to a common length (repeating the
    last point) so that one step moves everybody at once."""

    def __init__(self, pedestrians: Sequence[Pedestrian]) -> None:
        self.members = list(pedestrians)
        count = len(self.members)
        width = max((len(p.waypoints) for p in self.members), default=2)
        self.points = np.zeros((count, width, 2))
        self.cum = np.zeros((count, width))  # metres along the waypoints at each of them
        for k, ped in enumerate(self.members):
            w = len(ped.waypoints)
            self.points[k, :w], self.points[k, w:] = ped.waypoints, ped.waypoints[-1]
            cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ped.waypoints, axis=0), axis=1))])
            self.cum[k, :w], self.cum[k, w:] = cum, cum[-1]
        self.progress = np.zeros(count)
        self.speed = np.array([p.speed for p in self.members])
        self.xy = self.points[:, 0].copy()
        self.velocity = np.zeros((count, 2))
        first_leg = self.points[:, 1] - self.points[:, 0]
        self.direction = first_leg / np.maximum(np.hypot(first_leg[:, 0], first_leg[:, 1]), 1e-9)[:, None]
        self.half_length = np.array([p.length / 2 for p in self.members])
        self.half_width = np.array([p.width / 2 for p in self.members])
        crossers = [k for k, p in enumerate(self.members) if p.crossing is not None]
        self.crossers = np.array(crossers, dtype=np.int64)
        self.kerb = np.array([self.cum[k, self.members[k].crossing_segment] for k in crossers])
        self.far_kerb = np.array([self.cum[k, self.members[k].crossing_segment + 1] for k in crossers])

    def __len__(self) -> int:
        return len(self.members)

    def on_crossing(self) -> np.ndarray:
        """(P,) pedestrians between the kerbs of their crossing (waiting at the kerb is not on it)."""
        on = np.zeros(len(self), dtype=bool)
        progress = self.progress[self.crossers]
        on[self.crossers] = (progress > self.kerb + 1e-6) & (progress < self.far_kerb)
        return on

    def step(self, may_cross: MayCross) -> None:
        """Walk one step; those about to step off the kerb (or waiting there) ask `may_cross` first."""
        if len(self) == 0:
            return
        step = self.speed * DT
        ahead = self.progress[self.crossers]
        asking = (ahead + step[self.crossers] >= self.kerb) & (ahead <= self.kerb + 1e-9)
        for k, kerb, far in zip(self.crossers[asking], self.kerb[asking], self.far_kerb[asking]):
            ped = self.members[k]
            if not may_cross(ped, (far - kerb) / ped.speed):
                step[k] = max(0.0, kerb - self.progress[k])
        new = np.minimum(self.progress + step, self.cum[:, -1])
        seg = np.minimum(np.maximum((self.cum <= new[:, None]).sum(axis=1) - 1, 0), self.cum.shape[1] - 2)
        rows = np.arange(len(new))
        start, end = self.cum[rows, seg], self.cum[rows, seg + 1]
        w = ((new - start) / np.maximum(end - start, 1e-9))[:, None]
        xy = self.points[rows, seg] * (1 - w) + self.points[rows, seg + 1] * w
        self.velocity = (xy - self.xy) / DT
        speed = np.hypot(self.velocity[:, 0], self.velocity[:, 1])
        walking = speed > 1e-6
        self.direction[walking] = self.velocity[walking] / speed[walking, None]  # standing keeps the last
        self.xy = xy
        self.progress = new
