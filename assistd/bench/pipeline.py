"""``assistd bench pipeline`` and ``assistd bench soak``: the whole daemon on the simulator, timed.

Both run the pipeline ``assistd run`` builds — the simulated camera, the event monitor, the depth
parser, the rules planner, the emulated myCobot driven by pymycobot over a pty, the session
recorder — and measure it from outside.

``bench pipeline`` (real time, 30 FPS, by default)
    *Local overhead*: wall time from the monitor emitting an event's snapshot to the robot
    phase's first arm command, over the decisions that moved the arm, with its stages (events
    channel → controller, parse — usually done ahead, while the monitor waited for stability
    — and payload, planning with its validation and grounding beside the event directory's
    write, the re-check on the newest frame, the human watch's corridor up to the first
    command). The planner is the rules planner: no model, a few milliseconds of Python, so the
    overhead is assistd's own. Decisions that do not move the arm (waits, rejections) get the
    time from the snapshot to the recorded decision instead. *Event-loop lag*: how late a
    10 ms sleep wakes, over the whole run and while a decision is in flight (parse, plan,
    robot phase, verification). *Payload bytes* per decision: the JPEGs the planner was given
    plus the ID list, read back from the event directories. *Planner calls* per decision in
    this run, and per decision point in :mod:`assistd.eval` trials, proposed against
    always-on (capped at three, as the paper).
``bench soak`` (accelerated simulated time)
    The continuous scripted person going from one expression to the next for a budget of
    *simulated* minutes (rendering caps the real speed at a few times real time, so both clocks
    are reported): resident memory over time, event-loop lag, dropped frames, decisions, and the
    asyncio tasks and threads alive before and after.

The instruments are thin wrappers that only read a clock: around the trigger (when it emits a
snapshot), the planner (queries per event), the controller's robot phase, and the
arm as the robot phase's primitives command it (its first command of a robot phase).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import os
import platform
import resource
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Coroutine, Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from assistd.arms.base import Angles, Arm, ArmStatus, Grip, Pose
from assistd.config import ArmConfig, CalibrationConfig, Config, PlannerConfig, SimCamera
from assistd.geometry.calibration import DEFAULT_DIR
from assistd.loop.controller import ActResult, Actuator
from assistd.loop.pipeline import FrameStats, Pipeline, Trigger, build_pipeline, open_trigger
from assistd.loop.robot_phase import RobotPhase
from assistd.planning.base import (
    Mode,
    PayloadObject,
    Planner,
    PlanRequest,
    PlanResult,
)
from assistd.session.recorder import SessionRecorder
from assistd.types import Decision, Event, EventSnapshot, Frame, ObjectMap, Plan

LAG_INTERVAL_S = 0.01
"""The lag probe's sleep: how late it wakes is the loop's lag."""
TARGETS = {
    "local_overhead_ms": 100.0,
    "loop_lag_p99_ms": 20.0,
    "planner_calls_per_decision_proposed": 1,
    "rss_growth_mb_per_30_sim_min": 20.0,
}
"""Issue 8's targets; the benchmarks report against them, they do not enforce them."""


def sim_loop_config(
    *, scenario: str = "sim40", seed: int = 0, speed: float = 1.0, mode: Mode = "proposed"
) -> Config:
    """``configs/sim.toml``'s loop: sim camera and arm, rules planner, the repository's
    calibration; the person waits 30 simulated seconds for the robot's turn."""
    return Config(
        camera=SimCamera(scenario=scenario, seed=seed, speed=speed, person_wait_s=30.0),
        planner=PlannerConfig(kind="rules", mode=mode),
        arm=ArmConfig(kind="sim"),
        calibration=CalibrationConfig(dir=DEFAULT_DIR, intrinsics_override="intrinsics.json"),
    )


# --- measuring ------------------------------------------------------------------------------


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


class TimedTrigger:
    """The monitor, marking when it emits a snapshot."""

    def __init__(self, inner: Trigger, timeline: Timeline) -> None:
        self.inner = inner
        self.timeline = timeline

    @property
    def last_sample(self) -> object:
        return getattr(self.inner, "last_sample", None)

    def feed(self, frame: Frame) -> EventSnapshot | None:
        snapshot = self.inner.feed(frame)
        if snapshot is not None:
            self.timeline.mark(snapshot.event_id, "emitted")
        return snapshot

    def pause(self) -> None:
        self.inner.pause()

    def resume(self) -> None:
        self.inner.resume()

    def busy(self) -> bool:
        return self.inner.busy()

    def post_candidate(self) -> Frame | None:
        return self.inner.post_candidate()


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


# --- reading the results ----------------------------------------------------------------------


def payload_bytes(event_dir: Path) -> int | None:
    """What the planner was given for one event, in bytes: its JPEGs as written (the labels
    ``event.json`` lists) plus the ID list as compact JSON; None without an ``event.json``."""
    meta_file = event_dir / "event.json"
    if not meta_file.is_file():
        return None
    meta = json.loads(meta_file.read_text(encoding="utf-8"))
    images = sum((event_dir / f"{label}.jpg").stat().st_size for label in meta["images"])
    objects = [
        PayloadObject(o["id"], (o["anchor"][0], o["anchor"][1])).as_json()
        for o in meta["payload_objects"]
    ]
    return images + len(json.dumps(objects, separators=(",", ":")))


def dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def summary(values: Sequence[float], scale: float = 1.0, digits: int = 1) -> dict[str, Any]:
    """n, p50, mean and max of ``values`` times ``scale`` (None for an empty list)."""
    if not values:
        return {"n": 0, "p50": None, "mean": None, "max": None}
    array = np.asarray(values, np.float64) * scale
    return {
        "n": len(values),
        "p50": round(float(np.percentile(array, 50)), digits),
        "mean": round(float(array.mean()), digits),
        "max": round(float(array.max()), digits),
    }


def rss_mb() -> float:
    """Resident memory of this process now (VmRSS), or its peak where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def machine(load_at_start: float | None = None) -> dict[str, Any]:
    """Where the figures were measured: CPUs and the 1-minute load average (others' work on a
    shared machine shows here, and in the lag and overhead figures)."""
    load = _load()
    return {
        "cpus": os.cpu_count(),
        "arch": platform.machine(),
        "python": platform.python_version(),
        "load_1min_start": None if load_at_start is None else round(load_at_start, 2),
        "load_1min_end": None if load is None else round(load, 2),
    }


def _load() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def _sim_elapsed(stats: FrameStats) -> float | None:
    if stats.first_t is None or stats.last_t is None:
        return None
    return stats.last_t - stats.first_t


def _other_threads() -> list[str]:
    """Threads besides the main one and the event loop's worker pool."""
    return sorted(
        t.name
        for t in threading.enumerate()
        if t is not threading.main_thread() and not t.name.startswith("asyncio")
    )


@contextlib.contextmanager
def _work_dir(out: Path | None) -> Iterator[Path]:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        yield out
        return
    with tempfile.TemporaryDirectory(prefix="assistd-bench-") as tmp:
        yield Path(tmp)


async def _run_with(pipeline: Pipeline, *helpers: Callable[[], Coroutine[Any, Any, None]]) -> int:
    """Run the pipeline with helper coroutines beside it; they are cancelled when it ends."""
    tasks = [asyncio.create_task(h(), name=f"bench helper {i}") for i, h in enumerate(helpers)]
    try:
        return await pipeline.run()
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


# --- bench pipeline ---------------------------------------------------------------------------


async def bench_pipeline(
    *,
    events: int = 8,
    speed: float = 1.0,
    scenario: str = "sim40",
    seed: int = 0,
    suite: str = "demo",
    trials: int | None = None,
    timeout_s: float | None = None,
    out: Path | None = None,
) -> dict[str, Any]:
    """Run the loop for ``events`` decisions at ``speed`` (1: real time, 30 FPS), then the
    ``suite``'s decision points (the first ``trials``; 0 skips them) in proposed and always-on
    mode. ``timeout_s`` (default: 90 s per event) ends a run that stops producing events."""
    config = sim_loop_config(scenario=scenario, seed=seed, speed=speed)
    load = _load()
    with _work_dir(out) as work:
        result = await _pipeline_run(config, work / "session", events, timeout_s or 90.0 * events)
        if trials != 0:
            result["calls_per_decision_point"] = await calls_per_decision_point(
                config, suite, trials, seed, work / "eval"
            )
    result["targets"] = {k: v for k, v in TARGETS.items() if not k.startswith("rss")}
    result["machine"] = machine(load)
    return result


async def _pipeline_run(
    config: Config, session_dir: Path, events: int, timeout_s: float
) -> dict[str, Any]:
    timeline = Timeline()
    session = SessionRecorder(session_dir, config, "bench pipeline")
    pipeline = build_pipeline(
        config,
        session,
        max_events=events,
        duration_s=timeout_s,
        on_event=lambda record: timeline.mark(record["event_id"], "received"),
        on_decision=lambda decision: timeline.mark(decision.event_id, "decided"),
        trigger=TimedTrigger(open_trigger(config), timeline),
    )
    planner = instrument(pipeline, timeline)
    probe = LagProbe(in_flight=timeline.deciding)
    started = time.monotonic()
    code = await _run_with(pipeline, probe.run)
    wall_s = time.monotonic() - started

    def span(times: EventTimes, start: str, end: str) -> float | None:
        a, b = getattr(times, start), getattr(times, end)
        return None if a is None or b is None else float(b - a)

    marks = [timeline.events.get(d.event_id, EventTimes()) for d in pipeline.decisions]
    moved = [t for t in marks if t.first_command is not None and t.emitted is not None]
    still = [t for t in marks if t.first_command is None]
    stage_marks = [
        "emitted",
        "received",
        "planning",
        "planned",
        "acting",
        "first_command",
    ]
    stage_names = [
        "to_controller",
        "parse_payload",
        "plan",
        "recheck",
        "ground_to_command",
    ]
    stages = {
        name: summary([s for t in moved if (s := span(t, a, b)) is not None], 1000.0)
        for name, a, b in zip(stage_names, stage_marks[:-1], stage_marks[1:], strict=True)
    }
    calls = [planner.calls.get(d.event_id, 0) for d in pipeline.decisions]
    sizes = [payload_bytes(session.root / "events" / d.event_id) for d in pipeline.decisions]
    dirs = [session.root / "events" / d.event_id for d in pipeline.decisions]
    lag = probe.all.summary_ms()
    return {
        "exit_code": code,
        "stop_reason": pipeline.supervisor.stop_reason,
        "speed": config.camera.speed if isinstance(config.camera, SimCamera) else None,
        "wall_s": round(wall_s, 1),
        "simulated_s": round(_sim_elapsed(pipeline.stats) or 0.0, 1),
        "frames": pipeline.stats.frames,
        "fps": round(pipeline.stats.rate(), 1),
        "frames_dropped": pipeline.frames.stats.dropped,
        "decisions": len(pipeline.decisions),
        "by_status": dict(collections.Counter(d.status.value for d in pipeline.decisions)),
        "failures": _failures(pipeline.decisions),
        "local_overhead_ms": summary(
            [s for t in moved if (s := span(t, "emitted", "first_command")) is not None], 1000.0
        ),
        "overhead_stages_ms": stages,
        "decision_without_arm_ms": summary(
            [s for t in still if (s := span(t, "emitted", "decided")) is not None], 1000.0
        ),
        "planner_latency_ms": summary(planner.latencies_s, 1000.0, 2),
        "i_plus_parsed_ahead": _parsed_ahead(pipeline),
        "loop_lag": lag,
        "loop_lag_deciding": probe.in_flight.summary_ms(),
        "supervisor_lag_max_ms": round(1000 * pipeline.supervisor.loop_lag_max_s, 1),
        "payload_bytes": summary([s for s in sizes if s is not None], digits=0),
        "event_dir_bytes": summary([dir_bytes(p) for p in dirs if p.is_dir()], digits=0),
        "planner_calls_per_decision": dict(sorted(collections.Counter(calls).items())),
        "one_planner_call_per_decision": bool(calls) and all(c == 1 for c in calls),
    }


async def calls_per_decision_point(
    config: Config, suite: str, limit: int | None, seed: int, out: Path
) -> dict[str, Any]:
    """Planner queries per decision point: :mod:`assistd.eval` trials of ``suite`` in proposed
    and always-on mode (always-on queries on its schedule until a plan acts, at most three)."""
    from assistd.eval.runner import EvalSettings, run_eval

    settings = EvalSettings(
        suite=suite, modes=("proposed", "always_on"), seed=seed, limit=limit, trial_timeout_s=180
    )
    records = await run_eval(config, settings, out, progress=lambda line: None)
    by_mode: dict[str, Any] = {}
    for mode in settings.modes:
        mine = [r for r in records if r.mode == mode]
        calls = [r.planner_calls for r in mine]
        sent = []
        for record in mine:
            events = out / "trials" / record.trial_id.replace("@", "_") / "events"
            sizes = [payload_bytes(p) for p in sorted(events.iterdir())] if events.is_dir() else []
            sent.append(sum(s for s in sizes if s is not None))
        by_mode[mode] = {
            "trials": len(mine),
            "calls": summary(calls, digits=2),
            "calls_each": calls,
            "payload_bytes": summary(sent, digits=0),
            "statuses": [r.status.value for r in mine],
        }
    return {"suite": suite, **by_mode}


# --- bench soak -------------------------------------------------------------------------------


async def bench_soak(
    *,
    minutes: float = 30.0,
    speed: float = 20.0,
    scenario: str = "sim40",
    seed: int = 0,
    wall_limit_s: float | None = None,
    sample_every_s: float = 10.0,
    warmup_s: float = 120.0,
    out: Path | None = None,
) -> dict[str, Any]:
    """Run the loop for ``minutes`` of *simulated* time (or until ``wall_limit_s``), sampling
    resident memory every ``sample_every_s`` simulated seconds. Memory growth counts from the
    first sample after ``warmup_s`` simulated seconds (libraries load and caches fill first)."""
    config = sim_loop_config(scenario=scenario, seed=seed, speed=speed)
    tasks_before = asyncio.all_tasks()
    threads_before = _other_threads()
    rss_before = rss_mb()
    load = _load()
    samples: list[dict[str, Any]] = []
    started = time.monotonic()
    with _work_dir(out) as work:
        session = SessionRecorder(work / "session", config, "bench soak")
        pipeline = build_pipeline(config, session)
        probe = LagProbe()

        def sample(sim_s: float) -> None:
            samples.append(
                {
                    "sim_min": round(sim_s / 60.0, 2),
                    "wall_min": round((time.monotonic() - started) / 60.0, 2),
                    "rss_mb": round(rss_mb(), 1),
                    "decisions": len(pipeline.decisions),
                    "frames_dropped": pipeline.frames.stats.dropped,
                }
            )

        async def budget() -> None:
            due = 0.0
            while True:
                await asyncio.sleep(0.5)
                sim_s = _sim_elapsed(pipeline.stats)
                if sim_s is None:
                    continue
                over_wall = wall_limit_s is not None and time.monotonic() - started > wall_limit_s
                if sim_s >= due or sim_s >= 60.0 * minutes or over_wall:
                    sample(sim_s)
                    while due <= sim_s:
                        due += sample_every_s
                if sim_s >= 60.0 * minutes:
                    pipeline.supervisor.request_stop(f"soak: {minutes:g} simulated minutes")
                    return
                if over_wall:
                    pipeline.supervisor.request_stop(f"soak: wall limit {wall_limit_s:g} s")
                    return

        code = await _run_with(pipeline, budget, probe.run)
        wall_s = time.monotonic() - started
        session_bytes = dir_bytes(session.root)
    leftover = [t.get_name() for t in asyncio.all_tasks() - tasks_before if not t.done()]
    sim_s = _sim_elapsed(pipeline.stats) or 0.0
    return {
        "exit_code": code,
        "stop_reason": pipeline.supervisor.stop_reason,
        "speed_asked": speed,
        "simulated_min": round(sim_s / 60.0, 2),
        "wall_min": round(wall_s / 60.0, 2),
        "real_time_factor": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        "frames": pipeline.stats.frames,
        "frames_dropped": pipeline.frames.stats.dropped,
        "decisions": len(pipeline.decisions),
        "by_status": dict(collections.Counter(d.status.value for d in pipeline.decisions)),
        "failures": _failures(pipeline.decisions),
        "session_mb": round(session_bytes / 2**20, 1),
        "loop_lag": probe.all.summary_ms(),
        "supervisor_lag_max_ms": round(1000 * pipeline.supervisor.loop_lag_max_s, 1),
        "rss": _rss_figures(samples, rss_before, rss_mb(), warmup_s),
        "tasks_alive_before": len(tasks_before),
        "tasks_alive_after": len(asyncio.all_tasks()),
        "tasks_left": leftover,
        "threads_before": threads_before,
        "threads_after": _other_threads(),
        "targets": {k: v for k, v in TARGETS.items() if k.startswith("rss")},
        "machine": machine(load),
    }


def _parsed_ahead(pipeline: Pipeline) -> dict[str, int]:
    """How many events found I⁺ already parsed (assistd.perception.early_parse)."""
    controller = pipeline.controller
    if controller is None:
        return {"hits": 0, "misses": 0}
    return {"hits": controller.lookahead.hits, "misses": controller.lookahead.misses}


def _failures(decisions: Sequence[Decision]) -> dict[str, int]:
    """Why decisions failed or were rejected: the verification's label, else the reason's
    first words."""
    why: collections.Counter[str] = collections.Counter()
    for d in decisions:
        if d.status.value in ("failed", "rejected"):
            label = d.verification.failure if d.verification is not None else None
            why[label or (d.rejection_reason or "unknown").split(":")[0][:40]] += 1
    return dict(why)


def _rss_figures(
    samples: list[dict[str, Any]], before: float, after: float, warmup_s: float
) -> dict[str, Any]:
    if not samples:
        return {"before_mb": round(before, 1), "after_mb": round(after, 1), "samples": []}
    base = next((s for s in samples if 60.0 * s["sim_min"] >= warmup_s), samples[0])
    tail = [s for s in samples if s["sim_min"] >= base["sim_min"]]
    slope: float | None = None
    if len(tail) >= 3 and tail[-1]["sim_min"] > tail[0]["sim_min"]:
        x = np.array([s["sim_min"] for s in tail])
        y = np.array([s["rss_mb"] for s in tail])
        slope = float(np.polyfit(x, y, 1)[0])
    end = samples[-1]["rss_mb"]
    return {
        "before_mb": round(before, 1),
        "first_frame_mb": samples[0]["rss_mb"],
        "warm_mb": base["rss_mb"],
        "warm_at_sim_min": base["sim_min"],
        "end_mb": end,
        "max_mb": max(s["rss_mb"] for s in samples),
        "after_shutdown_mb": round(after, 1),
        "growth_mb": round(end - base["rss_mb"], 1),
        "growth_from_first_frame_mb": round(end - samples[0]["rss_mb"], 1),
        "trend_mb_per_30_sim_min": None if slope is None else round(30.0 * slope, 1),
        "samples": samples,
    }
