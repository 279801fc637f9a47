"""The I⁺ lookahead: a prefetched parse is used only for its own frame and previous map."""

from __future__ import annotations

import asyncio
import threading

import numpy as np

from assistd.perception.early_parse import Lookahead
from assistd.types import Frame, Intrinsics, ObjectMap

K = Intrinsics(8, 6, 10.0, 10.0, 4.0, 3.0)


def frame(number: int) -> Frame:
    return Frame(
        np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8), np.uint16), 0.001, K, number / 30, number
    )


class CountingParser:
    """Returns a new, empty map per call and counts the calls; ``gate`` holds a parse."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, ObjectMap | None]] = []
        self.gate = threading.Event()
        self.gate.set()

    def parse(self, frame: Frame, previous: ObjectMap | None = None) -> ObjectMap:
        self.gate.wait(5)
        self.calls.append((frame.frame_number, previous))
        return ObjectMap()


async def test_a_prefetched_parse_is_used_once_for_its_frame_and_map() -> None:
    parser = CountingParser()
    ahead = Lookahead(parser)
    previous = ObjectMap()
    parser.gate.clear()  # the event arrives while the prefetched parse still runs
    ahead.prefetch(frame(7), previous)
    ahead.prefetch(frame(7), previous)  # the monitor repeats its candidate every frame
    waiting = asyncio.ensure_future(ahead.parse(frame(7), previous))
    await asyncio.sleep(0.05)
    assert not waiting.done()
    parser.gate.set()
    result = await waiting
    assert parser.calls == [(7, previous)] and ahead.hits == 1
    # Used up: the same frame again is parsed anew.
    assert await ahead.parse(frame(7), previous) is not result
    assert len(parser.calls) == 2 and ahead.misses == 1


async def test_another_frame_or_another_previous_map_is_parsed_anew() -> None:
    parser = CountingParser()
    ahead = Lookahead(parser)
    first, second = ObjectMap(), ObjectMap()
    ahead.prefetch(frame(3), first)
    await ahead.parse(frame(4), first)  # the stable period broke: I+ is another frame
    ahead.prefetch(frame(5), first)
    await ahead.parse(frame(5), second)  # a decision changed the previous map meanwhile
    assert ahead.hits == 0 and ahead.misses == 2
    assert (4, first) in parser.calls and (5, second) in parser.calls
