"""CPU per thread of this process, split into Python's threads and native ones.

``bench frames`` first took ours as the process's CPU less the SDK's, each from its own run;
the SDK's playback threads are most of both and drift by several ms a frame between runs on a
shared machine, which swamped a difference of ~2 ms. The kernel keeps a clock per thread
(``/proc/self/task/TID/stat``): the threads Python knows (the loop's, its pools', the
monitor's) are ours and the SDK's calls made on them, the others a C library's own (the SDK's
playback, OpenCV's pool). Linux only; elsewhere the figures are None.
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
        """``python`` and ``native`` seconds (None where the kernel's clocks are not readable)."""
        if not self.available:
            return {"python": None, "native": None}
        used = {"python": 0.0, "native": 0.0}
        for tid, ticks in self._last.items():
            if tid == self._sampler.native_id:
                continue
            kind = "python" if tid in self._python else "native"
            used[kind] += (ticks - self._start.get(tid, 0)) / TICKS_PER_S
        return {kind: round(value, 3) for kind, value in used.items()}

    def _run(self) -> None:
        while not self._done.wait(self.every_s):
            self._sample()

    def _sample(self) -> None:
        self._python.update(t.native_id for t in threading.enumerate() if t.native_id)
        self._last.update(task_ticks())
