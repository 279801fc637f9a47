"""Clock-reading wrappers around the running daemon, for ``bench pipeline`` and ``bench soak``.

Each instrument only reads a clock: the event-loop lag probe, and marks on each event's way
through the pipeline — the trigger emitting a snapshot, the planner (queries per event), the
controller's robot phase, and the arm as the robot phase's primitives command it (its first
command of a robot phase). How the benches use them: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import asyncio
import collections
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

from assistd.arms.base import Angles, Arm, ArmStatus, Grip, Pose
from assistd.loop.controller import ActResult, Actuator
from assistd.loop.monitor_stage import Trigger
from assistd.loop.pipeline import Pipeline
from assistd.loop.robot_phase import RobotPhase
from assistd.planning.base import Planner, PlanRequest, PlanResult
from assistd.types import Event, EventSnapshot, Frame, ObjectMap, Plan

LAG_INTERVAL_S = 0.01
"""The lag probe's sleep: how late it wakes is the loop's lag."""


class Histogram:
    """Durations counted in fixed bins: constant memory however long a soak runs."""

    def __init__(self, resolution_s: float = 1e-4, limit_s: float = 2.0) -> None:
        self.resolution_s = resolution_s
        self.counts = [0] * (round(limit_s / resolution_s) + 1)
        self.n = 0
        self.max_s = 0.0

    def add(self, value_s: float) -> None:
        index = min(len(self.counts) - 1, max(0, int(value_s / self.resolution_s)))
        self.counts[index] += 1
        self.n += 1
        self.max_s = max(self.max_s, value_s)

    def quantile(self, q: float) -> float | None:
        """The ``q`` quantile (nearest rank, to the bin's upper edge), None when empty."""
        if self.n == 0:
            return None
        rank = max(1, math.ceil(q * self.n))
        seen = 0
        for index, count in enumerate(self.counts):
            seen += count
            if seen >= rank:
                return min((index + 1) * self.resolution_s, self.max_s)
        return self.max_s

    def summary_ms(self) -> dict[str, Any]:
        def ms(value: float | None) -> float | None:
            return None if value is None else round(1000 * value, 2)

        return {
            "samples": self.n,
            "p50_ms": ms(self.quantile(0.5)),
            "p99_ms": ms(self.quantile(0.99)),
            "max_ms": ms(self.max_s if self.n else None),
        }


class LagProbe:
    """Samples event-loop lag: the overshoot of ``asyncio.sleep(interval_s)``."""

    def __init__(
        self, in_flight: Callable[[], bool] | None = None, interval_s: float = LAG_INTERVAL_S
    ) -> None:
        self.interval_s = interval_s
        self.all = Histogram()
        self.in_flight = Histogram()
        self._in_flight = in_flight

    async def run(self) -> None:
        while True:
            before = time.monotonic()
            await asyncio.sleep(self.interval_s)
            lag = max(0.0, time.monotonic() - before - self.interval_s)
            self.all.add(lag)
            if self._in_flight is not None and self._in_flight():
                self.in_flight.add(lag)


@dataclass
class EventTimes:
    """Wall-clock (monotonic) marks of one event on its way through the pipeline."""

    emitted: float | None = None
    """The monitor returned the snapshot (in its worker thread)."""
    received: float | None = None
    """The controller took it from the events channel."""
    planning: float | None = None
    """Parse and payload done, the planner was asked (the event directory is written
    meanwhile)."""
    planned: float | None = None
    """The planner answered."""
    acting: float | None = None
    """The robot phase began (after the re-check)."""
    first_command: float | None = None
    """The robot phase sent its first arm command."""
    decided: float | None = None
    """The decision was recorded."""


_MARKS = {f.name for f in fields(EventTimes)}


class Timeline:
    """Every event's :class:`EventTimes`; the first mark of each kind wins."""

    def __init__(self) -> None:
        self.events: dict[str, EventTimes] = {}
        self.acting_for: str | None = None
        self._open: set[str] = set()

    def mark(self, event_id: str, what: str) -> None:
        assert what in _MARKS, what
        times = self.events.setdefault(event_id, EventTimes())
        if getattr(times, what) is None:
            setattr(times, what, time.monotonic())
        if what == "received":
            self._open.add(event_id)
        elif what == "decided":
            self._open.discard(event_id)

    def deciding(self) -> bool:
        """A decision is in flight: parse, plan, robot phase or verification."""
        return bool(self._open)


class TriggerProbe:
    """A trigger that hands everything to ``inner``; probes override :meth:`feed`."""

    def __init__(self, inner: Trigger) -> None:
        self.inner = inner

    @property
    def last_sample(self) -> object:
        return getattr(self.inner, "last_sample", None)

    @property
    def phase(self) -> object:
        return getattr(self.inner, "phase", None)

    def feed(self, frame: Frame) -> EventSnapshot | None:
        return self.inner.feed(frame)

    def pause(self) -> None:
        self.inner.pause()

    def resume(self) -> None:
        self.inner.resume()

    def busy(self) -> bool:
        return self.inner.busy()

    def post_candidate(self) -> Frame | None:
        return self.inner.post_candidate()


class TimedTrigger(TriggerProbe):
    """The monitor, marking when it emits a snapshot."""

    def __init__(self, inner: Trigger, timeline: Timeline) -> None:
        super().__init__(inner)
        self.timeline = timeline

    def feed(self, frame: Frame) -> EventSnapshot | None:
        snapshot = self.inner.feed(frame)
        if snapshot is not None:
            self.timeline.mark(snapshot.event_id, "emitted")
        return snapshot


class CountingPlanner:
    """The benchmark's zero-latency planner: the rules planner's answer (no model, a few ms),
    every query counted per event."""

    def __init__(self, inner: Planner, timeline: Timeline | None = None) -> None:
        self.inner = inner
        self.timeline = timeline
        self.calls: collections.Counter[str] = collections.Counter()
        self.latencies_s: list[float] = []

    @property
    def name(self) -> str:
        return self.inner.name

    async def plan(self, request: PlanRequest) -> PlanResult:
        self.calls[request.event_id] += 1
        if self.timeline is not None:
            self.timeline.mark(request.event_id, "planning")
        result = await self.inner.plan(request)
        if self.timeline is not None:
            self.timeline.mark(request.event_id, "planned")
        self.latencies_s.append(result.latency_s)
        return result

    async def aclose(self) -> None:
        await self.inner.aclose()


class TimedActuator:
    """The robot phase, marking when it begins and whose commands the arm probe sees."""

    def __init__(self, inner: Actuator, timeline: Timeline) -> None:
        self.inner = inner
        self.timeline = timeline

    async def act(self, plan: Plan, objects: ObjectMap, event: Event) -> ActResult:
        self.timeline.mark(event.event_id, "acting")
        self.timeline.acting_for = event.event_id
        try:
            return await self.inner.act(plan, objects, event)
        finally:
            self.timeline.acting_for = None


class ArmProbe:
    """The arm as the robot phase's primitives command it: marks each robot phase's first
    command (the bring-up's homing goes to the real arm object and is not seen)."""

    def __init__(self, inner: Arm, timeline: Timeline) -> None:
        self.inner = inner
        self.timeline = timeline

    def __str__(self) -> str:
        return str(self.inner)

    def _command(self) -> None:
        if self.timeline.acting_for is not None:
            self.timeline.mark(self.timeline.acting_for, "first_command")

    async def connect(self) -> None:
        await self.inner.connect()

    async def status(self) -> ArmStatus:
        return await self.inner.status()

    async def move_to(self, pose: Pose, speed: int, *, linear: bool = False) -> Pose:
        self._command()
        return await self.inner.move_to(pose, speed, linear=linear)

    async def move_joints(self, angles: Sequence[float], speed: int) -> Angles:
        self._command()
        return await self.inner.move_joints(angles, speed)

    async def open_gripper(self, speed: int, width_mm: float | None = None) -> Grip:
        self._command()
        return await self.inner.open_gripper(speed, width_mm)

    async def close_gripper(self, speed: int) -> Grip:
        self._command()
        return await self.inner.close_gripper(speed)

    async def home(self, speed: int) -> Angles:
        self._command()
        return await self.inner.home(speed)

    async def stop(self) -> None:
        await self.inner.stop()

    async def close(self) -> None:
        await self.inner.close()


def instrument(pipeline: Pipeline, timeline: Timeline) -> CountingPlanner:
    """Wrap the controller's planner and robot phase, and the robot phase's arm."""
    controller = pipeline.controller
    if controller is None:
        raise ValueError("the pipeline benchmark needs a planner (planner.kind != 'none')")
    planner = CountingPlanner(controller.planner, timeline)
    controller.planner = planner
    phase = controller.actuator
    if isinstance(phase, RobotPhase):
        phase.primitives.arm = ArmProbe(phase.primitives.arm, timeline)
    controller.actuator = TimedActuator(phase, timeline)
    return planner
