"""glibc allocator settings for training: keep freed memory for the next step instead of returning it.

A training step allocates and frees gradient buffers of ~100 MB (a 12 x 128^3 feature grid). glibc serves
every block above 32 MB with a fresh mmap and unmaps it on free, so each step page-faults and zeroes those
pages again. Serving them from the heap and not trimming it makes the next step reuse them (BENCHMARKS.md,
"Step cost": "glibc allocator defaults" against "defaults"). The price is a
resident size that stays at its peak, which a scene-setup process that trains again soon wants anyway.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1  # malloc.h
_M_MMAP_MAX = -4
_TRIM_THRESHOLD_BYTES = 1 << 30  # give memory back only when 1 GiB lies free at the heap's top

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the settings once per process; True where they are in force (glibc on Linux), False elsewhere."""
    global _applied
    if _applied is None:
        _applied = False
        if sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                mallopt = libc.mallopt
            except (OSError, AttributeError):  # musl and other libcs without mallopt
                return False
            # mallopt returns 1 on success. M_MMAP_MAX 0: no block gets its own mmap (threads' arenas fall back
            # to the main heap for such sizes); the trim threshold keeps the freed blocks mapped.
            _applied = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))
    return _applied


__all__ = ["keep_freed_memory"]
