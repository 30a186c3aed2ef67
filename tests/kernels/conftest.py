"""What the kernel tests share: the compiled ops (None where they could not be built) and the marker
that skips a test then."""

from __future__ import annotations

import pytest

from polaris_planner import kernels

OPS = kernels.cpu_kernels()
needs_kernels = pytest.mark.skipif(
    OPS is None, reason="the fused CPU kernels could not be built here (see the warning logged by polaris_planner.kernels)"
)
