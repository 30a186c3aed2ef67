"""Longitudinal control of simulated drivers: speed profiles along a path and the IDM+ command.

IDM+ takes the smaller of a free-road term (towards the desired speed) and one interaction term per
obstacle. Stop-type obstacles (lights, occupied crosswalks, lane ends) are handled as drivers do:
approached at speed and braked for with the constant deceleration that ends at the stop. Functions
take per-vehicle parameter arrays (`Drivers`) so that all vehicles are updated in one go.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from polaris_planner.time_sampling import DT
from polaris_planner.worlds.agents import VehicleAgent
from polaris_planner.worlds.config import DriverParams
from polaris_planner.worlds.paths import PATH_SPACING, Path

START_GAP = 2.0  # m of opening beyond the minimum gap before a stopped driver sets off
STOP_TRIGGER = 1.0  # m/s^2 of needed deceleration at which drivers start braking for a stop
STOP_CLOSE_DISTANCE = 2.0  # m (+ STOP_CLOSE_TIME s at the current speed) within which a stop always brakes
STOP_CLOSE_TIME = 1.5  # s
MERGE_GAIN = 0.8  # 1/s: speed tracking while lining up with a gap to change lanes
LIMIT_BEHIND = 2.0  # m behind the reference point over which speed limits apply
LIMIT_AHEAD = 2.0  # m beyond the front bumper over which speed limits apply
CURVE_REACH = 3.0  # m either side over which curvature bounds apply


@dataclass
class Drivers:
    """Per-vehicle controller parameters as arrays (vehicle i = row i)."""

    max_accel: np.ndarray
    comfort_decel: np.ndarray
    max_decel: np.ndarray
    headway: np.ndarray
    min_gap: np.ndarray
    stop_gap: np.ndarray
    exponent: np.ndarray
    jerk: np.ndarray
    overspeed_gain: np.ndarray
    yellow_decel: np.ndarray

    @classmethod
    def of(cls, vehicles: Sequence[VehicleAgent]) -> "Drivers":
        params = [v.driver for v in vehicles]

        def column(name: str) -> np.ndarray:
            return np.array([getattr(p, name) for p in params], dtype=np.float64)

        return cls(
            max_accel=column("max_accel"),
            comfort_decel=column("comfort_decel"),
            max_decel=column("max_decel"),
            headway=column("time_headway"),
            min_gap=column("min_gap"),
            stop_gap=column("stop_gap"),
            exponent=column("exponent"),
            jerk=column("max_jerk"),
            overspeed_gain=column("overspeed_gain"),
            yellow_decel=column("yellow_decel"),
        )


def speed_profile(path: Path, driver: DriverParams, front: float) -> np.ndarray:
    """Highest speed per path sample that respects the speed limit under the whole vehicle, the
    curve bounds (lateral acceleration, yaw rate, yaw acceleration) and the deceleration needed to
    reach every later bound. The parts that depend only on the path and the curve bounds are cached
    on the path (vehicles share paths)."""
    ahead = int(math.ceil((front + LIMIT_AHEAD) / PATH_SPACING))
    key = ("limit", ahead)
    if key not in path.cache:
        back = int(math.ceil(LIMIT_BEHIND / PATH_SPACING))
        limits = np.pad(path.speed_limit, (back, ahead), mode="edge")
        path.cache[key] = sliding_window_view(limits, back + ahead + 1).min(axis=1)
    curve_key = ("curve", driver.lat_accel, driver.yaw_rate, driver.yaw_accel)
    if curve_key not in path.cache:
        reach = int(math.ceil(CURVE_REACH / PATH_SPACING))
        kappa = sliding_window_view(np.pad(np.abs(path.curvature), reach, mode="edge"), 2 * reach + 1).max(axis=1)
        dkappa = np.abs(np.gradient(path.curvature)) / PATH_SPACING
        dkappa = sliding_window_view(np.pad(dkappa, reach, mode="edge"), 2 * reach + 1).max(axis=1)
        with np.errstate(divide="ignore"):
            path.cache[curve_key] = np.minimum.reduce(
                [np.sqrt(driver.lat_accel / kappa), driver.yaw_rate / kappa, np.sqrt(driver.yaw_accel / dkappa)]
            )
    bound = np.minimum(path.cache[key] * driver.speed_factor, path.cache[curve_key])
    s = path.s
    reachable = bound**2 + 2.0 * driver.profile_decel * s
    backward = np.minimum.accumulate(reachable[::-1])[::-1] - 2.0 * driver.profile_decel * s
    return np.sqrt(np.maximum(backward, 0.0))


def command(
    d: Drivers,
    v: np.ndarray,
    a: np.ndarray,
    pair_vehicle: np.ndarray,
    pair_gap: np.ndarray,
    pair_speed: np.ndarray,
    stop_gaps: np.ndarray,
    desired: np.ndarray,
    merge_speed: np.ndarray,
) -> np.ndarray:
    """IDM+ acceleration per vehicle.

    pair_*: one entry per (vehicle, obstacle) with the gap to it and its speed along the vehicle's
    path; stop_gaps (N, K): gaps to stop-type obstacles (inf: none); desired: the desired speed;
    merge_speed: speed to hold while waiting for a gap to change lanes (inf: none)."""
    n = len(v)
    k = pair_vehicle
    sqrt_ab = np.sqrt(d.max_accel * d.comfort_decel)
    vk = v[k]
    s_star = d.min_gap[k] + np.maximum(0.0, vk * d.headway[k] + vk * (vk - pair_speed) / (2 * sqrt_ab[k]))
    pair_term = d.max_accel[k] * (1.0 - (s_star / np.maximum(pair_gap, 0.05)) ** 2)
    a_int = np.full(n, np.inf)
    np.minimum.at(a_int, k, pair_term)
    # Stops are braked for with the constant deceleration that ends at them once that exceeds
    # STOP_TRIGGER (as drivers do at lights), or from close by whatever it is (no creeping over a line).
    room = np.maximum(stop_gaps - d.stop_gap[:, None], 0.05)
    needed = (v * v)[:, None] / (2.0 * room)
    close = room < STOP_CLOSE_DISTANCE + STOP_CLOSE_TIME * v[:, None]
    a_int = np.minimum(a_int, np.where((needed > STOP_TRIGGER) | close, -needed, np.inf).min(axis=1))
    v0 = np.maximum(desired, 0.05)
    a_free = np.where(v <= v0, d.max_accel * (1.0 - (v / v0) ** d.exponent), -d.overspeed_gain * (v - v0))
    a_merge = np.clip(MERGE_GAIN * (merge_speed - v), -0.7 * d.comfort_decel, d.max_accel)
    out = np.maximum(np.minimum(np.minimum(a_free, a_int), a_merge), -d.max_decel)
    # From standstill, a driver only sets off once the way ahead has opened by START_GAP metres
    # beyond its minimum gap (no creeping up to stop lines, queues start with a delay).
    excess = np.full(n, np.inf)
    np.minimum.at(excess, k, pair_gap - d.min_gap[k])
    excess = np.minimum(excess, (stop_gaps - d.stop_gap[:, None]).min(axis=1))
    out = np.where((v < 0.05) & (excess < START_GAP), np.minimum(out, 0.0), out)
    # Jerk-limited drivers (the ego) brake no harder than they can release by the time they stand
    # still (sqrt(2 J v) in continuous time; half of that squared leaves room for the 0.1 s steps),
    # so that a stop ends without a jolt; traffic (jerk effectively unlimited) just stops.
    out = np.maximum(out, -np.sqrt(d.jerk * v))
    return np.minimum(np.maximum(out, a - d.jerk * DT), a + d.jerk * DT)


def safe_speed(d: Drivers, k: np.ndarray, gap: np.ndarray, other: np.ndarray, s0: np.ndarray) -> np.ndarray:
    """Highest speed at which IDM's interaction term (vehicles k, obstacles at `gap` moving at
    `other`) asks for no more than the comfortable deceleration."""
    inv = 1.0 / (2.0 * np.sqrt(d.max_accel[k] * d.comfort_decel[k]))
    reach = np.where(np.isfinite(gap), gap, 1e6) * np.sqrt(1.0 + d.comfort_decel[k] / d.max_accel[k])
    b = d.headway[k] - other * inv
    c = s0 - reach
    root = (-b + np.sqrt(np.maximum(b * b - 4 * inv * c, 0.0))) / (2 * inv)
    return np.where(c >= 0, 0.0, np.maximum(root, 0.0))
