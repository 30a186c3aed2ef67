"""`retain_freed_memory`: freed tensor memory is kept for reuse instead of being page-faulted afresh."""

from __future__ import annotations

import ctypes.util
import subprocess
import sys
import textwrap

import pytest

from polaris_planner.runtime import retain_freed_memory

_GLIBC = sys.platform.startswith("linux") and ctypes.util.find_library("c") is not None

# Repeated work on three 40 MB temporaries: above glibc's largest dynamic mmap threshold (32 MB), so by
# default each one is a fresh mapping whose pages all fault in. Prints the page faults of 10
# repetitions after a warm-up.
_PROBE = textwrap.dedent(
    """
    import resource, sys, torch
    from polaris_planner.runtime import retain_freed_memory
    if sys.argv[1] == "retain":
        assert retain_freed_memory()
    def work():
        a = torch.ones(10 << 20)
        b = a * 2.0
        return float((b + a).sum())
    for _ in range(3):
        work()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        work()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    """
)


def _faults(mode: str) -> int:
    done = subprocess.run([sys.executable, "-c", _PROBE, mode], check=True, capture_output=True, text=True)
    return int(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not _GLIBC, reason="mallopt thresholds are a glibc (Linux) feature")
def test_retained_memory_is_reused_without_page_faults() -> None:
    default, retained = _faults("default"), _faults("retain")
    pages_per_temporary = 40 * 1024 * 1024 // 4096
    assert default >= 0.9 * 10 * 3 * pages_per_temporary  # handed back and faulted in again, every time
    assert retained < default / 4  # freed blocks are reused


def test_limit_must_be_positive() -> None:
    with pytest.raises(ValueError, match="limit_bytes"):
        retain_freed_memory(0)
