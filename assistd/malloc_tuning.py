"""glibc's malloc for the short-lived processes that render or evaluate frame after frame.

Left at its defaults, glibc serves blocks above 128 KiB by mmap only until the first such
block is freed; then it raises that threshold to the freed block's size, and frames come from
its heaps from then on. An ``assistd eval`` worker and the simulator's render process make the
same few image sizes every frame, so there the heap's freed blocks are reused whole, and
:data:`FRAMES_ON_HEAP` puts frames on the heap from the first one: the page faults of mapping
each (~15 % of an evaluation's CPU, measured) are gone.

The daemon itself leaves glibc at its defaults. Its frames come from a pool
(:mod:`assistd.frame_pool`), and with that a 30-minute soak grows by less than issue 20's
10 MB untuned, while mapping every block of 256 KiB and more (the setting it used to make)
cost the SDK's playback ~3 ms a frame in page faults; figures in docs/benchmarks.md (Memory).

A user's own ``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_ARENA_MAX`` in the environment wins (glibc
reads them at start-up; they are not overridden). Other C libraries (musl) are left alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8
FRAMES_ON_HEAP = 32 * 1024 * 1024
"""glibc's largest mmap threshold on 64 bits: every frame-sized block comes from the heap."""
ARENA_MAX = 2


def tune_malloc(mmap_threshold: int = FRAMES_ON_HEAP) -> dict[str, int]:
    """Set glibc's mmap threshold and :data:`ARENA_MAX` for this process; returns the settings
    applied (empty where the C library is not glibc, or the environment already chose)."""
    if not sys.platform.startswith("linux"):
        return {}
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - glibc only: musl has mallopt as a no-op stub
    except (OSError, AttributeError):
        return {}
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    applied: dict[str, int] = {}
    wanted = (
        ("MALLOC_MMAP_THRESHOLD_", M_MMAP_THRESHOLD, mmap_threshold),
        ("MALLOC_ARENA_MAX", M_ARENA_MAX, ARENA_MAX),
    )
    for variable, option, value in wanted:
        if variable not in os.environ and mallopt(option, value) == 1:
            applied[variable] = value
    return applied
