"""``assistd run``, ``replay`` and ``record``: the pipeline on a camera or a recording, and a
live camera to a recording."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from assistd.cli.common import (
    ConfigOption,
    RerunOption,
    SessionDirOption,
    _check_key,
    _fail,
    _is_bad_input,
    _load,
    _load_or_default,
    _register_secret,
    _setup_logging,
)
from assistd.errors import AssistdError, ConfigError, RecordingError

if TYPE_CHECKING:
    from assistd.config import Config
    from assistd.types import Decision  # numpy, which version/status/check-config do not need


class Speed(str, enum.Enum):
    realtime = "1"
    max = "max"


class PlannerChoice(str, enum.Enum):
    none = "none"
    rules = "rules"
    replay = "replay"
    openai = "openai"


class ArmChoice(str, enum.Enum):
    none = "none"


def run(
    config: ConfigOption,
    session_dir: SessionDirOption = None,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many seconds.", min=0.0)
    ] = None,
    max_events: Annotated[
        int | None,
        typer.Option(
            "--max-events",
            help="Stop after this many decisions (events when nothing plans).",
            min=1,
        ),
    ] = None,
    rerun: RerunOption = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Continue the session in --session-dir (its decisions, assist memory and "
            "event numbering) rather than refuse a folder that is not empty; it is started "
            "there when there is none yet.",
        ),
    ] = False,
    ui: Annotated[
        str | None,
        typer.Option(
            "--ui",
            metavar="HOST:PORT",
            help="Serve the operator page there (live view, Stop, Veto, Pause; ui.listen). "
            "Any address but localhost needs a token (ASSISTD_UI_TOKEN or ui.token_file).",
        ),
    ] = None,
) -> None:
    """Run the daemon on the camera, arm and planner of a config file until stopped.

    SIGINT/SIGTERM stop it cleanly: the arm first, then the pipeline, then the session is
    flushed. Under systemd (Type=notify) it reports READY, WATCHDOG and STATUS.
    """
    cfg = _load(config, {"ui": {"listen": ui}} if ui is not None else None)
    _setup_logging(cfg)
    if resume and session_dir is None:
        _fail(ConfigError("--resume needs --session-dir: the session to continue"))
    code = _run_pipeline(
        cfg, "run", session_dir, duration, rerun=rerun, max_events=max_events, resume=resume
    )
    raise typer.Exit(code)


def replay(
    source: Annotated[
        Path, typer.Argument(help="A RealSense recording (.bag or .db3), or a session directory.")
    ],
    speed: Annotated[
        Speed, typer.Option(help="1: paced at the recorded rate; max: as fast as possible.")
    ] = Speed.max,
    planner: Annotated[
        PlannerChoice,
        typer.Option(
            help="Planner for detected events (none: detect only; replay: the answers recorded "
            "in planner.replay_session)."
        ),
    ] = PlannerChoice.none,
    arm: Annotated[
        ArmChoice, typer.Option(help="none: ground and log each plan, move nothing.")
    ] = ArmChoice.none,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Config for everything but the camera.")
    ] = None,
    session_dir: SessionDirOption = None,
    events_jsonl: Annotated[
        Path | None,
        typer.Option(
            "--events-jsonl",
            help="Write one JSON line per detected event (event_id, onset/offset/pre/post "
            "frame numbers, onset_t/offset_t seconds).",
        ),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="Draw ρ(t), both thresholds and the events to a PNG."),
    ] = None,
    rerun: RerunOption = None,
) -> None:
    """Replay a recording through the pipeline: re-detect its events and, with --planner,
    re-plan them (the arm stays still: every plan is grounded and logged as a dry run), so two
    prompts or two models can be compared on the same recorded events.

    A session directory holds no video, only each event's snapshots and object map: its events
    are re-planned as recorded (not re-detected), one line each."""
    if not source.exists():
        _fail(RecordingError(f"{source}: no such recording or session directory"))
    base = _load_or_default(config)
    if (source / "session.json").is_file():
        _replan_session(source, base, planner.value)
        return
    from assistd.config import RecordingCamera

    camera = RecordingCamera(path=source, real_time=speed is Speed.realtime)
    cfg = base.model_copy(
        update={
            "camera": camera,
            "planner": base.planner.model_copy(update={"kind": planner.value}),
            "arm": base.arm.model_copy(update={"kind": arm.value}),
        }
    )
    _setup_logging(cfg)
    code = _run_pipeline(
        cfg,
        "replay",
        session_dir,
        None,
        record_session=session_dir is not None,
        events_jsonl=events_jsonl,
        plot=plot,
        rerun=rerun,
    )
    raise typer.Exit(code)


def _replan_session(session: Path, base: Config, planner: str) -> None:
    from assistd.plan_event import plan_recorded
    from assistd.session.reader import SessionReader

    try:
        reader = SessionReader(session)
    except AssistdError as exc:
        _fail(exc)
    events = [
        session / "events" / e
        for e in reader.event_ids()
        if (session / "events" / e / "event.json").is_file()
    ]
    _check_key(
        base.model_copy(update={"planner": base.planner.model_copy(update={"kind": planner})})
    )
    if planner == "none":
        for event_dir in events:
            typer.echo(f"event {event_dir.name}")
        typer.echo(f"{len(events)} recorded events in {session} (no planner: nothing re-planned)")
        return
    for event_dir in events:
        try:
            import asyncio

            _, _, result = asyncio.run(
                plan_recorded(
                    event_dir, planner, None, base, session=session if planner == "replay" else None
                )
            )
        except (AssistdError, OSError, ValueError) as exc:
            typer.echo(f"event {event_dir.name}: not re-planned: {exc}")
            continue
        if result.plan is None:
            typer.echo(
                f"event {event_dir.name} [{result.planner}]: REJECTED {result.rejection_reason}"
            )
            continue
        actions = ", ".join(
            " ".join(str(v) for v in a.model_dump().values()) for a in result.plan.actions
        )
        typer.echo(f"event {event_dir.name} [{result.planner}]: {result.outcome.upper()} {actions}")
    typer.echo(f"{len(events)} recorded events re-planned with {planner}")


def _print_event(record: dict[str, Any]) -> None:
    typer.echo(
        f"event {record['event_id']}: onset frame {record['onset_frame']} "
        f"({record['onset_t']:.2f} s), offset frame {record['offset_frame']} "
        f"({record['offset_t']:.2f} s), I- frame {record['pre_frame']}, "
        f"I+ frame {record['post_frame']}"
    )


def _print_decision(decision: Decision) -> None:
    from assistd.loop.decision_text import describe_decision

    typer.echo(
        f"decision {decision.event_id} [{decision.mode}/{decision.planner}]: "
        f"{decision.status.value.upper().replace('_', ' ')} {describe_decision(decision)}"
    )


def _run_pipeline(
    cfg: Config,
    command: str,
    session_dir: Path | None,
    duration: float | None,
    *,
    record_session: bool = True,
    events_jsonl: Path | None = None,
    plot: Path | None = None,
    rerun: Path | None = None,
    max_events: int | None = None,
    resume: bool = False,
) -> int:
    import contextlib

    from assistd import signals
    from assistd.geometry.calibration import load_for_run
    from assistd.loop.pipeline import build_pipeline
    from assistd.session.recorder import SessionRecorder

    def stopped_in_startup(reason: str, session: SessionRecorder | None) -> int:
        """A stop signal came before the pipeline ran: nothing was started, exit 0."""
        if session is not None:
            session.close("stopped")
        typer.echo(
            f"stopped by {reason} during start-up"
            + (f"; session: {session.root}" if session is not None else ""),
            err=True,
        )
        return 0

    _check_key(cfg)
    _check_operator_page(cfg)
    session: SessionRecorder | None = None
    try:
        calibration = load_for_run(cfg)  # read once, passed to every part of the run
        if cfg.camera.kind != "sim" and "nominal" in calibration.camera_file.obtained.method:
            typer.echo(
                f"warning: {cfg.calibration.dir} is the nominal design pose, not a calibration "
                "of this camera: targets may be centimetres off (assistd calibrate, or "
                "--config with calibration.dir)",
                err=True,
            )
        if events_jsonl is not None:
            events_jsonl.parent.mkdir(parents=True, exist_ok=True)
            events_jsonl.write_text("")
        # From here the start-up creates things: a signal is recorded, not raised, and the
        # start-up stops at the next step (assistd/signals.py).
        signals.hold()
        if (reason := signals.requested()) is not None:
            return stopped_in_startup(reason, None)
        session = (
            SessionRecorder.create(cfg, command, session_dir, resume=resume)
            if record_session
            else None
        )
        if (reason := signals.requested()) is not None:
            return stopped_in_startup(reason, session)
        pipeline = build_pipeline(
            cfg,
            session,
            duration_s=duration,
            events_jsonl=events_jsonl,
            trace=plot is not None,
            on_event=_print_event,
            on_decision=_print_decision,
            max_events=max_events,
            state_file=cfg.supervisor.resolved_state_file() if command == "run" else None,
            rerun_path=rerun,
            calibration=calibration,
        )
        if cfg.ui.listen is not None:
            from assistd.ui.server import add_operator_page

            add_operator_page(pipeline)
    except (AssistdError, OSError) as exc:
        error = exc if isinstance(exc, AssistdError) else ConfigError(str(exc))
        if session is not None:  # it must not stay "running"
            with contextlib.suppress(OSError):  # the error below is the one to report
                session.close("failed", str(error))
        _fail(error)
    except signals.StopRequested:  # asked twice while building: abandoned
        if session is not None:
            session.close("stopped")
        raise
    try:
        import asyncio

        code = asyncio.run(pipeline.run())
    except signals.StopRequested:  # asked twice before the supervisor's handlers took over
        if session is not None:
            session.close("stopped")
        raise
    supervisor = pipeline.supervisor
    if session is not None and supervisor.stopped_in_startup and not supervisor.failure:
        # A signal stopped it before the pipeline was ready; its final hook said "completed"
        # (a failure stays "failed": it is worth more than the stop).
        session.close("stopped")
    if supervisor.stopped_in_startup and not supervisor.failure:
        typer.echo(f"stopped by {supervisor.stop_reason} during start-up", err=True)
    if plot is not None:
        from assistd.events.monitor import EventMonitor
        from assistd.events.plot import plot_activity

        if isinstance(pipeline.trigger, EventMonitor) and pipeline.trigger.trace is not None:
            try:
                plot_activity(pipeline.trigger.trace, pipeline.event_records, cfg.monitor, plot)
            except AssistdError as exc:
                _fail(exc)
    stats = pipeline.stats
    elapsed = (stats.wall_end or 0.0) - stats.wall_start
    summary = {
        "frames": stats.frames,
        "fps": round(stats.rate(), 2),
        "seconds": round(max(elapsed, 0.0), 3),
        "dropped": pipeline.frames.stats.dropped,
        "stop_reason": pipeline.supervisor.stop_reason,
    }
    if session is not None:
        summary["session"] = str(session.root)
    if pipeline.supervisor.failure:
        summary["failure"] = pipeline.supervisor.failure
    typer.echo(
        f"{stats.frames} frames read at {summary['fps']} frames/s"
        f" ({summary['dropped']} dropped), {len(pipeline.event_records)} events"
        + (f"; session: {session.root}" if session is not None else "")
    )
    if pipeline.supervisor.failure:
        typer.echo(f"error: {pipeline.supervisor.failure}", err=True)
        if _is_bad_input(pipeline.supervisor.failure_error):
            return 2
    return code


def _check_operator_page(cfg: Config) -> None:
    """Before anything starts: the page can be served as ``[ui]`` says (its library is
    installed, its address parses, a token is there where one is needed), else one line."""
    if cfg.ui.listen is None:
        return
    try:
        from assistd.ui.server import page_token
    except ImportError as exc:
        _fail(
            ConfigError(
                f"ui.listen: the operator page needs aiohttp ({exc.name} is not installed): "
                "pip install 'assistd[ui]'"
            )
        )
    _register_secret(lambda: page_token(cfg.ui))


def record(
    config: ConfigOption,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output recording (.db3).")],
    duration: Annotated[float, typer.Option(help="Seconds to record.", min=0.1)] = 10.0,
) -> None:
    """Record the live RealSense camera of a config to a .db3 file through rs.recorder."""
    cfg = _load(config)
    _setup_logging(cfg)
    from assistd.config import RealSenseCamera

    if not isinstance(cfg.camera, RealSenseCamera):
        _fail(ConfigError(f"{config}: camera.kind must be 'realsense' to record"))
    if out.suffix != ".db3":
        _fail(ConfigError(f"--out {out}: pyrealsense2 2.58+ records .db3 files only"))
    try:
        from assistd.sources.rs_live import record_live

        frames = record_live(cfg.camera, out, duration)
    except ImportError as exc:
        _fail(
            ConfigError(f"recording needs pyrealsense2: pip install 'assistd[realsense]' ({exc})")
        )
    except AssistdError as exc:
        _fail(exc)
    typer.echo(f"recorded {frames} frames in {duration:g} s to {out}")
