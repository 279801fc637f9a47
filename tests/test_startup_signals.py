"""SIGTERM and SIGINT while ``assistd run`` starts up (issue 19): real processes, real signals.

Whenever the signal comes — importing the command line, building the pipeline, bringing the
arm up — the daemon exits 0 without a traceback, and a session it created is closed as
``"stopped"``. (Python's defaults: status 143 for SIGTERM, a KeyboardInterrupt traceback and
130 for SIGINT, and a session left ``"running"``.)

The early moments start the command through :func:`assistd.signals.main`, the entry point
that arms the handlers before the command line is imported (~0.4 s here); the later ones
through ``python -m assistd``, by then well inside :func:`assistd.cli.main`.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from assistd import signals
from assistd.config import SupervisorConfig
from assistd.loop.supervisor import Stage, Supervisor
from tests.loop_helpers import read_state_until, write_loop_config

EARLY_ENTRY = [sys.executable, "-c", "from assistd.signals import main; main()"]
MODULE_ENTRY = [sys.executable, "-m", "assistd"]


def run_and_signal(
    tmp_path: Path,
    entry: list[str],
    sig: signal.Signals,
    wait: Callable[[subprocess.Popen[str], Path], None],
) -> tuple[int, str, Path]:
    """Start ``assistd run`` on the simulator, ``wait``, send ``sig``; exit status, stderr and
    the session directory."""
    config = write_loop_config(tmp_path)
    session = tmp_path / "session"
    proc = subprocess.Popen(
        [*entry, "run", "--config", str(config), "--session-dir", str(session)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        wait(proc, session)
        assert proc.poll() is None, "the daemon ended before the signal"
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, stderr, session


def assert_clean_stop(code: int, stderr: str, session: Path, *, session_made: bool | None) -> None:
    """Exit 0, no traceback; the session, if any (``session_made`` None: either), stopped."""
    assert code == 0, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    manifest = session / "session.json"
    if session_made is not None:
        assert manifest.exists() is session_made, stderr[-3000:]
    if manifest.exists():
        record = json.loads(manifest.read_text())
        assert record["status"] == "stopped", record
        assert record["ended_at"] is not None


def after(seconds: float) -> Callable[[subprocess.Popen[str], Path], None]:
    return lambda _proc, _session: time.sleep(seconds)


def until_session(extra_s: float = 0.0) -> Callable[[subprocess.Popen[str], Path], None]:
    def wait(proc: subprocess.Popen[str], session: Path) -> None:
        deadline = time.monotonic() + 60
        while not (session / "session.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "no session appeared"
            time.sleep(0.005)
        time.sleep(extra_s)

    return wait


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
@pytest.mark.parametrize("seconds", [0.1, 0.3, 0.8])
def test_a_signal_in_the_first_second_stops_cleanly(
    tmp_path: Path, sig: signal.Signals, seconds: float
) -> None:
    code, stderr, session = run_and_signal(tmp_path, EARLY_ENTRY, sig, after(seconds))
    assert_clean_stop(code, stderr, session, session_made=None)
    assert f"stopped by signal {sig.name} during start-up" in stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_a_signal_just_after_the_session_appears_closes_it_as_stopped(
    tmp_path: Path, sig: signal.Signals
) -> None:
    code, stderr, session = run_and_signal(tmp_path, MODULE_ENTRY, sig, until_session())
    assert_clean_stop(code, stderr, session, session_made=True)


def test_a_signal_while_the_pipeline_is_built_stops_the_supervisor_before_any_stage(
    tmp_path: Path,
) -> None:
    code, stderr, session = run_and_signal(
        tmp_path, MODULE_ENTRY, signal.SIGTERM, until_session(0.3)
    )
    assert_clean_stop(code, stderr, session, session_made=True)
    logs = [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]
    names = [e.get("event") for e in logs]
    if "stop requested" in names:  # the supervisor ran (else the start-up saw it first)
        # It started nothing: no frame source, no arm bring-up to cancel half way.
        assert "source started" not in names and "arm connected" not in names, names


def test_a_signal_while_the_arm_is_brought_up_stops_before_ready(tmp_path: Path) -> None:
    state_file = tmp_path / "run" / "state.json"

    def connecting(_proc: subprocess.Popen[str], _session: Path) -> None:
        read_state_until(
            state_file, lambda s: s.get("arm_status") == "connecting", "the arm bring-up", 60
        )

    code, stderr, session = run_and_signal(tmp_path, MODULE_ENTRY, signal.SIGINT, connecting)
    assert_clean_stop(code, stderr, session, session_made=True)
    assert "pipeline ready" not in stderr


# --- in process -------------------------------------------------------------------------------


def test_only_the_daemon_command_is_armed() -> None:
    assert signals.command_of(["--log-level", "debug", "run", "--config", "x"]) == "run"
    assert signals.command_of(["-v", "arm", "status"]) == "arm"
    assert signals.command_of(["--log-level=info", "replay", "x.db3"]) == "replay"
    assert signals.command_of(["--help"]) is None


async def test_a_stop_recorded_before_the_supervisor_ran_starts_no_stage() -> None:
    started: list[str] = []
    order: list[str] = []

    async def stage() -> None:
        started.append("monitor")
        await asyncio.Event().wait()

    async def hook(name: str) -> None:
        order.append(name)

    sup = Supervisor(SupervisorConfig(shutdown_timeout_s=1.0))
    sup.add_stage(Stage("monitor", stage))
    sup.on_shutdown("arm.stop", lambda: hook("arm.stop"))
    sup.on_final("session.close", lambda: hook("session.close"))
    signals.request("signal SIGTERM")
    try:
        await asyncio.wait_for(sup.run(), 3)
    finally:
        signals.clear()
    assert started == []
    assert order == ["arm.stop", "session.close"]
    assert sup.stop_reason == "signal SIGTERM" and sup.stopped_in_startup
    assert sup.failure is None


def test_a_stop_a_library_wrapped_is_still_a_clean_stop(capsys: pytest.CaptureFixture[str]) -> None:
    # Seen in CI: SIGTERM landed in scipy's pybind11 module initialisation, which raised
    # "ImportError: initialization failed" from the StopRequested. (The wrapping is mocked
    # here by raising it so: the signal's timing cannot be chosen.)
    with pytest.raises(SystemExit) as exit_info, signals.stops_cleanly():
        try:
            raise signals.StopRequested("signal SIGTERM")
        except signals.StopRequested as stop:
            raise ImportError("initialization failed") from stop
    assert exit_info.value.code == 0
    assert "assistd: stopped by signal SIGTERM during start-up" in capsys.readouterr().err


def test_an_error_with_no_stop_behind_it_goes_on_up() -> None:
    with pytest.raises(ImportError, match="no such module"), signals.stops_cleanly():
        try:
            raise KeyError("unrelated")
        except KeyError as unrelated:
            raise ImportError("no such module") from unrelated
