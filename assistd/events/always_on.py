"""The always-on baseline: a periodic trigger instead of events.

Every ``period_s`` it hands planning a short clip: ``clip_frames`` frames sampled one every
``stride`` frames (by default 5 frames one every 5 at 30 FPS, a 0.83 s window, as in the
paper's baseline). It does not look at the scene at all, which is the point of the baseline.
"""

from __future__ import annotations

import collections

from assistd.config import MonitorConfig
from assistd.types import EventSnapshot, Frame, Trigger


class AlwaysOnTrigger:
    def __init__(self, config: MonitorConfig, id_prefix: str = "ao", id_offset: int = 0) -> None:
        self.period_s = config.always_on_period_s
        self.stride = config.always_on_clip_stride
        self.clip_frames = config.always_on_clip_frames
        self._window: collections.deque[Frame] = collections.deque(
            maxlen=(self.clip_frames - 1) * self.stride + 1
        )
        self._last_trigger: float | None = None
        self._gated = False
        self._id_prefix = id_prefix
        self._id_offset = id_offset
        self.triggers = 0

    def pause(self) -> None:
        self._gated = True

    def resume(self) -> None:
        self._gated = False

    def busy(self) -> bool:
        """The baseline does not watch people: never busy."""
        return False

    def post_candidate(self) -> Frame | None:
        """The baseline's snapshots are not known in advance."""
        return None

    def feed(self, frame: Frame) -> EventSnapshot | None:
        if self._gated:
            self._window.clear()
            return None
        self._window.append(frame)
        if self._last_trigger is None:
            self._last_trigger = frame.timestamp
        due = frame.timestamp - self._last_trigger >= self.period_s
        if not due or len(self._window) < (self._window.maxlen or 1):
            return None
        self._last_trigger = frame.timestamp
        self.triggers += 1
        clip = tuple(list(self._window)[:: self.stride])
        return EventSnapshot(
            event_id=f"{self._id_prefix}{self._id_offset + self.triggers:04d}",
            trigger=Trigger.PERIODIC,
            pre=clip[0],
            post=clip[-1],
            onset_frame=clip[0].frame_number,
            offset_frame=clip[-1].frame_number,
            onset_t=clip[0].timestamp,
            offset_t=clip[-1].timestamp,
            clip=clip,
        )
