"""CPU per thread of this process: Python's threads, native pools, native threads started.

``bench frames`` first took ours as the process's CPU less the SDK's, each from its own run;
the SDK's playback threads are most of both, and alone they used more CPU than under the
daemon, which made that difference negative. The kernel keeps a clock per thread
(``/proc/self/task/TID/stat``), and all the threads are named alike, so they are told apart by
what Python knows and by birth: Python's threads (the loop's, its pools', the monitor's calls
and the SDK calls made on them); native threads already running when the block began (a C
library's pool, OpenCV's workers: :func:`start_pools` starts it first); native threads started
inside the block (the SDK's playback, started with the source; it may outlive the source's
stop by a moment, so lifetime's end tells nothing). Linux only; elsewhere the figures are None.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from types import TracebackType

TASKS = Path("/proc/self/task")
TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def task_ticks() -> dict[int, int]:
    """user + system clock ticks of each live thread of this process, by kernel thread ID."""
    ticks: dict[int, int] = {}
    try:
        tids = os.listdir(TASKS)
    except OSError:
        return ticks
    for tid in tids:
        try:
            stat = (TASKS / tid / "stat").read_text()
        except OSError:
            continue  # the thread ended meanwhile
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "; comm may hold spaces
        ticks[int(tid)] = int(fields[11]) + int(fields[12])  # utime, stime (stat's 14th, 15th)
    return ticks


class ThreadCpu:
    """Seconds of CPU each kind of thread used inside the ``with`` block.

    Sampled every ``every_s`` from a thread of its own (not counted): a thread that ends inside
    the block loses its time since the last sample (an interval or two, the sampler waiting for
    the GIL). One clock tick (10 ms) per thread is the resolution."""

    def __init__(self, every_s: float = 0.1) -> None:
        self.every_s = every_s
        self.available = TASKS.is_dir()
        self._start: dict[int, int] = {}
        self._last: dict[int, int] = {}
        self._python: set[int] = set()
        self._done = threading.Event()
        self._sampler = threading.Thread(target=self._run, name="thread-cpu", daemon=True)

    def __enter__(self) -> ThreadCpu:
        self._start = task_ticks()
        self._sample()
        self._sampler.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._done.set()
        self._sampler.join()
        self._sample()

    def seconds(self) -> dict[str, float | None]:
        """Seconds of ``python``, ``native_pool`` and ``native_started`` threads (None each
        where the kernel's clocks are not readable)."""
        kinds = ("python", "native_pool", "native_started")
        if not self.available:
            return dict.fromkeys(kinds)
        used = dict.fromkeys(kinds, 0.0)
        for tid, ticks in self._last.items():
            if tid == self._sampler.native_id:
                continue
            if tid in self._python:
                kind = "python"
            else:
                kind = "native_pool" if tid in self._start else "native_started"
            used[kind] += (ticks - self._start.get(tid, 0)) / TICKS_PER_S
        return {kind: round(value, 3) for kind, value in used.items()}

    def _run(self) -> None:
        while not self._done.wait(self.every_s):
            self._sample()

    def _sample(self) -> None:
        self._python.update(t.native_id for t in threading.enumerate() if t.native_id)
        self._last.update(task_ticks())


def start_pools() -> None:
    """Start OpenCV's worker pool now (its first parallel call does), so that a block measured
    later finds it running and counts it as a pool, not as a thread started inside."""
    import cv2
    import numpy as np

    cv2.GaussianBlur(np.zeros((1024, 1024), np.uint8), (31, 31), 0)
