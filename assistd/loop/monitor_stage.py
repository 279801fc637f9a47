"""The monitor stage: every frame to the trigger, the snapshots it emits to the events channel.

The trigger is the event monitor over the calibrated workspace, or the always-on baseline;
while the robot acts it is gated and the human watch looks instead. :class:`FrameStats` counts
the frames that reached it, for the daemon's state and the benchmarks.
"""

from __future__ import annotations

import asyncio
import functools
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from assistd.channels import Channel
from assistd.config import Config
from assistd.events.activity import RoiSource
from assistd.events.always_on import AlwaysOnTrigger
from assistd.events.human_watch import HumanWatch
from assistd.events.monitor import EventMonitor
from assistd.events.roi import workspace_roi
from assistd.geometry.calibration import Calibration, load_from_config
from assistd.logs import get_logger
from assistd.loop.latest_frame import FrameTap
from assistd.types import EventSnapshot, Frame

if TYPE_CHECKING:
    from assistd.viz.rerun_log import RerunLog

log = get_logger("assistd.pipeline")


@dataclass
class FrameStats:
    """Counts what reached the end of the pipeline, and how fast."""

    frames: int = 0
    first_t: float | None = None
    last_t: float | None = None
    last_frame_number: int | None = None
    wall_start: float = field(default_factory=time.monotonic)
    wall_end: float | None = None

    def add(self, frame: Frame) -> None:
        self.frames += 1
        self.first_t = frame.timestamp if self.first_t is None else self.first_t
        self.last_t = frame.timestamp
        self.last_frame_number = frame.frame_number

    def rate(self) -> float:
        """Frames per wall-clock second since the pipeline started."""
        elapsed = (self.wall_end or time.monotonic()) - self.wall_start
        return self.frames / elapsed if elapsed > 0 else 0.0


@dataclass
class ActivityTrace:
    """The last ``seconds`` of ρ(t) and the monitor's phase, for the operator page: (frame
    time, ρ or None while gated, phase name) per frame."""

    seconds: float = 20.0
    samples: deque[tuple[float, float | None, str]] = field(default_factory=deque)

    def add(self, t: float, rho: float | None, phase: str) -> None:
        self.samples.append((t, rho, phase))
        while self.samples and self.samples[0][0] < t - self.seconds:
            self.samples.popleft()


class Trigger(Protocol):
    """The event monitor or the always-on baseline: frames in, snapshots out."""

    def feed(self, frame: Frame) -> EventSnapshot | None: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def busy(self) -> bool: ...
    def post_candidate(self) -> Frame | None: ...


async def monitor_frames(
    frames: Channel[Frame],
    events: Channel[EventSnapshot],
    trigger: Trigger,
    stats: FrameStats,
    log_every_s: float,
    rerun: RerunLog | None = None,
    tap: FrameTap | None = None,
    watch: HumanWatch | None = None,
    prefetch: Callable[[Frame], None] | None = None,
    activity: ActivityTrace | None = None,
) -> None:
    """Feed every frame to the trigger in a worker thread (it is CPU-bound) and forward the
    snapshots it emits; the events channel never drops, so a slow consumer holds this back.
    While the robot acts the trigger is gated and the human watch looks instead. ``prefetch``
    is shown the frame that will be I⁺ while the monitor waits for the scene to stay still."""
    next_log = time.monotonic() + log_every_s
    async for frame in frames:
        stats.add(frame)
        if tap is not None:
            tap.put(frame)
        if watch is not None and watch.active:
            await asyncio.to_thread(watch.feed, frame)
        snapshot = await asyncio.to_thread(trigger.feed, frame)
        sample = getattr(trigger, "last_sample", None)
        if activity is not None:
            phase = getattr(trigger, "phase", None)
            activity.add(
                frame.timestamp,
                None if sample is None else float(sample.rho),
                "always_on" if phase is None else str(getattr(phase, "value", phase)),
            )
        if rerun is not None and sample is not None:
            rerun.activity(frame.timestamp, sample.rho, sample.intrusion)
            if snapshot is not None:
                await asyncio.to_thread(rerun.event, snapshot)
        if snapshot is not None:
            await events.put(snapshot)
        elif prefetch is not None and (candidate := trigger.post_candidate()) is not None:
            prefetch(candidate)
        if time.monotonic() >= next_log:
            next_log += log_every_s
            log.info(
                "frames",
                count=stats.frames,
                fps=round(stats.rate(), 1),
                dropped=frames.stats.dropped,
            )
    stats.wall_end = time.monotonic()
    events.close()


def open_trigger(
    config: Config,
    *,
    calibration: Calibration | None = None,
    trace: bool = False,
    id_offset: int = 0,
) -> Trigger:
    """The event monitor over the calibrated workspace, or the always-on baseline;
    ``id_offset`` events are already recorded (a continued session numbers on)."""
    if config.monitor.mode == "always_on":
        return AlwaysOnTrigger(config.monitor, id_offset=id_offset)
    roi: RoiSource = config.monitor.roi
    if roi is None:
        calibration = calibration or load_from_config(config.calibration)
        roi = functools.partial(workspace_roi, calibration)
    return EventMonitor(config.monitor, roi, trace=trace, id_offset=id_offset)
