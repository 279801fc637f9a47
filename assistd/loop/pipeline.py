"""Builds the daemon's pipeline from a config: channels, stages and shutdown order.

::

    capture ─frames─▶ monitor ─events─▶ controller (parse, plan, act, verify) ─▶ decisions
                        │  ▲                    │
                        │  └── gate ◀───────────┤ robot phase
                        └─▶ frame tap, human watch (while gated)

With ``planner.kind = "none"`` the controller is replaced by the event log: events are
detected and recorded, nothing is planned and the arm never moves. The monitor stage is
:mod:`assistd.loop.monitor_stage`; the controller and what it drives are wired by
:mod:`assistd.loop.controller_wiring`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from assistd.arms.base import Arm
from assistd.channels import Channel, Overflow
from assistd.config import Config, RecordingCamera, SimCamera
from assistd.errors import ArmError, ConfigError, RecordingError
from assistd.events.human_watch import HumanWatch
from assistd.events.records import EventLog, event_record
from assistd.geometry.calibration import Calibration, load_for_run
from assistd.logs import get_logger
from assistd.loop.controller_wiring import build_controller
from assistd.loop.latest_frame import FrameTap
from assistd.loop.monitor_stage import (
    ActivityTrace,
    FrameStats,
    Trigger,
    monitor_frames,
    open_trigger,
)
from assistd.loop.operator import Operator
from assistd.loop.supervisor import Crash, Stage, Supervisor
from assistd.opencv_threads import set_opencv_threads
from assistd.session.recorder import SessionRecorder
from assistd.sources.base import FrameSource
from assistd.sources.capture import capture
from assistd.sources.factory import open_source
from assistd.state import DaemonState, StateFile
from assistd.types import Decision, EventSnapshot, Frame

if TYPE_CHECKING:
    from assistd.loop.controller import Controller
    from assistd.viz.rerun_log import RerunLog

log = get_logger("assistd.pipeline")

FRAMES_CAPACITY = 4
"""Frames waiting for the monitor; a few is enough since the newest frame wins."""
EVENTS_CAPACITY = 8
"""Events waiting for planning; never dropped, so a full channel holds the monitor back."""

EventCallback = Callable[[dict[str, Any]], None]
DecisionCallback = Callable[[Decision], None]


async def log_events(
    events: Channel[EventSnapshot],
    sink: EventLog,
    records: list[dict[str, Any]],
    on_event: EventCallback | None,
) -> None:
    """The end of today's pipeline: record each event (planning plugs in here)."""
    async for snapshot in events:
        await asyncio.to_thread(sink.write, snapshot)
        record = event_record(snapshot)
        records.append(record)
        log.info("event recorded", **record)
        if on_event is not None:
            on_event(record)


@dataclass
class Pipeline:
    config: Config
    supervisor: Supervisor
    source: FrameSource
    arm: Arm
    trigger: Trigger
    frames: Channel[Frame]
    events: Channel[EventSnapshot]
    stats: FrameStats
    session: SessionRecorder | None
    event_records: list[dict[str, Any]] = field(default_factory=list)
    state: DaemonState = field(default_factory=DaemonState)
    state_file: StateFile | None = None
    rerun: RerunLog | None = None
    decisions: list[Decision] = field(default_factory=list)
    controller: Controller | None = None
    tap: FrameTap = field(default_factory=FrameTap)
    """The newest frame (the operator page's live view, the controller's re-check)."""
    activity: ActivityTrace = field(default_factory=ActivityTrace)
    operator: Operator = field(default_factory=Operator)

    def publish_state(self, phase: str | None = None) -> None:
        """Update the operator-visible state; cheap, so it runs on the loop."""
        if phase is not None:
            self.state.phase = phase
        self.state.counters = {
            "frames": self.stats.frames,
            "frames_dropped": self.frames.stats.dropped,
            "events": len(self.event_records),
            "decisions": len(self.decisions),
            "restarts": sum(stage.restarts for stage in self.supervisor.stages),
        }
        for decision in self.decisions:
            key = f"decisions_{decision.status.value}"
            self.state.counters[key] = self.state.counters.get(key, 0) + 1
        if self.controller is not None:
            self.state.planner_status = self.controller.planner_status
        if self.state_file is not None:
            try:
                self.state_file.write(self.state)
            except OSError as exc:
                log.warning(
                    "state file not written", path=str(self.state_file.path), error=str(exc)
                )

    def status_line(self) -> str:
        return (
            f"frames={self.stats.frames} fps={self.stats.rate():.1f} "
            f"dropped={self.frames.stats.dropped} events={len(self.event_records)} "
            f"decisions={len(self.decisions)}"
        )

    async def run(self) -> int:
        code = await self.supervisor.run()
        return int(code)


def open_arm(config: Config, source: FrameSource, calibration: Calibration | None = None) -> Arm:
    """The configured arm (not yet connected). A sim arm with the sim camera is bound to the
    simulated world: it moves blocks there and appears in the frames."""
    from assistd.arms.factory import open_arm as open_configured_arm

    camera = config.camera
    if config.arm.kind == "sim" and isinstance(camera, SimCamera):
        from assistd.sim.arm_binding import open_scene_arm
        from assistd.sources.sim import SimSource

        if isinstance(source, SimSource):
            arm, _ = open_scene_arm(source.ensure_scene(), config.arm, rate=camera.speed)
            return arm
    return open_configured_arm(config, calibration=calibration)


def frames_overflow(config: Config) -> Overflow:
    """Newest-wins for a camera or a paced replay, where the world does not wait; back-pressure
    for an unpaced replay, whose point is to process every recorded frame as fast as we can."""
    camera = config.camera
    if isinstance(camera, RecordingCamera) and not camera.real_time:
        return Overflow.BLOCK
    return Overflow.LATEST


def build_pipeline(
    config: Config,
    session: SessionRecorder | None,
    *,
    source: FrameSource | None = None,
    duration_s: float | None = None,
    max_events: int | None = None,
    events_jsonl: Path | None = None,
    trace: bool = False,
    on_event: EventCallback | None = None,
    on_decision: DecisionCallback | None = None,
    log_every_s: float = 5.0,
    state_file: Path | None = None,
    rerun_path: Path | None = None,
    trigger: Trigger | None = None,
    calibration: Calibration | None = None,
) -> Pipeline:
    """Wire the stages of ``config`` under one supervisor.

    ``max_events`` stops the daemon after that many decisions (events, when nothing plans).
    ``trigger`` replaces the configured one (:func:`open_trigger`): the pipeline benchmark
    passes an instrumented monitor. ``calibration`` is read once here (unless given) and
    passed to every part that needs it.
    """
    set_opencv_threads(config.perception.opencv_threads)
    calibration = calibration or load_for_run(config)
    rerun = _open_rerun(calibration, rerun_path) if rerun_path is not None else None
    source = source or open_source(config, calibration)
    arm = open_arm(config, source, calibration)
    trigger = (
        trigger
        if trigger is not None
        else open_trigger(
            config,
            calibration=calibration,
            trace=trace,
            id_offset=session.event_offset if session is not None else 0,
        )
    )
    supervisor = Supervisor(config.supervisor)
    frames: Channel[Frame] = Channel("frames", FRAMES_CAPACITY, frames_overflow(config))
    events: Channel[EventSnapshot] = Channel("events", EVENTS_CAPACITY, Overflow.BLOCK)
    stats = FrameStats()
    pipeline = Pipeline(config, supervisor, source, arm, trigger, frames, events, stats, session)
    pipeline.state = DaemonState(
        interval_s=config.supervisor.state_interval_s,
        session=str(session.root) if session else None,
        camera=config.camera.kind,
        planner=config.planner.kind,
        arm=str(arm),
    )
    pipeline.rerun = rerun
    if state_file is not None:
        pipeline.state_file = StateFile(state_file)
        pipeline.publish_state()
    planning = config.planner.kind != "none"
    jsonl = [p for p in (events_jsonl, session.root / "events.jsonl" if session else None) if p]
    # Without a planner the PNG snapshots are the event's record; with one, the event
    # directory (assistd.session.event_dir) holds the images the planner saw.
    save_pngs = session is not None and config.session.save_snapshots and not planning
    event_log = EventLog(jsonl, session.root / "events" if save_pngs and session else None)

    def event_seen(record: dict[str, Any]) -> None:
        pipeline.state.last_event = record
        pipeline.publish_state()
        if on_event is not None:
            on_event(record)
        if not planning and max_events is not None and len(pipeline.event_records) >= max_events:
            supervisor.request_stop(f"--max-events {max_events} reached")

    tap = pipeline.tap
    pipeline.activity.seconds = config.ui.activity_s
    pipeline.operator = Operator(
        config.planner.confirm, config.planner.confirm_timeout_s, stop_arm=arm.stop
    )
    watch = HumanWatch(config.monitor.intrusion_mm)

    def prefetch(frame: Frame) -> None:
        if pipeline.controller is not None:
            pipeline.controller.prefetch(frame)

    camera_ready = asyncio.Event()
    supervisor.add_stage(
        Stage(
            "capture",
            lambda: capture(source, frames, camera_ready),
            on_crash=Crash.RESTART,
            ready=camera_ready,
            fatal=(RecordingError, ConfigError),
        )
    )
    supervisor.add_stage(
        Stage(
            "monitor",
            lambda: monitor_frames(
                frames,
                events,
                trigger,
                stats,
                log_every_s,
                rerun,
                tap,
                watch,
                prefetch,
                pipeline.activity,
            ),
        )
    )
    if planning:
        controller = build_controller(
            config,
            calibration,
            pipeline,
            arm,
            tap,
            watch,
            event_log,
            event_seen,
            on_decision,
            max_events,
        )
        arm_ready = asyncio.Event()
        supervisor.add_stage(
            Stage(
                "arm",
                lambda: _bring_up_arm(arm, config, arm_ready, pipeline),
                ready=arm_ready,
                fatal=(ArmError, ConfigError),
                # It only holds the arm: a replay ends when its frames and decisions do.
                background=True,
            )
        )
        supervisor.add_stage(Stage("controller", lambda: _after(arm_ready, controller.run())))
    else:
        supervisor.add_stage(
            Stage(
                "events", lambda: log_events(events, event_log, pipeline.event_records, event_seen)
            )
        )
    supervisor.add_stage(
        Stage("state", lambda: _publish_state(pipeline, camera_ready), background=True)
    )
    if duration_s is not None:
        supervisor.add_stage(
            Stage("duration", lambda: _stop_after(supervisor, duration_s), background=True)
        )

    # Shutdown order matters: the arm stops before anything else is torn down, and the
    # session is flushed last so it records how the run ended.
    supervisor.on_shutdown("arm.stop", arm.stop)
    supervisor.on_final("arm.close", arm.close)
    close_source = getattr(source, "close", None)  # the simulator's render process
    if close_source is not None:
        supervisor.on_final("source.close", lambda: asyncio.to_thread(close_source))
    supervisor.on_final("events.close", lambda: asyncio.to_thread(event_log.close))
    if pipeline.controller is not None:
        supervisor.on_final("planner.close", pipeline.controller.planner.aclose)
    if session is not None:
        supervisor.on_final("session.close", lambda: _close_session(pipeline))
    supervisor.on_final("state.stopped", lambda: _final_state(pipeline))
    if rerun is not None:
        supervisor.on_final("rerun.close", lambda: asyncio.to_thread(rerun.close))
    supervisor.set_status(pipeline.status_line)
    return pipeline


async def _bring_up_arm(arm: Arm, config: Config, ready: asyncio.Event, pipeline: Pipeline) -> None:
    """Connect, open the gripper and go to the observation pose, then stay (background)."""
    pipeline.state.arm_status = "connecting"
    pipeline.publish_state()
    try:
        await arm.connect()
        await arm.open_gripper(config.arm.gripper_speed)
        await arm.home(config.arm.speed)
    except ArmError as exc:
        pipeline.state.arm_status = f"failed: {exc}"
        pipeline.publish_state()
        raise
    log.info("arm ready", arm=str(arm))
    pipeline.state.arm_status = "ready"
    pipeline.publish_state()
    ready.set()
    await asyncio.Event().wait()  # the arm lives as long as the pipeline


async def _after(ready: asyncio.Event, work: Coroutine[Any, Any, None]) -> None:
    try:
        await ready.wait()
    except BaseException:
        work.close()
        raise
    await work


def _open_rerun(calibration: Calibration, path: Path) -> RerunLog:
    from assistd.viz.rerun_log import RerunLog

    return RerunLog(path, T_base_camera=calibration.T_base_camera)


async def _publish_state(pipeline: Pipeline, camera_ready: asyncio.Event) -> None:
    await camera_ready.wait()
    pipeline.publish_state("monitoring")
    while True:
        await asyncio.sleep(pipeline.config.supervisor.state_interval_s)
        pipeline.publish_state()


async def _final_state(pipeline: Pipeline) -> None:
    pipeline.publish_state("stopped")


async def _stop_after(supervisor: Supervisor, seconds: float) -> None:
    await asyncio.sleep(seconds)
    supervisor.request_stop(f"--duration {seconds:g} s reached")


async def _close_session(pipeline: Pipeline) -> None:
    assert pipeline.session is not None
    failure = pipeline.supervisor.failure
    await asyncio.to_thread(
        pipeline.session.close,
        "failed" if failure else "completed",
        failure,
        frames=pipeline.stats.frames,
        frames_dropped=pipeline.frames.stats.dropped,
        events=len(pipeline.event_records),
    )
