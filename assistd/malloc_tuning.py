"""glibc's malloc, tuned for a daemon that passes 1.5 MB frames around at 30 FPS.

Left at its defaults, glibc serves blocks above 128 KiB by mmap only until the first such
block is freed; then it raises that threshold to the freed block's size, and frames, depth
images and object masks come from its heaps from then on. Each thread that allocates gets
an arena of its own (up to eight per core). The frames live for different times (the
monitor's buffers, the event in hand, the files being written), the holes they leave are
reused piecemeal, and the heaps only grow: in a 30-minute soak the daemon's resident memory
rose by 40-80 MB while the memory in use stayed flat (glibc's ``mallinfo2``: 60-80 MB of
the heaps free, in pieces, and still resident; ``malloc_trim`` gave little back).

Two settings, made before any thread starts, stop it:

* ``M_MMAP_THRESHOLD`` fixed at 256 KiB: every block that large is mapped when allocated
  and unmapped when freed, so no large block fragments a heap. Each costs a page fault per
  4 KiB as it is first touched (a 1.5 MB frame ~7 ms of CPU here, issue 20), which is why
  frames are not allocated per frame but pooled.
* ``M_ARENA_MAX`` 2: the daemon's threads mostly take turns on the GIL, so more arenas buy
  no speed, only more heaps to fragment.

The frames themselves come from a pool (:mod:`assistd.frame_pool`) of buffers mapped on their
own, whatever these settings. What the settings still keep off the heaps are the other large
blocks — every object's full-size mask at each event, depth in metres, the encoders' buffers,
and the SDK's own. Without them, frames pooled, 30-minute soaks rose by 25-27 MB and stood at
~260-280 MB; with them by 8 MB, at ~220 MB (docs/benchmarks.md).

Processes that repeat the same frame-sized allocations and are not a long-lived daemon's (an
``assistd eval`` worker, the simulator's render process) pass :data:`FRAMES_ON_HEAP` instead:
frames then come from the heap, whose freed blocks the next frame reuses whole, and the page
faults of mapping each one (~15 % of an evaluation's CPU, measured) are gone.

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
MMAP_THRESHOLD_BYTES = 256 * 1024
FRAMES_ON_HEAP = 32 * 1024 * 1024
"""glibc's largest mmap threshold on 64 bits: every frame-sized block comes from the heap."""
ARENA_MAX = 2


def tune_malloc(mmap_threshold: int = MMAP_THRESHOLD_BYTES) -> dict[str, int]:
    """Apply the settings above to this process; returns those applied (empty where the C
    library is not glibc, or the environment already chose)."""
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
