"""The ``assistd`` command line (typer).

Results go to stdout, logs to stderr. Exit codes: 0 success, 1 the run failed, 2 bad input
(config, recording, arguments).
"""

from __future__ import annotations

import asyncio
import enum
import json
import sys
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, NoReturn

import typer

from assistd import __version__
from assistd.config import (
    Config,
    PlannerConfig,
    RecordingCamera,
    effective_config,
    load_config,
    resolve_api_key,
)
from assistd.errors import AssistdError, ConfigError, RecordingError, SessionError
from assistd.logs import configure_logging, register_secret
from assistd.types import Decision

if TYPE_CHECKING:
    from assistd.arms.base import Arm

app = typer.Typer(
    name="assistd",
    help=(
        "Event-driven proactive assistance for a tabletop robot arm: watch the workspace with "
        "an RGB-D camera, detect completed human interactions, plan with a VLM, act with the "
        "arm, verify."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain help, rewrapped to the terminal: rich markup would eat "[handeye]" and keep the
    # docstrings' own line breaks.
    rich_markup_mode=None,
)


class LogLevel(str, enum.Enum):
    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"


_log_override: list[str] = []
"""The level -v / --log-level asked for (at most one entry): it wins over every default."""


@app.callback()
def _main(
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="Log debug messages (as --log-level debug).")
    ] = False,
    log_level: Annotated[
        LogLevel | None,
        typer.Option(
            "--log-level", help="Log at this level, whatever the config's logging.level says."
        ),
    ] = None,
) -> None:
    _log_override.clear()
    if log_level is not None or verbose:
        _log_override.append(log_level.value if log_level is not None else "debug")
    _setup_logging()


ConfigOption = Annotated[
    Path,
    typer.Option("--config", "-c", help="TOML config file (see configs/).", show_default=False),
]
SessionDirOption = Annotated[
    Path | None,
    typer.Option(
        "--session-dir",
        help="Write the session here instead of <session.data_dir>/sessions/<id>.",
    ),
]


RerunOption = Annotated[
    Path | None,
    typer.Option(
        "--rerun",
        help="Log snapshots, ρ(t), object maps, targets and decisions to a Rerun .rrd file "
        "(needs the viz extra).",
    ),
]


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


def _is_bad_input(exc: BaseException | None) -> bool:
    return isinstance(exc, ConfigError | RecordingError | SessionError)


def _fail(exc: AssistdError) -> NoReturn:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2 if _is_bad_input(exc) else 1)


def _load(path: Path) -> Config:
    try:
        return load_config(path)
    except AssistdError as exc:
        _fail(exc)


def _check_key(config: Config) -> None:
    """Resolve the model key when ``config`` plans with the model: exit 2 with one line naming
    what is wrong, else register it for scrubbing. Nothing that does not plan needs it."""
    if config.planner.kind != "openai":
        return
    try:
        key = resolve_api_key(config.planner)
    except ConfigError as exc:
        _fail(exc)
    if key is not None:
        register_secret(key.get_secret_value())


def _setup_logging(config: Config | None = None, level: str | None = None) -> None:
    """Logging as the config's ``[logging]`` says, at ``level`` when a command wants its own
    default; -v / --log-level win over both."""
    default = level or (config.logging.level if config is not None else "info")
    fmt = config.logging.format if config is not None else "console"
    configure_logging(_log_override[0] if _log_override else default, fmt)


@app.command()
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
) -> None:
    """Run the daemon on the camera, arm and planner of a config file until stopped.

    SIGINT/SIGTERM stop it cleanly: the arm first, then the pipeline, then the session is
    flushed. Under systemd (Type=notify) it reports READY, WATCHDOG and STATUS.
    """
    cfg = _load(config)
    _setup_logging(cfg)
    code = _run_pipeline(cfg, "run", session_dir, duration, rerun=rerun, max_events=max_events)
    raise typer.Exit(code)


@app.command()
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
    base = _load(config) if config else Config()
    if (source / "session.json").is_file():
        _replan_session(source, base, planner.value)
        return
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
    from assistd.planning.replan import replan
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
            _, _, result = asyncio.run(
                replan(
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
    from assistd.pipeline import describe_decision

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
) -> int:
    import contextlib

    from assistd import signals
    from assistd.geometry.calibration import load_from_config
    from assistd.pipeline import build_pipeline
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
    session: SessionRecorder | None = None
    try:
        calibration = load_from_config(cfg.calibration)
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
        session = SessionRecorder.create(cfg, command, session_dir) if record_session else None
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
        )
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


@app.command()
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
        from assistd.sources.realsense import record_live

        frames = record_live(cfg.camera, out, duration)
    except ImportError as exc:
        _fail(
            ConfigError(f"recording needs pyrealsense2: pip install 'assistd[realsense]' ({exc})")
        )
    except AssistdError as exc:
        _fail(exc)
    typer.echo(f"recorded {frames} frames in {duration:g} s to {out}")


calibrate_app = typer.Typer(
    help="Calibrate to this robot: handeye (the camera to the arm's base) or symbols (the "
    "symbol reader to your own blocks). Without a subcommand, the options below run the "
    "hand-eye calibration (as 'assistd calibrate handeye').",
    invoke_without_command=True,
    no_args_is_help=True,
    rich_markup_mode=None,
)
app.add_typer(calibrate_app, name="calibrate")

PosesOption = Annotated[
    int | None,
    typer.Option("--poses", help="Poses to generate (default: handeye.poses).", min=3),
]
HandEyeOutOption = Annotated[
    Path | None,
    typer.Option("--out", "-o", help="Where to write (default: the config's camera_to_base.json)."),
]
VerifyOption = Annotated[
    bool,
    typer.Option("--verify", help="Then hover over detected table objects; report mm."),
]


@calibrate_app.callback()
def _calibrate(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option("--config", "-c", help="TOML config file (hand-eye, without a subcommand)."),
    ] = None,
    poses: PosesOption = None,
    out: HandEyeOutOption = None,
    verify: VerifyOption = False,
) -> None:
    if ctx.invoked_subcommand is not None:
        if config is not None or poses is not None or out is not None or verify:
            _fail(
                ConfigError(
                    f"options go after the subcommand: assistd calibrate "
                    f"{ctx.invoked_subcommand} --config FILE ..."
                )
            )
        return
    if config is None:
        _fail(ConfigError("assistd calibrate: --config FILE is required (see --help)"))
    _calibrate_handeye(config, poses, out, verify)


@calibrate_app.command("handeye")
def calibrate_handeye(
    config: ConfigOption,
    poses: PosesOption = None,
    out: HandEyeOutOption = None,
    verify: VerifyOption = False,
) -> None:
    """Hand-eye calibration (eye-to-hand) with the ArUco marker on the gripper ([handeye]).

    The arm visits poses spread in position and orientation; the camera finds the marker at
    each; OpenCV's solver estimates camera-to-base, written with its residuals and provenance.
    With arm.kind and camera.kind = "sim" it runs in the simulator."""
    _calibrate_handeye(config, poses, out, verify)


def _calibrate_handeye(config: Path, poses: int | None, out: Path | None, verify: bool) -> None:
    cfg = _load(config)
    _setup_logging(cfg)
    from assistd.handeye.command import run_calibration

    try:
        outcome = asyncio.run(run_calibration(cfg, poses=poses, out=out, verify_after=verify))
    except AssistdError as exc:
        _fail(exc)
    typer.echo(str(outcome))
    raise typer.Exit(0 if outcome.ok else 1)


@calibrate_app.command("symbols")
def calibrate_symbols(
    config: ConfigOption,
    labels: Annotated[
        str | None,
        typer.Option(
            "--labels",
            help='Label the blocks without asking, by table number: "1=5,2=+,3=." (. skips '
            "a block that is not a symbol block; blocks not named keep their reading, or are "
            "skipped when not read).",
        ),
    ] = None,
    yes: Annotated[
        bool,
        typer.Option(
            "--yes", "-y", help="Accept every reading without asking (unread blocks are skipped)."
        ),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Folder to store the faces in (default: symbols/ in calibration.dir, where "
            "the daemon finds them).",
        ),
    ] = None,
    image: Annotated[
        Path, typer.Option("--image", help="Where to write the marked image (PNG).")
    ] = Path("symbols-read.png"),
    warmup: Annotated[
        int, typer.Option("--warmup", help="Frames dropped before the one read.", min=0)
    ] = 10,
) -> None:
    """Teach the symbol reader your own blocks, in one step.

    Lay the blocks out on the table in view of the camera. One frame is read and parsed; the
    marked image (--image) and a numbered table show what the reader read. For each block:
    Enter accepts the reading, a symbol corrects it (0-9 + - * / =, or × ÷ −, plus minus
    times divide equals), "." skips it. Each labelled block's top face is stored as
    <folder>/<name>.png (faces of symbols not taught now are kept; of two blocks with the
    same label, the face with more contrast), then the frame is read again with them. Exit
    0 when every labelled block then reads as labelled, 1 when some do not, 2 on bad input."""

    cfg = _load(config)
    _setup_logging(cfg, level="warning")
    from assistd import teach_symbols as teach

    try:
        parsed_labels = teach.parse_labels(labels) if labels is not None else None
        ok = teach.teach_symbols(
            cfg,
            labels=parsed_labels,
            accept_all=yes,
            out=out,
            image=image,
            warmup=warmup,
            ask=lambda prompt: str(typer.prompt(prompt, default="", show_default=False)),
            say=typer.echo,
        )
    except typer.Abort:
        typer.echo("error: input ended before every block had its answer", err=True)
        raise typer.Exit(2) from None
    except AssistdError as exc:
        _fail(exc)
    raise typer.Exit(0 if ok else 1)


@app.command("check-config")
def check_config(
    file: Annotated[Path, typer.Argument(help="TOML config file to validate.")],
) -> None:
    """Validate a config file and print the effective config (secrets masked) as JSON."""
    cfg = _load(file)
    _check_key(cfg)
    typer.echo(json.dumps(effective_config(cfg), indent=2, sort_keys=True, default=str))


@app.command()
def doctor(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Also validate this config.")
    ] = None,
) -> None:
    """Check what a deployment needs: packages, libusb, cameras, serial ports, config."""
    from assistd.doctor import run_checks

    checks = run_checks(config)
    width = max(len(c.name) for c in checks)
    for check in checks:
        mark = {"ok": "ok  ", "warn": "warn", "fail": "FAIL"}[check.status]
        typer.echo(f"[{mark}] {check.name.ljust(width)}  {check.detail}")
        if check.fix and check.status != "ok":
            typer.echo(f"       {' ' * width}  fix: {check.fix}")
    failed = [c for c in checks if c.status == "fail"]
    typer.echo(f"{len(checks)} checks, {len(failed)} failed")
    raise typer.Exit(1 if failed else 0)


class EvalPlanner(str, enum.Enum):
    rules = "rules"
    openai = "openai"
    replay = "replay"


@app.command("eval")
def eval_command(
    out: Annotated[Path, typer.Option("--out", help="Where results.json, report.md go.")],
    suite: Annotated[str, typer.Option(help="Scenario suite: sim40, smoke, demo.")] = "sim40",
    modes: Annotated[
        str, typer.Option(help="Comma-separated: proposed,post_only,always_on,request_driven.")
    ] = "proposed",
    planner: Annotated[EvalPlanner, typer.Option(help="The planner under test.")] = (
        EvalPlanner.rules
    ),
    base_url: Annotated[
        str | None, typer.Option("--base-url", help="OpenAI-compatible endpoint (openai).")
    ] = None,
    model: Annotated[str | None, typer.Option(help="Model name (openai).")] = None,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Base config (planner, perception...).")
    ] = None,
    concurrency: Annotated[int, typer.Option(help="Trials run at once.", min=1)] = 1,
    limit: Annotated[
        int | None, typer.Option(help="Only the first N scenarios of the suite.", min=1)
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the scripted person and noise.")] = 0,
) -> None:
    """Reproduce the paper's evaluation in the simulator: one closed-loop trial per scenario
    and mode; writes results.json and report.md (the paper's tables beside ours), then the
    figures (skipped with a warning without the plot extra)."""
    from assistd.eval.report import write_results
    from assistd.eval.runner import EvalSettings, parse_modes, run_eval

    base = _load(config) if config else Config()
    updates: dict[str, Any] = {"kind": planner.value}
    if base_url is not None:
        updates["base_url"] = base_url
    if model is not None:
        updates["model"] = model
    try:  # validated as if written in the file (a --base-url with user:password@ is refused)
        planner_config = PlannerConfig.model_validate({**base.planner.model_dump(), **updates})
    except (ConfigError, ValueError) as exc:
        _fail(ConfigError(f"--base-url: {exc}"))
    base = base.model_copy(update={"planner": planner_config})
    _check_key(base)
    _setup_logging(base, level="warning")
    try:
        settings = EvalSettings(
            suite=suite, modes=parse_modes(modes), concurrency=concurrency, seed=seed, limit=limit
        )
        started = time.monotonic()
        trials = asyncio.run(run_eval(base, settings, out, progress=typer.echo))
        meta = {
            "suite": suite,
            "planner": planner.value,
            "model": base.planner.model if planner is EvalPlanner.openai else "-",
            "modes": ",".join(settings.modes),
            "seed": seed,
            "seconds": round(time.monotonic() - started, 1),
        }
        written = write_results(out, trials, meta)
    except (AssistdError, OSError) as exc:
        _fail(exc if isinstance(exc, AssistdError) else ConfigError(str(exc)))
    typer.echo((out / "report.md").read_text())
    typer.echo("wrote " + ", ".join(str(p) for p in written.paths))
    for warning in written.warnings:  # e.g. no figures without the plot extra; still exit 0
        typer.echo(f"warning: {warning}", err=True)


@app.command()
def report(
    session: Annotated[Path, typer.Argument(help="A session directory.")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Where to write (default SESSION/report.html).")
    ] = None,
) -> None:
    """Write a static HTML page of a session: each event's snapshots, plan, reasoning, outcome."""
    from assistd.session.report import write_report

    try:
        path = write_report(session, out)
    except (AssistdError, OSError) as exc:
        _fail(exc if isinstance(exc, AssistdError) else SessionError(str(exc)))
    typer.echo(f"wrote {path}")


@app.command()
def status(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Read state_file from this config.")
    ] = None,
    state_file: Annotated[
        Path | None, typer.Option("--state-file", help="The daemon's state file.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the raw state as JSON.")] = False,
) -> None:
    """Show a running daemon's phase, last event and decision, arm and counters.

    Exit 0 when the daemon is running and publishing; 1 when it is stale, dead, stopped or
    there is no state to read."""
    from assistd.config import state_file_candidates
    from assistd.state import StateError, describe, health, read_state

    path = state_file or (_load(config).supervisor.resolved_state_file() if config else None)
    if path is None:
        candidates = state_file_candidates()
        path = next((p for p in candidates if p.exists()), None)
        if path is None:
            _fail(
                StateError(
                    "no state file in "
                    + ", ".join(str(p) for p in candidates)
                    + "; is assistd running? (systemd: `systemctl status assistd`; otherwise "
                    "pass --state-file or --config)"
                )
            )
    try:
        state = read_state(path)
    except AssistdError as exc:
        _fail(exc)
    # Which file answered goes to stderr with --json, so stdout stays one JSON document.
    typer.echo(f"state file: {path}", err=json_out)
    typer.echo(json.dumps(state, indent=2, sort_keys=True) if json_out else describe(state))
    raise typer.Exit(0 if health(state) == "ok" else 1)


sim_app = typer.Typer(help="The simulated workspace: scenarios, pictures, recordings.")
app.add_typer(sim_app, name="sim")


@sim_app.command("list")
def sim_list(
    suite: Annotated[str, typer.Option(help="Suite: sim40, smoke or demo.")] = "sim40",
) -> None:
    """List a suite's scenarios with their label and expected result."""
    from assistd.sim.scenarios import suite as load_suite

    try:
        scenarios = load_suite(suite)
    except (AssistdError, KeyError, ValueError) as exc:
        _fail(ConfigError(f"--suite {suite}: {exc}"))
    for scenario in scenarios:
        typer.echo(f"{scenario.id:32s} {scenario.label:10s} {scenario.expression}")


@sim_app.command("export")
def sim_export(
    scenario: Annotated[str, typer.Option(help="Scenario id or suite name.")] = "demo",
    out: Annotated[Path, typer.Option("--out", "-o", help="Recording to write (.db3).")] = Path(
        "sim.db3"
    ),
    seconds: Annotated[
        float | None, typer.Option(help="Length; default: the whole scenario.", min=0.1)
    ] = None,
    fps: Annotated[int, typer.Option(min=1, max=90)] = 30,
    scale: Annotated[
        float,
        typer.Option(
            help="Frame scale: 0.5 gives 320x240 (a .db3 of 640x480 noisy "
            "frames costs ~0.7 MB a frame).",
            min=0.05,
            max=1.0,
        ),
    ] = 1.0,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Write a scenario as a RealSense recording, with its ground truth beside it (.truth.json)."""
    from assistd.sim.export import export_scenario

    try:
        truth = export_scenario(scenario, out, fps=fps, seconds=seconds, seed=seed, scale=scale)
    except (KeyError, ValueError) as exc:
        _fail(ConfigError(f"--scenario {scenario}: {exc}"))
    except AssistdError as exc:
        _fail(exc)
    changes = sum(1 for a in truth.actions if a.world_changed)
    typer.echo(
        f"wrote {out}: {len(truth.frames)} frames of {truth.width}x{truth.height} at {fps} FPS, "
        f"{changes} world-changing actions"
    )


@sim_app.command("snapshot")
def sim_snapshot(
    scenario: Annotated[str, typer.Option(help="Scenario id or suite name.")] = "demo",
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")] = Path("sim.png"),
    state: Annotated[
        str, typer.Option(help="initial or final (after the person acted).")
    ] = "final",
    seed: Annotated[int, typer.Option(help="Noise seed.")] = 0,
) -> None:
    """Render a scenario's colour and depth side by side to a PNG."""
    from assistd.sim.snapshot import write_snapshot

    if state not in ("initial", "final"):
        _fail(ConfigError(f"--state {state!r}: expected 'initial' or 'final'"))
    try:
        path = write_snapshot(
            scenario, out, state="final" if state == "final" else "initial", seed=seed
        )
    except (AssistdError, KeyError, ValueError) as exc:
        _fail(ConfigError(f"--scenario {scenario}: {exc}"))
    typer.echo(f"wrote {path}")


bench_app = typer.Typer(help="Speed benchmarks on simulated footage, one core.")
app.add_typer(bench_app, name="bench")
JsonOption = Annotated[bool, typer.Option("--json", help="Print the figures as one JSON object.")]


@bench_app.command("monitor")
def bench_monitor_cmd(
    json_out: JsonOption = False,
    frames: Annotated[int | None, typer.Option(help="Limit the footage to N frames.")] = None,
) -> None:
    """The event monitor (640×480 RGB-D in, decisions out) against full-resolution Farneback."""
    from assistd.bench.monitor import bench_monitor

    _setup_logging(level="warning")  # the monitor's per-event lines would drown the figures
    result = bench_monitor(max_frames=frames)
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"monitor:   {result['monitor_fps']:8.1f} frames/s "
        f"({result['monitor_ms_per_frame']} ms/frame), {result['monitor_events']} events\n"
        f"farneback: {result['farneback_fps']:8.1f} frames/s "
        f"({result['farneback_ms_per_frame']} ms/frame), {result['farneback_events']} events\n"
        f"speed-up {result['speedup']}x over {result['frames']} frames of "
        f"{result['resolution']}; same events: {result['same_events']}"
    )


@bench_app.command("sim")
def bench_sim_cmd(json_out: JsonOption = False) -> None:
    """Simulator rendering speed at 640×480 with the person in view."""
    from assistd.bench.monitor import bench_sim

    _setup_logging(level="warning")
    result = bench_sim()
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"sim: {result['sim_fps']} frames/s at {result['resolution']} "
        f"({result['ms_per_frame']} ms/frame, {result['real_time_factor_at_30fps']}x real time)"
    )


class SegmentBackend(str, enum.Enum):
    depth = "depth"
    fastsam = "fastsam"


@bench_app.command("segment")
def bench_segment_cmd(
    json_out: JsonOption = False,
    backend: Annotated[
        SegmentBackend, typer.Option(help="Segmenter to time.")
    ] = SegmentBackend.depth,
    weights: Annotated[
        Path | None, typer.Option(help="FastSAM weights file (the fastsam backend).")
    ] = None,
    device: Annotated[str, typer.Option(help="cpu, cuda or cuda:N (the fastsam backend).")] = "cpu",
    frames: Annotated[int | None, typer.Option(help="Only the first N scenes.", min=1)] = None,
) -> None:
    """Parsing of 640×480 simulator scenes: ms per frame, recall/precision, grasp error."""
    from assistd.bench.segment import bench_segment

    _setup_logging(level="warning")
    try:
        r = bench_segment(backend.value, weights=weights, device=device, frames=frames)
    except AssistdError as exc:
        _fail(exc)
    if json_out:
        typer.echo(json.dumps(r))
        return
    typer.echo(
        f"{r['backend']}: segment {r['segment_ms_mean']} ms/frame (p95 {r['segment_ms_p95']}, "
        f"max {r['segment_ms_max']}), whole parse {r['parse_ms_mean']} ms/frame, "
        f"{r['frames']} frames of {r['resolution']}, one core\n"
        f"instances: recall {r['recall']}, precision {r['precision']} over {r['blocks']} "
        f"blocks, mean IoU {r['mean_iou']}\n"
        f"grasp point error: mean {r['grasp_error_mm_mean']} mm, p95 {r['grasp_error_mm_p95']} "
        f"mm, max {r['grasp_error_mm_max']} mm (base frame)\n"
        f"symbols: {r['symbol_accuracy']} correct on {r['symbols_legible']} legible "
        f"({r['symbols_misread']} misread, the rest abstained); "
        f"{r['occluded_abstained']}/{r['symbols_occluded']} occluded abstained, "
        f"{r['occluded_misread']} misread"
    )


@bench_app.command("symbols")
def bench_symbols_cmd(
    json_out: JsonOption = False,
    scenes: Annotated[
        int, typer.Option(help="Scenes per face and distance (half upright, half turned).", min=1)
    ] = 4,
    face: Annotated[
        list[str] | None, typer.Option("--face", help="Only this face (repeatable).")
    ] = None,
) -> None:
    """The default symbol reader on blocks printed in held-out fonts, at 0.5–0.7 m."""
    from assistd.bench.symbols import bench_symbols

    _setup_logging(level="warning")
    try:
        r = bench_symbols(faces=face, scenes=scenes)
    except ValueError as exc:
        _fail(ConfigError(str(exc)))
    if json_out:
        typer.echo(json.dumps(r))
        return
    width = max(len(name) for name in r["faces"])
    typer.echo(f"{'face'.ljust(width)}  blocks   read  misread  abstained")
    for name, c in [*r["faces"].items(), ("all", r["all"])]:
        typer.echo(
            f"{name.ljust(width)}  {c['blocks']:6d}  {c['read_share']:6.1%}  "
            f"{c['misread_share']:6.2%}  {c['abstained']:9d}"
        )
    typer.echo(
        f"per block (rectified crop to answer, one core): median {r['ms_per_block_median']} ms, "
        f"p95 {r['ms_per_block_p95']} ms; distances {r['distances_m']} m"
    )
    for what, n in sorted(r["misreads"].items()):
        typer.echo(f"misread: {what} ×{n}")


class PlanPlannerChoice(str, enum.Enum):
    rules = "rules"
    openai = "openai"
    replay = "replay"


class PlanModeChoice(str, enum.Enum):
    proposed = "proposed"
    post_only = "post_only"
    always_on = "always_on"
    request_driven = "request_driven"


@app.command("plan")
def plan_event(
    event_dir: Annotated[Path, typer.Argument(help="An event directory (e.g. a session's).")],
    planner: Annotated[
        PlanPlannerChoice, typer.Option(help="rules, openai (any OpenAI-compatible VLM), replay.")
    ] = PlanPlannerChoice.rules,
    mode: Annotated[
        PlanModeChoice | None, typer.Option(help="Default: planner.mode of the config.")
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="Planner and calibration settings (default: built-in, ./calibration).",
        ),
    ] = None,
    session: Annotated[
        Path | None, typer.Option(help="replay: the session to answer from (default: EVENT_DIR).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Write request.json, response.json, plan.json here.")
    ] = None,
) -> None:
    """Re-plan one recorded event: print the request, the raw answer and the plan or rejection.

    Exit codes: 0 a validated plan (acting or waiting), 1 rejected, 2 bad input.
    """
    from assistd.planning.replan import replan, report

    cfg = _load(config) if config else Config()
    _check_key(
        cfg.model_copy(update={"planner": cfg.planner.model_copy(update={"kind": planner.value})})
    )
    try:
        event, request, result = asyncio.run(
            replan(
                event_dir,
                planner.value,
                mode.value if mode else None,
                cfg,
                session=session,
                out=out,
            )
        )
    except AssistdError as exc:
        _fail(exc)
    typer.echo(report(event, request, result))
    raise typer.Exit(0 if result.ok else 1)


# --- assistd arm: bring-up (assistd.arm_command) -------------------------------------

arm_app = typer.Typer(
    help="Arm bring-up with the controller's own code: status, home, gripper, pick-place. "
    "Which arm: --sim the firmware emulator, --port P the myCobot on P, else the config's "
    "arm.kind; kind none is a dry run that says DRY RUN and moves nothing.",
    no_args_is_help=True,
)
app.add_typer(arm_app, name="arm")


@dataclass(frozen=True)
class _ArmOptions:
    config: Config
    port: str | None
    baud: int | None

    @property
    def dry_run(self) -> bool:
        return self.config.arm.kind == "none"


@arm_app.callback()
def _arm_options(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Arm, calibration and safety settings (default: built-in)."
        ),
    ] = None,
    port: Annotated[
        str | None,
        typer.Option(help="Serial port of the myCobot to drive (default: arm.port of --config)."),
    ] = None,
    baud: Annotated[
        int | None, typer.Option(help="Baud rate (default: arm.baud; JetCobot 1000000).", min=1)
    ] = None,
    sim: Annotated[
        bool, typer.Option("--sim", help="Use the firmware emulator (arm.kind = sim).")
    ] = False,
) -> None:
    cfg = _load(config) if config else Config()
    kind = "sim" if sim else "mycobot" if port is not None else cfg.arm.kind
    cfg = cfg.model_copy(update={"arm": cfg.arm.model_copy(update={"kind": kind})})
    _setup_logging(cfg)
    ctx.obj = _ArmOptions(cfg, port, baud)


def _arm_run(
    ctx: typer.Context, command: Callable[[_ArmOptions, Arm | None], Coroutine[Any, Any, object]]
) -> None:
    """Run one bring-up command: exit 0 with its report, 1 when the arm failed, 2 on bad input
    (config, calibration, a target the safety limits refuse). A dry run (arm.kind "none")
    says DRY RUN before and after, and prints the commands it would have sent, not a report
    of motion that never happened."""
    from assistd.arms.dry_run import DryRunArm
    from assistd.errors import ArmError
    from assistd.execution.primitives import SafetyViolation

    options: _ArmOptions = ctx.obj
    dry = DryRunArm() if options.dry_run else None
    if dry is not None:
        typer.echo(
            "DRY RUN: arm.kind is none, so nothing is sent to any arm "
            "(--port P drives the myCobot on P, --sim the emulator)"
        )

    async def go() -> object:
        if dry is not None:
            await dry.connect()
        return await command(options, dry)

    try:
        result = asyncio.run(go())
    except SafetyViolation as exc:
        typer.echo(f"error: refused before moving: {exc}", err=True)
        raise typer.Exit(2) from None
    except ArmError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except AssistdError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        typer.echo("interrupted: the arm was told to stop", err=True)
        raise typer.Exit(130) from None
    if dry is None:
        typer.echo(str(result))
        return
    sent = "\n".join(f"  {line}" for line in dry.described) or "  (none)"
    typer.echo(
        f"DRY RUN: nothing moved and nothing was measured; would have sent "
        f"{len(dry.commands)} command(s):\n{sent}"
    )


@arm_app.command("status")
def arm_status_cmd(ctx: typer.Context) -> None:
    """Connect and print angles, tool pose, gripper and power."""
    from assistd.arm_command import arm_status

    _arm_run(ctx, lambda o, arm: arm_status(o.config, arm, port=o.port, baud=o.baud))


@arm_app.command("home")
def arm_home_cmd(ctx: typer.Context) -> None:
    """Go to the observation pose (out of the camera's view of the work area)."""
    from assistd.arm_command import arm_home

    _arm_run(ctx, lambda o, arm: arm_home(o.config, arm, port=o.port, baud=o.baud))


class GripperAction(str, enum.Enum):
    open = "open"
    close = "close"


@arm_app.command("gripper")
def arm_gripper_cmd(
    ctx: typer.Context,
    action: Annotated[GripperAction, typer.Argument(help="open or close")],
) -> None:
    """Open or close the gripper."""
    from assistd.arm_command import arm_gripper

    which: Literal["open", "close"] = "open" if action is GripperAction.open else "close"
    _arm_run(ctx, lambda o, arm: arm_gripper(o.config, which, arm, port=o.port, baud=o.baud))


@arm_app.command("pick-place")
def arm_pick_place_cmd(
    ctx: typer.Context,
    source: Annotated[
        str, typer.Option("--from", help="Pick at X,Y: base-frame millimetres on the table.")
    ],
    target: Annotated[str, typer.Option("--to", help="Place at X,Y (base-frame mm).")],
) -> None:
    """Pick at --from and place at --to with the controller's primitives (checked first)."""
    from assistd.arm_command import arm_pick_place, parse_xy

    try:
        source_mm, target_mm = parse_xy(source), parse_xy(target)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    _arm_run(
        ctx,
        lambda o, arm: arm_pick_place(
            o.config, source_mm, target_mm, arm, port=o.port, baud=o.baud
        ),
    )


@bench_app.command("execution")
def bench_execution_cmd(
    json_out: JsonOption = False,
    seeds: Annotated[int, typer.Option(help="Seeds per scenario.", min=1)] = 1,
    limit: Annotated[int | None, typer.Option(help="Only the first N scenarios.", min=1)] = None,
) -> None:
    """Robot-phase success rate in the simulator, without and with retries."""
    from assistd.bench.execution import bench_execution

    _setup_logging(level="error")
    result = asyncio.run(bench_execution(seeds=tuple(range(seeds)), limit=limit))
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"{result['scenarios']} scenarios × {len(result['seeds'])} seeds, "
        f"clock ×{result['clock_rate']:g}"
    )
    for condition in result["conditions"]:
        for key, figures in condition.items():
            if key.startswith("retries_"):
                typer.echo(
                    f"{condition['physics']}, {key.replace('_', ' ')}: "
                    f"{figures['verified']}/{figures['executed']} verified "
                    f"({figures['success_rate']}), refused by grounding "
                    f"{figures['refused_by_grounding']}, failures {figures['failures']}"
                )


@bench_app.command("pipeline")
def bench_pipeline_cmd(
    json_out: JsonOption = False,
    events: Annotated[int, typer.Option(help="Decisions to run the loop for.", min=1)] = 8,
    speed: Annotated[
        float, typer.Option(help="Simulated seconds per wall second (1: 30 FPS real time).")
    ] = 1.0,
    scenario: Annotated[str, typer.Option(help="Scenario or suite the person starts with.")] = (
        "sim40"
    ),
    seed: Annotated[int, typer.Option(help="Simulation seed.")] = 0,
    suite: Annotated[
        str, typer.Option(help="Suite whose decision points compare proposed and always-on.")
    ] = "demo",
    trials: Annotated[
        int | None, typer.Option(help="Only the suite's first N scenarios (0: skip).", min=0)
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Keep the session and trials here (default: a temp dir).")
    ] = None,
) -> None:
    """The closed loop, zero-latency planner: overhead to the arm, loop lag, payload, calls."""
    from assistd.bench.pipeline import bench_pipeline

    _setup_logging(level="error")
    r = asyncio.run(
        bench_pipeline(
            events=events,
            speed=speed,
            scenario=scenario,
            seed=seed,
            suite=suite,
            trials=trials,
            out=out,
        )
    )
    if json_out:
        typer.echo(json.dumps(r))
        return
    o, st, lag, busy = (
        r["local_overhead_ms"],
        r["overhead_stages_ms"],
        r["loop_lag"],
        r["loop_lag_deciding"],
    )
    statuses = ", ".join(f"{k} {v}" for k, v in r["by_status"].items())
    typer.echo(
        f"{r['decisions']} decisions ({statuses}) in {r['wall_s']} s wall, "
        f"{r['simulated_s']} s simulated, {r['fps']} frames/s, {r['frames_dropped']} dropped; "
        f"stopped: {r['stop_reason']}\n"
        f"local overhead, event → first arm command: p50 {o['p50']} ms, max {o['max']} ms "
        f"over {o['n']} decisions that moved the arm (target ≤ 100 ms)\n"
        "  stages p50: " + ", ".join(f"{name} {fig['p50']}" for name, fig in st.items()) + " ms\n"
        f"event → decision without the arm: p50 {r['decision_without_arm_ms']['p50']} ms, "
        f"max {r['decision_without_arm_ms']['max']} ms; planner p50 "
        f"{r['planner_latency_ms']['p50']} ms\n"
        f"event-loop lag: p50 {lag['p50_ms']} ms, p99 {lag['p99_ms']} ms, max {lag['max_ms']} ms; "
        f"while deciding p50 {busy['p50_ms']}, p99 {busy['p99_ms']} ms (target p99 ≤ 20 ms)\n"
        f"payload per decision: p50 {r['payload_bytes']['p50']:.0f} B, max "
        f"{r['payload_bytes']['max']:.0f} B (event directory p50 "
        f"{r['event_dir_bytes']['p50']:.0f} B)\n"
        f"planner calls per decision: {r['planner_calls_per_decision']}, exactly one each: "
        f"{r['one_planner_call_per_decision']}"
    )
    points = r.get("calls_per_decision_point")
    if points:
        for mode in ("proposed", "always_on"):
            m = points[mode]
            typer.echo(
                f"{points['suite']} decision points, {mode}: planner calls mean "
                f"{m['calls']['mean']}, max {m['calls']['max']} over {m['trials']} trials; "
                f"payload mean {m['payload_bytes']['mean']:.0f} B per decision point"
            )


@bench_app.command("soak")
def bench_soak_cmd(
    json_out: JsonOption = False,
    minutes: Annotated[
        float, typer.Option(help="Simulated minutes to run the loop for.", min=0.1)
    ] = 30.0,
    speed: Annotated[
        float, typer.Option(help="Simulated seconds per wall second asked of the camera.")
    ] = 20.0,
    scenario: Annotated[str, typer.Option(help="Scenario or suite the person starts with.")] = (
        "sim40"
    ),
    seed: Annotated[int, typer.Option(help="Simulation seed.")] = 0,
    wall_limit: Annotated[
        float | None, typer.Option(help="Stop after this many wall-clock minutes anyway.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Keep the session here (default: a temp dir).")
    ] = None,
) -> None:
    """The daemon on accelerated simulated time: memory, loop lag, dropped frames, tasks."""
    from assistd.bench.pipeline import bench_soak

    _setup_logging(level="error")
    r = asyncio.run(
        bench_soak(
            minutes=minutes,
            speed=speed,
            scenario=scenario,
            seed=seed,
            wall_limit_s=None if wall_limit is None else 60.0 * wall_limit,
            out=out,
        )
    )
    if json_out:
        typer.echo(json.dumps(r))
        return
    rss, lag = r["rss"], r["loop_lag"]
    statuses = ", ".join(f"{k} {v}" for k, v in r["by_status"].items())
    typer.echo(
        f"{r['simulated_min']} simulated min in {r['wall_min']} wall min "
        f"({r['real_time_factor']}x real time); stopped: {r['stop_reason']}\n"
        f"{r['decisions']} decisions ({statuses}), {r['frames']} frames, "
        f"{r['frames_dropped']} dropped\n"
        f"resident memory: {rss.get('first_frame_mb')} MB at the first frame, "
        f"{rss.get('warm_mb')} MB warm ({rss.get('warm_at_sim_min')} sim min), "
        f"{rss.get('end_mb')} MB at the end, max {rss.get('max_mb')} MB: growth "
        f"{rss.get('growth_mb')} MB since warm, trend {rss.get('trend_mb_per_30_sim_min')} MB "
        f"per 30 sim min (target ≤ 20 MB)\n"
        f"event-loop lag: p50 {lag['p50_ms']} ms, p99 {lag['p99_ms']} ms, max {lag['max_ms']} ms\n"
        f"tasks alive: {r['tasks_alive_before']} before, {r['tasks_alive_after']} after; "
        f"threads: {r['threads_before'] or 'none'} before, {r['threads_after'] or 'none'} after"
    )


@app.command()
def version() -> None:
    """Print the assistd version."""
    typer.echo(f"assistd {__version__} (Python {sys.version.split()[0]})")


def main() -> None:
    from assistd import signals

    # First: SIGINT/SIGTERM while `run` starts up are a clean stop (see assistd/signals.py).
    signals.arm_for(sys.argv[1:])
    try:
        from assistd.allocator import tune_malloc

        tune_malloc()  # before the daemon's threads start their arenas (assistd/allocator.py)
        app()
    except signals.StopRequested as stop:
        signals.exit_stopped(stop)
