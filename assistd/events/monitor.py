"""The event monitor: pre-event → human action → post-event, with stable snapshot selection.

The paper's state machine (Methodology, "Event Monitoring and Snapshot Selection"), with two
additions that make it safe on real footage:

* a *busy* frame is one with ρ ≥ ``onset_threshold`` **or** an intruder in depth (see
  :mod:`assistd.events.activity`); a *quiet* frame has ρ < ``offset_threshold`` and no intruder.
  Hysteresis lies between the two thresholds; a hand that holds still over the table is an
  intruder, so it never ends an event, however still it is.
* the monitor starts, and resumes after the robot acted, in a *re-baseline* phase: it waits
  for the scene to be still for ``stability_s`` and takes that frame as the new baseline, so
  neither start-up nor the robot's own change is ever reported as a human event.

Onset is declared once frames stay non-quiet for ``onset_persistence_s`` (a one- or two-frame
flicker is not enough); I⁻ is the last quiet frame before the first non-quiet one. Offset is
declared once frames stay quiet for ``stability_s``; I⁺ is the first frame of that quiet
period. Both snapshots keep ``snapshot_guard_s`` away from the motion, because the first or
last sliver of a hand at the image edge can be too thin to register at flow resolution.
An event whose I⁺ does not differ from its I⁻ (a hand waved over the table) is discarded
and logged; one longer than ``max_event_s`` is abandoned with a warning.

:meth:`EventMonitor.feed` is synchronous and CPU-bound (about a millisecond a frame), so the
pipeline stage runs it in a worker thread; :meth:`pause` and :meth:`resume` only set a flag
that the next ``feed`` applies, so they are safe to call from the event loop meanwhile.
"""

from __future__ import annotations

import asyncio
import collections
import enum
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

from assistd.channels import Channel
from assistd.config import MonitorConfig
from assistd.events.activity import ActivityMeter, ActivityParams, ActivitySample, RoiSource
from assistd.logs import get_logger
from assistd.types import EventSnapshot, Frame, Trigger

log = get_logger("assistd.monitor")


class Phase(str, enum.Enum):
    REBASELINE = "rebaseline"
    PRE_EVENT = "pre_event"
    HUMAN_ACTION = "human_action"
    POST_EVENT = "post_event"
    GATED = "gated"


@dataclass(frozen=True, slots=True)
class TracePoint:
    t: float
    frame_number: int
    rho: float
    intrusion: float
    phase: Phase


@dataclass
class MonitorStats:
    frames: int = 0
    gated_frames: int = 0
    events: int = 0
    discarded: int = 0
    too_long: int = 0
    flickers: int = 0


@dataclass
class _Pending:
    """An onset candidate, then an event in progress."""

    start_frame: int
    start_t: float
    pre: Frame | None
    confirmed: bool = False
    post: list[Frame] = field(default_factory=list)
    """The stable period's frames that can still matter (see EventMonitor._forget)."""
    post_seen: int = 0
    """Frames of the stable period so far, kept or not (capped at post_buffer_frames)."""


_ACTIVITY_FIELDS = {f.name for f in fields(ActivityParams)} & MonitorConfig.model_fields.keys()
"""The activity settings ``[monitor]`` sets; the others (``change_gray``) keep their defaults."""


def activity_params(config: MonitorConfig) -> ActivityParams:
    return ActivityParams(**config.model_dump(include=_ACTIVITY_FIELDS))


class EventMonitor:
    def __init__(
        self,
        config: MonitorConfig,
        roi: RoiSource = None,
        *,
        trace: bool = False,
        id_prefix: str = "ev",
        id_offset: int = 0,
    ) -> None:
        self.config = config
        self.meter = ActivityMeter(activity_params(config), roi)
        self.phase = Phase.REBASELINE
        self.stats = MonitorStats()
        self.trace: list[TracePoint] | None = [] if trace else None
        self._id_prefix = id_prefix
        self._id_offset = id_offset
        """Events a continued session already holds: IDs number on after them."""
        self._gate_requested = False
        self._quiet: collections.deque[Frame] = collections.deque(maxlen=config.pre_buffer_frames)
        self._quiet_since: float | None = None
        self._pending: _Pending | None = None
        self.last_sample: ActivitySample | None = None
        """The latest frame's ρ and intrusion (None while gated), for live displays."""

    # --- gating (called from the event loop) ----------------------------------------------

    def pause(self) -> None:
        """The robot is about to act: ignore frames until :meth:`resume`."""
        self._gate_requested = True

    def resume(self) -> None:
        """The robot is done: re-baseline on the next still scene, then watch again."""
        self._gate_requested = False

    def busy(self) -> bool:
        """A person is in the middle of an interaction (onset seen, offset not yet)."""
        return self.phase is Phase.HUMAN_ACTION or (
            self._pending is not None and self._pending.confirmed
        )

    def post_candidate(self) -> Frame | None:
        """The frame that will be I⁺ if the stable period now running lasts ``stability_s``
        (None outside one): the controller may parse it while the monitor waits."""
        pending = self._pending
        if self.phase is not Phase.POST_EVENT or pending is None or not pending.post:
            return None
        return self._post_frame(pending, last_resort=False)

    def _post_frame(self, pending: _Pending, *, last_resort: bool = True) -> Frame | None:
        # I⁺: the first frame of the stable period, past the same guard as I⁻.
        guard_end = pending.post[0].timestamp + self.config.snapshot_guard_s
        fallback = pending.post[-1] if last_resort else None
        return next((f for f in pending.post if f.timestamp >= guard_end), fallback)

    # --- what the buffers keep ----------------------------------------------------------------

    def _oldest_candidate(self, frames: Sequence[Frame]) -> int:
        """Index of the oldest of ``frames`` (time-ordered quiet frames) that can still become
        an I⁻: the newest one at least the guard older than the last. An onset comes after the
        last frame, so :meth:`_last_quiet_before` would take that one or a newer one; anything
        older is never chosen. A frame is 1.5 MB: the buffers hold the few that matter (a
        tenth of a second's worth by default) rather than a second's."""
        newest_allowed = frames[-1].timestamp - self.config.snapshot_guard_s
        oldest = 0
        for i, frame in enumerate(frames):
            if frame.timestamp > newest_allowed:
                break
            oldest = i
        return oldest

    def _forget(self, pending: _Pending) -> None:
        """Keep of the stable period its first frame (its start and the guard count from it),
        I⁺ once it came, and the newest frames, which refill the I⁻ buffer at the offset."""
        post = pending.post
        i_plus = self._post_frame(pending, last_resort=False)
        keep = post[self._oldest_candidate(post) :]
        for frame in (i_plus, post[0]):  # older than the rest, each at most once
            if frame is not None and all(frame is not kept for kept in keep):
                keep.insert(0, frame)
        pending.post = keep

    # --- the state machine -------------------------------------------------------------------

    def feed(self, frame: Frame) -> EventSnapshot | None:
        self.stats.frames += 1
        if self._apply_gate():
            self.stats.gated_frames += 1
            self.last_sample = None
            return None
        sample = self.meter.update(frame)
        self.last_sample = sample
        if self.trace is not None:
            self.trace.append(
                TracePoint(
                    frame.timestamp, frame.frame_number, sample.rho, sample.intrusion, self.phase
                )
            )
        intruder = sample.intrusion >= self.config.intrusion_threshold
        quiet = sample.rho < self.config.offset_threshold and not intruder
        if self.phase is Phase.REBASELINE:
            self._rebaseline_step(frame, sample)
            return None
        if self.phase is Phase.PRE_EVENT:
            self._pre_event_step(frame, quiet)
            return None
        return self._event_step(frame, quiet)

    def _apply_gate(self) -> bool:
        if self._gate_requested:
            if self.phase is not Phase.GATED:
                if self._pending is not None and self._pending.confirmed:
                    log.info(
                        "event abandoned: robot phase began", onset_frame=self._pending.start_frame
                    )
                self._enter(Phase.GATED)
            return True
        if self.phase is Phase.GATED:
            self._enter(Phase.REBASELINE)
        return False

    def _enter(self, phase: Phase) -> None:
        if phase in (Phase.GATED, Phase.REBASELINE):
            self._pending = None
            self._quiet.clear()
            self._quiet_since = None
            self.meter.reset_motion()
        self.phase = phase

    def _rebaseline_step(self, frame: Frame, sample: ActivitySample) -> None:
        # Only motion counts here: the baseline being replaced may be stale in depth.
        if sample.rho >= self.config.offset_threshold:
            self._quiet_since = None
            return
        if self._quiet_since is None:
            self._quiet_since = frame.timestamp
        if frame.timestamp - self._quiet_since >= self.config.stability_s:
            self.meter.rebaseline(frame)
            self._remember_quiet([frame])
            self._quiet_since = None
            self.phase = Phase.PRE_EVENT
            log.info("baseline taken", frame=frame.frame_number)

    def _pre_event_step(self, frame: Frame, quiet: bool) -> None:
        pending = self._pending
        if quiet:
            if pending is not None:
                self.stats.flickers += 1  # non-quiet, but not for long enough to be an onset
            self._pending = None
            self._remember_quiet([frame])
            return
        if pending is None:
            pre = self._last_quiet_before(frame.timestamp - self.config.snapshot_guard_s)
            pending = self._pending = _Pending(frame.frame_number, frame.timestamp, pre)
        if frame.timestamp - pending.start_t >= self.config.onset_persistence_s:
            pending.confirmed = True
            self.phase = Phase.HUMAN_ACTION
            log.info(
                "event onset", onset_frame=pending.start_frame, onset_t=round(pending.start_t, 3)
            )

    def _remember_quiet(self, frames: Sequence[Frame]) -> None:
        self._quiet.extend(frames)
        for _ in range(self._oldest_candidate(self._quiet)):
            self._quiet.popleft()

    def _last_quiet_before(self, t: float) -> Frame | None:
        """I⁻: the newest quiet frame at least the guard before the first busy one, since the
        first sliver of a hand can be too thin to register."""
        for candidate in reversed(self._quiet):
            if candidate.timestamp <= t:
                return candidate
        return self._quiet[0] if self._quiet else None

    def _event_step(self, frame: Frame, quiet: bool) -> EventSnapshot | None:
        pending = self._pending
        assert pending is not None
        if frame.timestamp - pending.start_t > self.config.max_event_s:
            self.stats.too_long += 1
            log.warning(
                "event abandoned: longer than monitor.max_event_s",
                onset_frame=pending.start_frame,
                max_event_s=self.config.max_event_s,
            )
            self._enter(Phase.REBASELINE)
            return None
        if not quiet:
            if self.phase is Phase.POST_EVENT:
                pending.post.clear()
                pending.post_seen = 0
                self.phase = Phase.HUMAN_ACTION
            return None
        if self.phase is Phase.HUMAN_ACTION:
            self.phase = Phase.POST_EVENT
        if pending.post_seen < self.config.post_buffer_frames:
            pending.post.append(frame)
            pending.post_seen += 1
            self._forget(pending)
        if frame.timestamp - pending.post[0].timestamp < self.config.stability_s:
            return None
        return self._offset(pending, frame)

    def _offset(self, pending: _Pending, frame: Frame) -> EventSnapshot | None:
        post = self._post_frame(pending)
        assert post is not None
        self._pending = None
        self.phase = Phase.PRE_EVENT
        self._quiet.clear()
        self._remember_quiet(pending.post)
        pre = pending.pre
        changed = pre is None or self.meter.scene_changed(pre, post)
        self.meter.rebaseline(post)
        if not changed:
            self.stats.discarded += 1
            log.info(
                "event discarded: nothing in the workspace changed",
                onset_frame=pending.start_frame,
                offset_frame=frame.frame_number,
            )
            return None
        self.stats.events += 1
        snapshot = EventSnapshot(
            event_id=f"{self._id_prefix}{self._id_offset + self.stats.events:04d}",
            trigger=Trigger.EVENT,
            pre=pre,
            post=post,
            onset_frame=pending.start_frame,
            offset_frame=frame.frame_number,
            onset_t=pending.start_t,
            offset_t=frame.timestamp,
        )
        log.info(
            "event",
            event_id=snapshot.event_id,
            onset_frame=snapshot.onset_frame,
            offset_frame=snapshot.offset_frame,
            pre_frame=pre.frame_number if pre else None,
            post_frame=post.frame_number,
        )
        return snapshot


async def monitor_stage(
    frames: Channel[Frame], events: Channel[EventSnapshot], monitor: EventMonitor
) -> None:
    """Feed every frame to the monitor in a worker thread; forward events (never dropped)."""
    async for frame in frames:
        snapshot = await asyncio.to_thread(monitor.feed, frame)
        if snapshot is not None:
            await events.put(snapshot)
    events.close()
