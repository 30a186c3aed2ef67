"""Suite-wide settings: Hypothesis runs derandomized on CI and prints how to reproduce a failure elsewhere."""

from __future__ import annotations

import os

from hypothesis import settings

TRUTHY = ("1", "true", "yes", "on")
# Both start from Hypothesis' own defaults, whichever profile was loaded before (this module may run twice).
BASE = settings.get_profile("default")
# CI: the same examples every run (a red build is reproducible, never a lucky draw), nothing stored.
settings.register_profile("ci", BASE, derandomize=True, database=None, print_blob=True)
# Elsewhere: random examples, and a failure prints the blob that replays it (@reproduce_failure).
settings.register_profile("dev", BASE, derandomize=False, print_blob=True)


def hypothesis_profile(environ=os.environ) -> str:
    """HYPOTHESIS_PROFILE when set, else "ci" where the CI variable is truthy, else "dev"."""
    if environ.get("HYPOTHESIS_PROFILE"):
        return environ["HYPOTHESIS_PROFILE"]
    return "ci" if environ.get("CI", "").strip().lower() in TRUTHY else "dev"


settings.load_profile(hypothesis_profile())
