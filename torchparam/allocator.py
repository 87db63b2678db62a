"""Keep freed memory in the process: deep updates allocate and free megabyte temporaries every step.

glibc's malloc serves blocks above its mmap threshold (128 KiB at first) with fresh pages and gives
them back on free, so every ``[R, B K, H]`` activation of a deep update is page-faulted and zeroed
anew. Raising the thresholds keeps those blocks in the heap for reuse: on the 2-core development
machine one Goal update (R=3, batch 128, 256 hidden units) takes 11 ms instead of 16-18 ms, and the
page faults of 300 updates fall from 410,000 to 120,000 (docs/PERFORMANCE.md). The cost is up to
the thresholds below of memory that stays mapped. Elsewhere than glibc this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 64 << 20  # blocks below this come from the heap
TRIM_THRESHOLD = 256 << 20  # free heap top kept before it is given back
TOP_PAD = 64 << 20  # extra heap asked for each time it grows


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; whether it was done."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc without mallopt
        return False
    return all(mallopt(option, value) == 1 for option, value in
               ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD), (_M_TOP_PAD, TOP_PAD)))
