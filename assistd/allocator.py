"""Keep the C heap from holding on to freed frame buffers in a long-running daemon.

A 640x480 colour frame is 0.9 MB and a depth frame 0.6 MB; the daemon allocates and frees
dozens of them a second, from several threads (capture, the monitor's worker, parsing). glibc
serves the first ones with ``mmap`` and returns them to the system when freed, but each such
free raises its *dynamic* mmap threshold, after which buffers of that size come from the
per-thread arenas instead — and freed arena memory is kept, fragmented between threads, so the
resident size creeps up for hours although nothing leaks (``tracemalloc`` shows no growth).

Fixing the threshold at 64 KiB (what ``MALLOC_MMAP_THRESHOLD_=65536`` does, set from inside the
process so that a unit file or a shell need not) keeps every frame-sized buffer on ``mmap``:
freed means returned. It costs an ``mmap``/``munmap`` pair per buffer, microseconds against a
33 ms frame period. Elsewhere than glibc (musl, macOS) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os

from assistd.logs import get_logger

log = get_logger("assistd.allocator")

M_MMAP_THRESHOLD = -3
"""mallopt's parameter number (malloc.h)."""
MMAP_THRESHOLD_BYTES = 64 * 1024


@functools.cache
def return_freed_buffers() -> bool:
    """Fix glibc's mmap threshold (once per process); True when it was set. An explicit
    ``MALLOC_MMAP_THRESHOLD_`` in the environment wins and is left alone."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False  # not glibc
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    done = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    log.debug("malloc mmap threshold fixed", bytes=MMAP_THRESHOLD_BYTES, ok=done)
    return done
