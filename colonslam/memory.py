"""Give the C heap's free pages back to the system after each decision.

A decision allocates and frees tens of MiB in many threads (LightGlue's attention, descriptor
batches, decoded images); glibc keeps what was freed in per-thread arenas, so the resident size of
a long run climbs by a few MiB per submap that no object holds (seed 11: 410 → 575 MiB over 35
submaps, against 340 → 439 MiB when the free pages are returned; docs/live.md). ``malloc_trim``
returns them; elsewhere (macOS, musl, Windows) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from collections.abc import Callable
from functools import cache


@cache
def _malloc_trim() -> Callable[[int], int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_free_memory() -> bool:
    """Return the heap's free pages to the system; True when the C library could be asked."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
