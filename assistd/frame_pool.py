"""Image buffers reused from frame to frame: a source fills a frame's colour and depth arrays
from here, and each goes back once nothing holds it any more.

A 640×480 RGB-D frame is 1.5 MB. Two fresh arrays that size per frame cost either page faults
(glibc maps blocks that large and unmaps them when freed) or a fragmenting heap (when it serves
them from the heap instead; see :mod:`assistd.malloc_tuning`). From a pool the same few buffers
are filled again and again, as many as the stages hold at once (the monitor's buffers, a pending
snapshot, the payload encoder), plus the one being filled.

A buffer goes back when the array handed out *and every view of it* are garbage. The handed-out
array is built over a ``memoryview`` of the storage, so numpy's views refer to it (numpy
collapses a view's base only down to the first array whose base is not an array) rather than to
the storage behind it, and a finalizer on it sees the last of them go. A copy (``np.array``,
pickling) holds nothing of the pool.

Each buffer is a memory map of its own, not a block of malloc's heap: buffers that live for the
whole run would otherwise sit among the short-lived blocks of parsing and encoding and keep the
heap from closing its holes. A pool keeps ``keep_free`` returned buffers for reuse and unmaps
the rest, so the frames a burst of events held are given back to the system once it is over.
"""

from __future__ import annotations

import mmap
import threading
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

KEEP_FREE = 4
"""Returned buffers a pool keeps for reuse: a frame's worth of slack between the frame being
filled and the oldest one a stage lets go of, with room to spare."""


@dataclass(slots=True)
class PoolStats:
    allocated: int = 0
    """Buffers mapped: the most held at once, plus the one being filled, plus any mapped
    again after a burst's were given back."""
    released: int = 0
    """Buffers unmapped on their return, beyond ``keep_free``."""
    taken: int = 0
    """Buffers handed out, fresh or reused."""


class BufferPool:
    """Buffers of one shape and dtype; :meth:`take` reuses a returned one before mapping one."""

    def __init__(
        self, shape: tuple[int, ...], dtype: npt.DTypeLike, keep_free: int = KEEP_FREE
    ) -> None:
        self.shape = shape
        self.dtype = np.dtype(dtype)
        self.keep_free = keep_free
        self.stats = PoolStats()
        self._free: list[npt.NDArray[Any]] = []
        self._lock = threading.Lock()

    def take(self) -> npt.NDArray[Any]:
        """An array of the pool's shape and dtype, its contents undefined (the caller fills it)."""
        with self._lock:
            storage = self._free.pop() if self._free else None
            self.stats.taken += 1
            if storage is None:
                self.stats.allocated += 1
        if storage is None:
            size = int(np.prod(self.shape)) * self.dtype.itemsize
            storage = np.frombuffer(mmap.mmap(-1, size), self.dtype)
        # frombuffer keeps the memoryview as its base (np.ndarray(buffer=...) would look
        # through it to the storage), so every view of the lease refers to the lease.
        lease: npt.NDArray[Any] = np.frombuffer(storage.data.cast("B"), self.dtype)
        weakref.finalize(lease, self._give_back, storage)
        return lease.reshape(self.shape)

    @property
    def free(self) -> int:
        """Buffers waiting to be reused."""
        return len(self._free)

    def _give_back(self, storage: npt.NDArray[Any]) -> None:
        with self._lock:
            if len(self._free) < self.keep_free:
                self._free.append(storage)
            else:
                self.stats.released += 1  # the last reference: the map goes with it


class FramePool:
    """One :class:`BufferPool` per image shape and dtype a source asks for."""

    def __init__(self) -> None:
        self._pools: dict[tuple[tuple[int, ...], np.dtype[Any]], BufferPool] = {}

    def take(self, shape: tuple[int, ...], dtype: npt.DTypeLike) -> npt.NDArray[Any]:
        key = (shape, np.dtype(dtype))
        pool = self._pools.get(key)
        if pool is None:
            pool = self._pools.setdefault(key, BufferPool(shape, dtype))
        return pool.take()

    def stats(self) -> dict[str, PoolStats]:
        """Each pool's counts, keyed ``"480x640x3 uint8"``."""
        return {
            f"{'x'.join(map(str, shape))} {dtype}": pool.stats
            for (shape, dtype), pool in self._pools.items()
        }
