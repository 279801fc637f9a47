"""The newest frame, for stages that need to look *now* rather than at an event's snapshot.

The controller re-checks a plan against the current workspace before the arm moves, and
verification needs a fresh observation after it moved. Both read this tap, which the monitor
stage updates with every frame it takes (gated or not), instead of opening a second consumer
on the newest-wins frames channel.
"""

from __future__ import annotations

import asyncio
import time

from assistd.errors import FrameTimeout
from assistd.types import Frame


class FrameTap:
    def __init__(self) -> None:
        self._frame: Frame | None = None
        self._arrived = 0.0
        self._changed = asyncio.Event()

    def put(self, frame: Frame) -> None:
        """Called from the event loop for every frame."""
        self._frame = frame
        self._arrived = time.monotonic()
        self._changed.set()

    def latest(self) -> Frame | None:
        return self._frame

    async def fresh(self, settle_s: float = 0.0, timeout_s: float = 5.0) -> Frame:
        """The first frame that arrives ``settle_s`` or more after this call (motion blur and
        a settling arm are behind it); FrameTimeout when none comes within ``timeout_s``."""
        not_before = time.monotonic() + settle_s
        deadline = not_before + timeout_s
        while True:
            if self._frame is not None and self._arrived >= not_before:
                return self._frame
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise FrameTimeout(f"no frame for {settle_s + timeout_s:.1f} s")
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except asyncio.TimeoutError:  # not the builtin before Python 3.11
                continue
