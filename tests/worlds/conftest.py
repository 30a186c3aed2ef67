"""Generated scenarios shared by the world tests (generation is the slow part, so each is made once).

`unfiltered` gives a builder's attempt as built, before the checks and behaviour tests that
`generate_scenario` filters on: the checks and the per-type behaviour are tested on those, where a
regression in a builder shows instead of being filtered away.
"""

from __future__ import annotations

from typing import Dict, Tuple

import pytest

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


@pytest.fixture
def scenario_of():
    return generated
