"""The closed loop for fault tests: a fast simulator config, running a pipeline in-process with
a fault injector beside it, polling a daemon's state file, and checking a session afterwards.

Speed. Rendering the simulated camera bounds every closed-loop test (~30 frames a wall second
on two cores), so the configs here run the camera at 15 FPS: the same person and the same
events in half the frames. ``camera.speed`` asks for more than the machine renders; the
simulated clock (which the emulated arm runs on too) simply runs as fast as it can.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from assistd.arms.sim import SimArm
from assistd.cli import app
from assistd.config import Config, load_config
from assistd.loop.pipeline import Pipeline, build_pipeline
from assistd.session.reader import SessionReader
from assistd.session.recorder import SessionRecorder
from assistd.sim.firmware import Cmd, MyCobot280Emulator
from assistd.sources.base import FrameSource
from assistd.types import Decision

REPO = Path(__file__).resolve().parents[1]

SOLVABLE_FIRST = "sim40-01-add-solvable"
"""The person moves only the "=": the first event already makes the rules planner act."""


def write_loop_config(
    tmp_path: Path,
    *,
    planner: str = 'kind = "rules"',
    scenario: str = "demo",
    person_wait_s: float = 30.0,
    speed: float = 8.0,
    extra: str = "",
) -> Path:
    """A closed-loop config on the simulator with short timeouts everywhere.

    ``person_wait_s`` must cover a robot phase that runs to its end: after it the scene cuts to
    the next scenario (a new table), and a verification would find nothing where it was.
    """
    path = tmp_path / "loop.toml"
    path.write_text(
        f"""
[camera]
kind = "sim"
scenario = "{scenario}"
seed = 0
fps = 15
speed = {speed}
person_wait_s = {person_wait_s}

[planner]
{planner}

[arm]
kind = "sim"
reply_timeout_s = 0.5
motion_timeout_s = 10.0

[calibration]
dir = "{REPO / "calibration"}"
intrinsics_override = "intrinsics.json"

[session]
data_dir = "{tmp_path / "data"}"

[supervisor]
state_file = "{tmp_path / "run" / "state.json"}"
state_interval_s = 0.2
shutdown_timeout_s = 4.0
restart = {{ initial_s = 0.05, max_s = 0.2 }}

[logging]
format = "json"
{extra}
"""
    )
    return path


def openai_planner(
    base_url: str, *, fallback: str = "none", retries: int = 1, read_timeout_s: float = 1.0
) -> str:
    """A ``[planner]`` body for an OpenAI-compatible endpoint with test-sized timeouts."""
    return (
        f'kind = "openai"\nbase_url = "{base_url}"\nmodel = "test-vlm"\nprovider = "openai"\n'
        f"connect_timeout_s = 1.0\nread_timeout_s = {read_timeout_s}\ndeadline_s = 3.0\n"
        f"max_retries = {retries}\nretry_backoff_s = 0.05\nretry_backoff_max_s = 0.1\n"
        f'fallback = "{fallback}"'
    )


def closed_port() -> int:
    """A localhost port nothing listens on (bound, then released): connections are refused."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


Injector = Callable[[Pipeline], Awaitable[None]]


async def run_loop(
    config_path: Path,
    session_dir: Path,
    *,
    max_events: int | None = None,
    source: FrameSource | None = None,
    inject: Injector | None = None,
    timeout_s: float = 90.0,
    prepare: Callable[[Pipeline], object] | None = None,
    resume: bool = False,
) -> tuple[Pipeline, int]:
    """Build and run the pipeline of ``config_path`` with ``inject(pipeline)`` running beside
    it (a fault injector; it may end early). ``prepare(pipeline)`` runs before it starts (to
    add a stage, as the CLI adds the operator page); ``resume`` continues the session already in
    ``session_dir``. Returns the pipeline and its exit code."""
    config: Config = load_config(config_path)
    session = SessionRecorder(session_dir, config, "test", resume=resume)
    pipeline = build_pipeline(
        config,
        session,
        source=source,
        max_events=max_events,
        state_file=config.supervisor.resolved_state_file(),
    )
    if prepare is not None:
        prepare(pipeline)
    injector = asyncio.ensure_future(inject(pipeline)) if inject is not None else None
    try:
        code = await asyncio.wait_for(pipeline.run(), timeout_s)
    finally:
        if injector is not None:
            injector.cancel()
            results = await asyncio.gather(injector, return_exceptions=True)
    if injector is not None and isinstance(results[0], Exception):
        raise results[0]  # the injector's own assertion or error
    return pipeline, code


async def until(predicate: Callable[[], bool], what: str, timeout_s: float = 60.0) -> None:
    """Poll ``predicate`` on the loop until it holds; AssertionError naming ``what`` if not."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.02)


def read_state_until(
    path: Path, predicate: Callable[[dict[str, Any]], bool], what: str, timeout_s: float
) -> dict[str, Any]:
    """Poll a daemon's state file (from another process) until ``predicate`` holds."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            state: dict[str, Any] = json.loads(path.read_text())
            if predicate(state):
                return state
        except (OSError, ValueError):
            pass  # not written yet
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


def daemon_argv(config: Path, session_dir: Path, *options: str) -> list[str]:
    """The command line of a real daemon: ``python -m assistd run`` on ``config``, recording
    into ``session_dir``, with ``options`` after."""
    return [
        *(sys.executable, "-m", "assistd", "run"),
        *("--config", str(config), "--session-dir", str(session_dir)),
        *options,
    ]


def sigterm_when_ready(
    proc: subprocess.Popen[str], ready: Callable[[], object], settle_s: float = 1.0
) -> tuple[str, str, float]:
    """Once ``ready()`` returns and ``settle_s`` more have passed, SIGTERM ``proc`` and let it
    exit (10 s at most). Returns its stdout, its stderr and the seconds from the signal to its
    exit; a process still running when anything failed on the way is killed."""
    try:
        ready()
        time.sleep(settle_s)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=10)
        return stdout, stderr, time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def check_session(root: Path, status: str = "completed") -> list[Decision]:
    """The session reads back: manifest ``status``, exactly one decision per recorded event
    in event order, and ``assistd report`` renders it. Returns the decisions."""
    reader = SessionReader(root)
    assert reader.manifest["status"] == status, reader.manifest
    decisions = reader.decisions()
    events = [
        json.loads(line)["event_id"]
        for line in (root / "events.jsonl").read_text().splitlines()
        if line.strip()
    ]
    assert [d.event_id for d in decisions] == events, (events, decisions)
    result = CliRunner().invoke(app, ["report", str(root)])
    assert result.exit_code == 0, result.output
    html = (root / "report.html").read_text()
    for event_id in events:
        assert event_id in html
    return decisions


MOTION_COMMANDS = {Cmd.SEND_ANGLES, Cmd.SEND_COORDS}


def sim_arm(pipeline: Pipeline) -> SimArm:
    """The pipeline's arm, which a simulator config makes a :class:`SimArm` (to fault it)."""
    arm = pipeline.arm
    assert isinstance(arm, SimArm)
    return arm


async def until_the_arm_moves(pipeline: Pipeline) -> SimArm:
    """Wait for the robot phase and the simulated arm in motion (where a fault injector strikes
    mid-motion); returns the arm."""
    arm = sim_arm(pipeline)
    await until(lambda: pipeline.state.phase == "executing", "the robot phase", 60)
    await until(lambda: arm.emulator.snapshot().moving, "the arm moving")
    return arm


def record_stops(arm: SimArm) -> list[float]:
    """Spy on the stop the arm sends through pymycobot: the list that each call's
    ``time.monotonic()`` is appended to (the stop itself still goes out)."""
    stops: list[float] = []
    real_stop = arm._mc.stop

    def spy() -> object:
        stops.append(time.monotonic())
        return real_stop()

    arm._mc.stop = spy
    return stops


def assert_stopped_since(emulator: MyCobot280Emulator, mark: int) -> None:
    """The firmware received a stop after its ``mark``-th frame, and no motion command after
    the last stop: whatever moved when the fault came, nothing was sent moving again.

    Checked on the commands, not the emulator's motion state: with the simulated camera gone,
    the emulator's clock (the scene's) stands still, and so would any motion."""
    frames = emulator.received()[mark:]
    stops = [i for i, f in enumerate(frames) if f.cmd == Cmd.STOP]
    assert stops, f"no stop reached the firmware: {[Cmd(f.cmd).name for f in frames]}"
    late = [Cmd(f.cmd).name for f in frames[stops[-1] + 1 :] if f.cmd in MOTION_COMMANDS]
    assert not late, f"motion commanded after the last stop: {late}"
