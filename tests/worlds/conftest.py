"""Generated scenarios shared by the world tests (generation is the slow part, so each is made once).

`unfiltered` gives a builder's attempt as built, before the checks and behaviour tests that
`generate_scenario` filters on: the checks and the per-type behaviour are tested on those, where a
regression in a builder shows instead of being filtered away.
"""

from __future__ import annotations

import hashlib
from typing import Dict, List, Tuple

import numpy as np

from polaris_planner.scene.schema import Scenario
from polaris_planner.worlds import generate_scenario
from polaris_planner.worlds.generator import attempt_scenario

SEEDS = (0, 1)  # every type is sanity-checked on these seeds; behaviour tests use the first

_CACHE: Dict[Tuple[str, int], Scenario] = {}
_RAW: Dict[Tuple[str, int, int], Scenario] = {}


def generated(scenario_type: str, seed: int) -> Scenario:
    """The scenario of a type and seed, generated once per test session."""
    key = (scenario_type, seed)
    if key not in _CACHE:
        _CACHE[key] = generate_scenario(scenario_type, seed)
    return _CACHE[key]


def unfiltered(scenario_type: str, seed: int, attempt: int = 0) -> Scenario:
    """The builder's `attempt`-th scenario of a type and seed, unchecked, built once per test session."""
    key = (scenario_type, seed, attempt)
    if key not in _RAW:
        _RAW[key] = attempt_scenario(scenario_type, seed, attempt)
    return _RAW[key]


def _float_arrays(scenario: Scenario) -> List[np.ndarray]:
    arrays = [scenario.ego.pose, scenario.ego.velocity, scenario.ego.acceleration, scenario.tracks.pose,
              scenario.tracks.velocity, scenario.tracks.size, scenario.mission_goal]
    for lane in scenario.map.lanes:
        arrays += [lane.centerline, lane.left_boundary, lane.right_boundary, np.array([lane.speed_limit or -1.0])]
    for layer in (scenario.map.roadblocks, scenario.map.drivable_areas, scenario.map.crosswalks, scenario.map.stop_lines):
        arrays += [item.polygon for item in layer]
    return [np.asarray(array, dtype=np.float64) for array in arrays]


def world_fingerprint(scenario: Scenario) -> Tuple[str, Tuple[float, ...]]:
    """What generated worlds are compared by across machines: a digest of every exact part (times,
    masks, types, light states, ids, links, array shapes and NaN positions) and four projections of
    every float. Floats differ by an ulp between numpy builds (1.5e-11 m at 1e5 m coordinates between
    numpy 1.26 and 2.4, ~1e-9 in the projections), so `same_world` compares those to 1e-6: a change of
    the worlds by more than ~1e-5 m anywhere moves them by more."""
    hasher = hashlib.sha256()
    for array in (scenario.timestamps_us, scenario.tracks.valid, scenario.tracks.types, scenario.traffic_lights.status):
        hasher.update(np.ascontiguousarray(array).tobytes())
    floats = _float_arrays(scenario)
    for array in floats:
        hasher.update(repr(array.shape).encode() + np.isnan(array).tobytes())
    hasher.update(repr([(lane.id, lane.predecessors, lane.successors, lane.left_neighbor, lane.right_neighbor,
                         lane.roadblock_id, lane.is_connector) for lane in scenario.map.lanes]).encode())
    hasher.update(repr((scenario.route_roadblock_ids, scenario.tracks.track_ids, scenario.traffic_lights.lane_ids)).encode())
    values = np.nan_to_num(np.concatenate([array.ravel() for array in floats]))
    index = np.arange(len(values))
    projections = [float(np.abs(values).sum())] + [float((values * np.cos(0.37 * k * index + k)).sum()) for k in (1, 2, 3)]
    return hasher.hexdigest()[:16], tuple(projections)


def same_world(scenario: Scenario, reference: Tuple[str, Tuple[float, ...]]) -> bool:
    digest, projections = world_fingerprint(scenario)
    return digest == reference[0] and bool(np.allclose(projections, reference[1], rtol=0.0, atol=1e-6))
