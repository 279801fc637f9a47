"""Fresh frames on demand, for a routine that moves, waits, then looks.

A calibration needs frames taken *after* the arm settled, not whatever a stream had queued
while it moved. :class:`SourceCamera` wraps any :class:`~assistd.sources.base.FrameSource`
(the live RealSense, a recording) and throws away ``discard`` frames before the ones it
returns, which flushes the SDK's queue; the simulator has its own (:mod:`.sim`).
"""

from __future__ import annotations

from typing import Protocol

from assistd.sources.base import FrameSource
from assistd.types import Frame


class Camera(Protocol):
    """``str(camera)`` names it in logs and errors."""

    async def frames(self, count: int) -> list[Frame]:
        """``count`` frames captured from now on."""
        ...


class SourceCamera:
    """A started :class:`FrameSource` as a :class:`Camera`."""

    def __init__(self, source: FrameSource, discard: int = 3) -> None:
        self.source = source
        self.discard = discard

    def __str__(self) -> str:
        return str(self.source)

    async def frames(self, count: int) -> list[Frame]:
        for _ in range(self.discard):
            await self.source.read()
        return [await self.source.read() for _ in range(count)]
