"""Supervision: restarts with backoff, fatal stages, ordered bounded shutdown, sd_notify."""

from __future__ import annotations

import asyncio
import itertools
import time
from pathlib import Path

import pytest

from assistd.config import Backoff, SupervisorConfig
from assistd.errors import RecordingError
from assistd.loop.supervisor import Crash, ExitCode, Stage, Supervisor
from assistd.sdnotify import Notifier
from tests.notify_socket import NotifySocket

FAST = SupervisorConfig(
    restart=Backoff(initial_s=0.01, max_s=0.05), shutdown_timeout_s=1.0, max_restarts=5
)


async def forever() -> None:
    await asyncio.Event().wait()


async def test_a_crashing_source_is_restarted_with_backoff() -> None:
    starts: list[float] = []

    async def flaky() -> None:
        starts.append(time.monotonic())
        if len(starts) < 4:
            raise RuntimeError("camera unplugged")

    sup = Supervisor(FAST)
    stage = sup.add_stage(Stage("capture", flaky, on_crash=Crash.RESTART))
    assert await sup.run() is ExitCode.OK
    assert stage.restarts == 3
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    # 0.01, 0.02, 0.04 s: each wait at least the backoff, and growing.
    assert gaps[0] >= 0.01 and gaps[1] >= 0.02 and gaps[2] >= 0.04
    assert sup.failure is None


async def test_an_arm_crash_stops_the_daemon_and_shutdown_runs_in_order() -> None:
    order: list[str] = []

    async def arm() -> None:
        await asyncio.sleep(0.02)
        raise RuntimeError("serial port vanished")

    async def monitor() -> None:
        try:
            await forever()
        finally:
            order.append("monitor cancelled")

    async def stop_arm() -> None:
        order.append("arm stopped")

    async def flush() -> None:
        order.append("session flushed")

    sup = Supervisor(FAST)
    sup.add_stage(Stage("arm", arm, on_crash=Crash.STOP))
    sup.add_stage(Stage("monitor", monitor))
    sup.on_shutdown("arm.stop", stop_arm)
    sup.on_final("session", flush)
    assert await sup.run() is ExitCode.STAGE_FAILED
    assert order == ["arm stopped", "monitor cancelled", "session flushed"]
    assert sup.failure is not None and "serial port vanished" in sup.failure


async def test_a_fatal_error_is_not_retried() -> None:
    calls = 0

    async def broken_recording() -> None:
        nonlocal calls
        calls += 1
        raise RecordingError("x.db3: truncated")

    sup = Supervisor(FAST)
    sup.add_stage(Stage("capture", broken_recording, fatal=(RecordingError,)))
    assert await sup.run() is ExitCode.STAGE_FAILED
    assert calls == 1
    assert sup.failure == "stage 'capture' crashed: x.db3: truncated"


async def test_a_stage_that_keeps_crashing_stops_the_daemon() -> None:
    async def always_fails() -> None:
        raise RuntimeError("boom")

    sup = Supervisor(FAST)
    stage = sup.add_stage(Stage("capture", always_fails))
    assert await sup.run() is ExitCode.STAGE_FAILED
    assert stage.restarts == FAST.max_restarts
    assert sup.failure is not None and "crashed 6 times" in sup.failure


async def test_background_stages_do_not_keep_the_daemon_alive() -> None:
    sup = Supervisor(FAST)
    sup.add_stage(Stage("work", lambda: asyncio.sleep(0.01)))
    sup.add_stage(Stage("timer", forever, background=True))
    assert await asyncio.wait_for(sup.run(), 2) is ExitCode.OK
    assert sup.stop_reason == "all stages finished"


async def test_request_stop_ends_a_running_daemon() -> None:
    sup = Supervisor(FAST)
    sup.add_stage(Stage("monitor", forever))
    asyncio.get_running_loop().call_later(0.05, sup.request_stop, "test")
    assert await asyncio.wait_for(sup.run(), 2) is ExitCode.OK
    assert sup.stop_reason == "test"


async def test_shutdown_is_bounded_when_a_hook_hangs() -> None:
    sup = Supervisor(SupervisorConfig(shutdown_timeout_s=0.3))
    sup.add_stage(Stage("monitor", forever))
    sup.on_shutdown("arm.stop", forever)
    sup.request_stop("test")
    started = time.monotonic()
    await sup.run()
    assert time.monotonic() - started < 1.0


async def test_sd_notify_ready_watchdog_status_stopping(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sock = NotifySocket(tmp_path)
    monkeypatch.setenv("NOTIFY_SOCKET", sock.path)
    monkeypatch.setenv("WATCHDOG_USEC", "100000")  # ping every 50 ms
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    ready = asyncio.Event()

    async def camera() -> None:
        await asyncio.sleep(0.05)
        ready.set()
        await forever()

    sup = Supervisor(FAST, Notifier())
    sup.add_stage(Stage("capture", camera, ready=ready))
    sup.set_status(lambda: "frames=42")
    asyncio.get_running_loop().call_later(0.4, sup.request_stop, "test")
    await sup.run()
    sup.notifier.close()
    messages = sock.receive(0.1)
    sock.close()
    ready_at = messages.index("READY=1\nSTATUS=frames=42")
    assert messages[ready_at + 1 :].count("WATCHDOG=1") >= 3, "pings go on after READY"
    assert messages.count("WATCHDOG=1") >= 5
    assert "STATUS=frames=42" in messages
    assert messages[-1] == "STOPPING=1"


async def test_ready_waits_for_every_ready_gate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sock = NotifySocket(tmp_path)
    monkeypatch.setenv("NOTIFY_SOCKET", sock.path)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    never_ready = asyncio.Event()
    sup = Supervisor(FAST, Notifier())
    sup.add_stage(Stage("capture", forever, ready=never_ready))
    asyncio.get_running_loop().call_later(0.2, sup.request_stop, "test")
    await sup.run()
    sup.notifier.close()
    messages = sock.receive(0.05)
    sock.close()
    assert not any(m.startswith("READY=1") for m in messages)
    assert messages == ["STOPPING=1"]


def test_notifier_is_a_no_op_outside_systemd(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    assert not notifier.enabled
    assert notifier.ready() is False


def test_notifier_abstract_namespace_socket() -> None:
    import socket

    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    name = f"assistd-test-{time.monotonic_ns()}"
    server.bind("\0" + name)
    server.settimeout(1)
    notifier = Notifier("@" + name)
    assert notifier.ready("up")
    assert server.recv(100) == b"READY=1\nSTATUS=up"
    notifier.close()
    server.close()


def test_watchdog_interval_is_half_of_watchdog_usec(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "4000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    notifier = Notifier("/nonexistent")
    assert notifier.watchdog_interval() == 2.0
    monkeypatch.setenv("WATCHDOG_PID", "1")  # meant for another process
    assert notifier.watchdog_interval() is None
    notifier.close()
