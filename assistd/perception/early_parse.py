"""Parse I⁺ while the monitor is still making sure it is I⁺.

The monitor knows which frame will be I⁺ ``stability_s`` (0.6 s) before it emits the event: the
first frame of the stable period, once the snapshot guard has passed. Parsing takes 20 ms on an
idle core and several times that beside the capture and monitor threads; started then, it is
done by the time the event reaches the controller, and the event's latency to the arm loses
it. If the stable period breaks (the person comes back) the parse is simply not used.

A parse depends on the frame and on the previous map (IDs persist across events), so a
prefetched one is used only for the very frame and the very previous map it was started with.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

from assistd.logs import get_logger
from assistd.types import Frame, ObjectMap

log = get_logger("assistd.perception.lookahead")


class Parser(Protocol):
    def parse(self, frame: Frame, previous: ObjectMap | None = None) -> ObjectMap: ...


class Lookahead:
    """One parse ahead of the controller, in the event loop's worker threads."""

    def __init__(self, parser: Parser) -> None:
        self.parser = parser
        self.hits = 0
        self.misses = 0
        self._key: tuple[int, ObjectMap | None] | None = None
        self._future: asyncio.Future[ObjectMap] | None = None

    def prefetch(self, frame: Frame, previous: ObjectMap | None) -> None:
        """Start parsing ``frame`` (called from the event loop); a repeat is a no-op."""
        if self._holds(frame, previous):
            return
        loop = asyncio.get_running_loop()
        # An executor future, not a task: an unused prefetch left behind at shutdown is not
        # a task the loop must wait for, only a thread finishing a parse.
        future = loop.run_in_executor(None, self.parser.parse, frame, previous)
        future.add_done_callback(_retrieve)
        self._key, self._future = (frame.frame_number, previous), future

    async def parse(self, frame: Frame, previous: ObjectMap | None) -> ObjectMap:
        """The parse of ``frame`` on ``previous``: the prefetched one when it is for them."""
        future = self._future if self._holds(frame, previous) else None
        self._key = self._future = None
        if future is not None:
            self.hits += 1
            return await asyncio.shield(future)
        self.misses += 1
        return await asyncio.to_thread(self.parser.parse, frame, previous)

    def _holds(self, frame: Frame, previous: ObjectMap | None) -> bool:
        """A prefetch is in hand for this very frame on this very previous map."""
        key = self._key
        return key is not None and key[0] == frame.frame_number and key[1] is previous


def _retrieve(future: asyncio.Future[ObjectMap]) -> None:
    """A prefetch nobody awaited still has its failure logged, not 'never retrieved'."""
    if not future.cancelled() and future.exception() is not None:
        log.warning("prefetched parse failed", error=str(future.exception()))
