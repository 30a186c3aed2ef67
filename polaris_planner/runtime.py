"""Process settings for CPU inference: keep freed tensor memory for reuse.

PyTorch allocates CPU tensors straight from `malloc`. glibc hands large freed blocks back to the
operating system (blocks above its mmap threshold are unmapped; the top of the heap is trimmed), so
the next forward pass gets fresh pages and page-faults on every one of them. Measured on this project's
2-core machine: ~9,000 page faults per nuPlan-sized forward pass (ego + 32 agents, 80 map elements),
and 62-66 against 54-58 ms (min of 30) once freed memory is kept. Raising the two thresholds makes
glibc keep freed blocks in the heap, where the next pass reuses them: the process then holds its peak
working memory (~50 MB for one nuPlan-sized scene) instead of returning it between passes.

The setting is process-wide, so it is applied only where a process exists to run the network: the
planner's `initialize` (switch: `retain_freed_memory`), the benchmark scripts and the CLI.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

logger = logging.getLogger(__name__)

# glibc's mallopt parameter numbers (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

DEFAULT_RETAINED_BYTES = 1 << 30


def retain_freed_memory(limit_bytes: int = DEFAULT_RETAINED_BYTES) -> bool:
    """Ask glibc's malloc to keep up to `limit_bytes` of freed memory for reuse (serve allocations
    below that from the heap, and trim the heap only when more than that is free).

    Returns True when applied, False where the C library is not glibc (macOS, musl): there it is a
    no-op, logged at debug level, since it changes speed only, never results.
    """
    if limit_bytes <= 0:
        raise ValueError(f"limit_bytes must be > 0, got {limit_bytes}")
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        logger.debug("retain_freed_memory: no glibc mallopt in %r; allocator left as it is", name)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    limit = min(int(limit_bytes), 2**31 - 1)
    applied = bool(mallopt(_M_MMAP_THRESHOLD, limit)) and bool(mallopt(_M_TRIM_THRESHOLD, limit))
    if not applied:
        logger.debug("retain_freed_memory: mallopt refused a limit of %d bytes", limit)
    return applied
