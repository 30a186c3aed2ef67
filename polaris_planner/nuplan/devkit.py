"""Whether nuplan-devkit (and tuplan_garage) can be imported, checked without importing them.

Console scripts and tests call this first, so a missing devkit gives one clear message instead of a
traceback from deep inside an import.
"""

from __future__ import annotations

import importlib.util

DEVKIT_MISSING_MESSAGE = (
    "nuplan-devkit is not installed in this environment. Install it from its repository "
    "(https://github.com/motional/nuplan-devkit, see its installation guide; `pip install --no-deps -e .` "
    "in a clone), then the runtime versions known to work with it: `pip install 'polaris-planner[nuplan]'`. "
    "See docs/nuplan.md."
)


def devkit_available() -> bool:
    """True when the `nuplan` package can be found (it is not imported)."""
    return importlib.util.find_spec("nuplan") is not None


def tuplan_garage_available() -> bool:
    """True when tuplan_garage (PDM planners) can be found."""
    return importlib.util.find_spec("tuplan_garage") is not None
