"""core/malloc.py: with keep_freed_memory, a large block freed and allocated again reuses its pages."""
from __future__ import annotations

import platform
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# Page faults of touching a 200 MB block after a block of that size was freed, in a fresh process (the
# setting is process-wide, so each case gets its own).
_PROBE = textwrap.dedent("""
    import resource, sys
    import numpy as np
    sys.path.insert(0, {root!r})
    if sys.argv[1] == "keep":
        from poseprobe_ros.core.malloc import keep_freed_memory
        assert keep_freed_memory() and keep_freed_memory()  # applied once, then reported
    n = 50_000_000  # float32: 200 MB, far above glibc's 32 MB mmap ceiling
    a = np.ones(n, dtype=np.float32)
    del a
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = np.ones(n, dtype=np.float32)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _PROBE.format(root=str(ROOT)), mode],
                         check=True, capture_output=True, text=True)
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the settings are glibc's mallopt")
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    default, kept = _faults("default"), _faults("keep")
    # glibc's default unmaps the freed block: the new one faults in again (~100 faults with 2 MB huge pages,
    # ~49k with 4 kB pages). Kept, the pages are still mapped.
    assert default > 50
    assert kept < 0.2 * default
