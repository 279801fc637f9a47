"""The closed loop under faults (issue 8, item 5), through real processes and sockets.

For each fault: every event still gets exactly one recorded decision, the arm is stopped where
it must be, the daemon keeps monitoring (a later event is still decided) or stops cleanly, and
the session directory reads back and renders.

What stands in for what, and why:

* The model server is :class:`tests.fake_vlm.FakeVLM`, a real HTTP server on 127.0.0.1 whose
  replies are scripted (slow, 500, prose, broken JSON): the planner's real httpx client meets
  real timeouts and status codes. An unreachable server is a closed localhost port.
* The camera is the simulator (:class:`~assistd.sources.sim.SimSource`); a subclass makes it
  vanish after some frames, raising what the RealSense source raises when the USB camera goes
  (``CameraError``) or when a recording cannot be played on (``RecordingError``, fatal). A
  real RealSense recording truncated while it plays shows what the SDK actually does then.
* The arm is the firmware emulator on a pty driven by the real pymycobot (``arm.kind = "sim"``);
  its :class:`~assistd.sim.firmware.FirmwareFaults` make the firmware go silent, and
  :meth:`~assistd.sim.firmware.MyCobot280Emulator.disconnect` hangs up the port as a pulled
  USB cable does.
* SIGTERM is a real signal to a real ``python -m assistd run`` process.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.arms.serial_worker import bounded
from assistd.cli import app
from assistd.config import SimCamera, SupervisorConfig, load_config
from assistd.errors import CameraError, RecordingError
from assistd.execution.clearance_guard import ClearanceGuard
from assistd.geometry.calibration import Calibration, load_calibration
from assistd.loop.pipeline import Pipeline
from assistd.loop.supervisor import Stage, Supervisor
from assistd.session.reader import SessionReader
from assistd.sim.firmware import FirmwareFaults, Silence
from assistd.sources.rs_writer import write_recording
from assistd.sources.sim import SimSource
from assistd.types import DecisionStatus, Frame
from tests.fake_vlm import API_KEY, FakeVLM, Reply, completion, plan_json
from tests.loop_helpers import (
    SOLVABLE_FIRST,
    assert_stopped_since,
    check_session,
    closed_port,
    daemon_argv,
    openai_planner,
    read_state_until,
    run_loop,
    sigterm_when_ready,
    sim_arm,
    until,
    until_the_arm_moves,
    write_loop_config,
)
from tests.rs_helpers import make_frames

WAIT = completion(
    plan_json([{"type": "wait", "code": "not_finished", "reason": "nothing to complete yet"}])
)


@pytest.fixture
def api_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)


# --- the model server ------------------------------------------------------------------------


@pytest.mark.usefixtures("api_key")
async def test_a_model_that_times_out_fails_or_babbles_gets_rejections_and_monitoring_goes_on(
    tmp_path: Path,
) -> None:
    # Four events of the demo suite, one fault each until the last: the server answers too late
    # (twice: the call is retried once), answers 500 (twice), answers prose and then, re-asked,
    # broken JSON; then it answers properly and that event is decided as usual.
    slow = Reply(body=WAIT.body, delay_s=1.5)  # read_timeout_s is 0.5 s
    error = Reply(500, {"error": {"message": "CUDA out of memory"}})
    prose = completion("I would move the five next to the equals sign, I think.")
    broken = completion('{"reasoning": "2+3=5", "goal": "complete", "actions": [{"type": ')
    script = [slow, slow, error, error, prose, broken, WAIT]
    statuses: list[str] = []

    async def note_planner_status(pipeline: Pipeline) -> None:
        assert pipeline.controller is not None
        while True:
            await until(lambda: len(pipeline.decisions) > len(statuses), "a decision")
            statuses.append(pipeline.controller.planner_status)

    with FakeVLM(script) as vlm:
        planner = openai_planner(vlm.base_url, read_timeout_s=0.5)
        # The two timeouts take about 1.1 s of wall time: at speed 4, 4.4 simulated seconds,
        # less than the 6.5 s from one of the person's moves to the next (at speed 8, and a sim
        # keeping up, the next move's event would come first and make the decision stale).
        config = write_loop_config(tmp_path, planner=planner, person_wait_s=2.0, speed=4.0)
        _, code = await run_loop(config, tmp_path / "s", max_events=4, inject=note_planner_status)
    assert code == 0
    decisions = check_session(tmp_path / "s")
    assert [d.status for d in decisions] == [DecisionStatus.REJECTED] * 3 + [
        DecisionStatus.WAITED
    ], decisions
    reasons = [d.rejection_reason or "" for d in decisions]
    assert reasons[0].startswith("model call failed: timeout"), reasons[0]
    assert reasons[1].startswith("model call failed: HTTP 500"), reasons[1]
    assert "CUDA out of memory" in reasons[1], reasons[1]  # the server's own words
    assert "not JSON" in reasons[2] and reasons[2].endswith("(after a re-ask)"), reasons[2]
    assert [d.planner_calls for d in decisions] == [2, 2, 2, 1]
    assert vlm.calls == len(script)
    # A server that accepts the connection and never answers is as good as unreachable; one
    # that answers 500 is up but failing; one that answers again is reported so.
    assert statuses[:2] == ["unreachable", "failing: HTTP 500"], statuses
    assert statuses[-1] == "ok", statuses
    # Nothing moved: a rejected decision never reaches the robot phase.
    assert not list((tmp_path / "s" / "events").glob("*/execution.json"))


@pytest.mark.usefixtures("api_key")
@pytest.mark.parametrize("fallback", ["none", "rules"])
async def test_an_unreachable_model_is_reported_and_the_fallback_decides(
    tmp_path: Path, fallback: str
) -> None:
    # Nothing listens on the port: every call is refused before any HTTP answer.
    planner = openai_planner(f"http://127.0.0.1:{closed_port()}/v1", fallback=fallback)
    config = write_loop_config(tmp_path, planner=planner)
    state_file = tmp_path / "run" / "state.json"
    pipeline, code = await run_loop(config, tmp_path / "s", max_events=1)
    assert code == 0
    assert pipeline.state.planner_status == "unreachable"
    (decision,) = check_session(tmp_path / "s")
    assert pipeline.controller is not None
    if fallback == "none":
        # Rejected with the reason (the robot waits); the test above shows monitoring go on.
        assert decision.status is DecisionStatus.REJECTED
        assert (decision.rejection_reason or "").startswith("model call failed: connect")
        assert pipeline.controller.stats.fallback_used == 0
    else:
        # The rules planner decided: the demo's first event has nothing to complete yet.
        assert decision.planner == "rules" and decision.status is DecisionStatus.WAITED
        assert pipeline.controller.stats.fallback_used == 1
    # `assistd status` reads what the daemon published (here, as it stopped).
    result = CliRunner().invoke(app, ["status", "--state-file", str(state_file)])
    assert "planner: openai (unreachable)" in result.output, result.output


# --- the camera ------------------------------------------------------------------------------


class VanishingSim(SimSource):
    """The simulated camera, gone after ``after`` frames: ``read`` raises ``error`` (once),
    then ``start`` fails ``gone_starts`` more times before the camera is back."""

    def __init__(
        self,
        config: SimCamera,
        calibration: Calibration,
        *,
        after: int,
        error: Exception,
        gone_starts: int = 0,
    ) -> None:
        super().__init__(config, calibration=calibration)
        self.after = after
        self.error = error
        self.gone_starts = gone_starts
        self.vanished_at: int | None = None
        self.starts = 0

    async def start(self) -> None:
        self.starts += 1
        if self.vanished_at is not None and self.gone_starts > 0:
            self.gone_starts -= 1
            raise CameraError(f"{self}: no RealSense camera found (still unplugged)")
        await super().start()

    async def read(self) -> Frame:
        if self.vanished_at is None and self.next_frame >= self.after:
            self.vanished_at = self.next_frame
            raise self.error
        return await super().read()


def sim_source(
    config_path: Path, *, after: int, error: Exception, gone_starts: int = 0
) -> VanishingSim:
    """The camera of ``config_path``, as :func:`~assistd.sources.factory.open_source` builds it,
    but vanishing; a SimSource still, so the sim arm is bound to its world as usual."""
    config = load_config(config_path)
    assert isinstance(config.camera, SimCamera)
    calibration = load_calibration(
        config.calibration.dir,
        config.calibration.camera_to_base,
        config.calibration.workspace,
        config.calibration.intrinsics_override,
    )
    return VanishingSim(
        config.camera, calibration, after=after, error=error, gone_starts=gone_starts
    )


async def test_a_camera_that_vanishes_mid_run_is_reopened_with_backoff(tmp_path: Path) -> None:
    # Unplugged at frame 45, in the middle of the person's first move (frames 32-97), and
    # still gone for the next two reopens: the capture stage is restarted with backoff.
    config = write_loop_config(tmp_path)
    source = sim_source(
        config, after=45, error=CameraError("RealSense 123: lost (USB disconnected)"), gone_starts=2
    )
    pipeline, code = await run_loop(config, tmp_path / "s", max_events=1, source=source)
    assert code == 0 and pipeline.supervisor.failure is None
    # One crash while reading, two failed reopens, then the camera was back.
    capture = next(s for s in pipeline.supervisor.stages if s.name == "capture")
    assert capture.restarts == 3 and source.starts == 4
    assert source.vanished_at == 45 and pipeline.stats.frames > 45
    (decision,) = check_session(tmp_path / "s")
    assert decision.status is DecisionStatus.WAITED
    assert json.loads((tmp_path / "run" / "state.json").read_text())["counters"]["restarts"] == 3


async def test_a_fatal_camera_error_mid_motion_stops_the_daemon_with_a_clear_message(
    tmp_path: Path,
) -> None:
    # The recording cannot be played on (what RealSenseSource raises when the SDK fails on a
    # damaged file): no restart can fix that. It happens while the arm is moving.
    config = write_loop_config(tmp_path, scenario=SOLVABLE_FIRST)
    damaged = RecordingError("/data/take3.db3: playback failed (is the file damaged?): EOF")
    source = sim_source(config, after=10**9, error=damaged)

    marks: dict[str, int] = {}

    async def damage_while_moving(pipeline: Pipeline) -> None:
        arm = await until_the_arm_moves(pipeline)
        marks["received"] = len(arm.emulator.received())
        source.after = source.next_frame + 1

    pipeline, code = await run_loop(
        config, tmp_path / "s", source=source, inject=damage_while_moving, timeout_s=60
    )
    assert code == 1
    assert pipeline.supervisor.failure == f"stage 'capture' crashed: {damaged}"
    (decision,) = check_session(tmp_path / "s", status="failed")
    assert decision.status is DecisionStatus.FAILED
    assert "interrupted" in (decision.rejection_reason or "")
    arm = sim_arm(pipeline)
    assert_stopped_since(arm.emulator, marks["received"])


async def test_a_recording_truncated_while_it_plays_is_reported_as_damaged(
    tmp_path: Path,
) -> None:
    # What the RealSense SDK really does when the file goes away under it: playback just ends
    # early, as if the recording were shorter. The source compares what it played with the
    # file's own frame index and says the file is damaged; the session is still complete.
    recording = tmp_path / "ten_seconds.db3"
    write_recording(recording, make_frames(300, 64, 48, depth_value=800), fps=30)
    size = recording.stat().st_size
    config = tmp_path / "replay.toml"
    config.write_text(
        f"[camera]\nkind = 'recording'\npath = '{recording}'\nreal_time = true\n"
        f"[supervisor]\nstate_file = '{tmp_path / 'state.json'}'\n"
    )

    async def truncate(pipeline: Pipeline) -> None:
        await until(lambda: pipeline.stats.frames >= 30, "30 frames")
        with recording.open("r+b") as fh:
            fh.truncate(size // 3)

    pipeline, code = await run_loop(config, tmp_path / "s", inject=truncate, timeout_s=30)
    assert code == 1
    failure = pipeline.supervisor.failure or ""
    assert "of the 300 frames the recording holds: the file is truncated or damaged" in failure
    assert 30 <= pipeline.stats.frames < 300
    # Random pixels: no events, nothing to decide; the session says why the run failed.
    assert check_session(tmp_path / "s", status="failed") == []
    manifest = SessionReader(tmp_path / "s").manifest
    assert manifest["counters"]["frames"] == pipeline.stats.frames
    assert manifest["failure"] == failure
    assert "the file is truncated or damaged" in (tmp_path / "s" / "report.html").read_text()


async def test_a_whole_recording_ends_cleanly(tmp_path: Path) -> None:
    recording = tmp_path / "one_second.db3"
    write_recording(recording, make_frames(30, 64, 48, depth_value=800), fps=30)
    config = tmp_path / "replay.toml"
    config.write_text(f"[camera]\nkind = 'recording'\npath = '{recording}'\n")
    pipeline, code = await run_loop(config, tmp_path / "s", timeout_s=30)
    assert code == 0 and pipeline.supervisor.stop_reason == "all stages finished"
    assert pipeline.stats.frames == 30


# --- the serial port -------------------------------------------------------------------------


@pytest.mark.parametrize("fault", ["silent", "unplugged"])
async def test_a_serial_port_that_goes_silent_or_away_mid_motion_fails_the_decision(
    tmp_path: Path, fault: str
) -> None:
    # The demo: ev0001 waits, the arm moves for ev0002 and the fault comes mid-motion; then
    # the person sets up "4-6=" (nothing to complete: ev0003 waits). The person's pause must
    # outlast the failing robot phase, while which the monitor is gated: pymycobot spends
    # 1.5 s of wall time on every unanswered command, a hung-up port none. The simulated
    # clock is held to 2x wall time, so that is at most 3 s simulated however fast the
    # renderer is (uncapped, a fast one ran the pause out before the robot phase ended).
    wait_s = 24.0 if fault == "silent" else 10.0
    config = write_loop_config(tmp_path, person_wait_s=wait_s, speed=2.0)
    marks: dict[str, int] = {}

    async def fault_mid_motion(pipeline: Pipeline) -> None:
        arm = await until_the_arm_moves(pipeline)
        await asyncio.sleep(0.3)
        marks["received"] = len(arm.emulator.received())
        if fault == "silent":
            # Acknowledgements stop (commands still run, getters still answer): pymycobot
            # returns -1 from every set command after three tries of 0.5 s.
            arm.emulator.faults = FirmwareFaults(silence=Silence.SETS)
        else:
            await asyncio.to_thread(arm.emulator.disconnect)

    pipeline, code = await run_loop(config, tmp_path / "s", max_events=3, inject=fault_mid_motion)
    assert code == 0 and pipeline.supervisor.failure is None
    decisions = check_session(tmp_path / "s")
    # The daemon went on monitoring and decided the next event. (The demo's person goes on
    # after "4-6=": a fourth event may be detected before the stop that --max-events asks for
    # takes effect, and it gets its decision too.)
    assert [d.status for d in decisions][:3] == [
        DecisionStatus.WAITED,
        DecisionStatus.FAILED,
        DecisionStatus.WAITED,
    ], decisions
    outcome = decisions[1].verification
    assert outcome is not None and not outcome.verified and outcome.failure == "Arm", outcome
    expected = "no answer from the firmware" if fault == "silent" else "serial error"
    assert expected in outcome.detail, outcome.detail
    execution = json.loads((tmp_path / "s" / "events" / "ev0002" / "execution.json").read_text())
    report = execution["steps"][0]["attempts"][0]["execution"]
    arm = sim_arm(pipeline)
    if fault == "silent":
        # The stop reached the firmware (which runs what it no longer acknowledges) and no
        # motion came after it; the record says that the stop went unacknowledged.
        assert_stopped_since(arm.emulator, marks["received"])
        assert report["stop"].startswith("stop not confirmed"), report
    else:
        # A pulled cable: nothing reaches the arm any more, and the record says so.
        assert report["stop"].startswith("stop not confirmed"), report
        assert "serial error" in report["stop"], report


# --- SIGTERM during a motion -----------------------------------------------------------------


def test_sigterm_during_a_motion_stops_the_arm_and_exits_0_within_5_s(tmp_path: Path) -> None:
    config = write_loop_config(tmp_path, scenario=SOLVABLE_FIRST)
    state_file = tmp_path / "run" / "state.json"
    session = tmp_path / "session"
    proc = subprocess.Popen(
        daemon_argv(config, session),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    # A second after the robot phase began: well into the first motion (the pick's approach
    # takes seconds).
    stdout, stderr, took = sigterm_when_ready(
        proc,
        lambda: read_state_until(
            state_file, lambda s: s["phase"] == "executing", "the robot phase", 90
        ),
    )
    assert proc.returncode == 0, stderr[-3000:]
    assert took < 5.0
    logs = [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]
    names = [e.get("event") for e in logs]
    assert "stage did not stop in time" not in names, stderr[-3000:]
    # The arm was stopped after the signal, before the port was closed.
    signalled = next(i for i, e in enumerate(logs) if e.get("reason") == "signal SIGTERM")
    assert "arm stopped" in names[signalled : names.index("arm closed")]
    # The event in hand still has its decision: the plan that was not carried out.
    (decision,) = check_session(session)
    assert decision.status is DecisionStatus.FAILED
    reason = decision.rejection_reason or ""
    assert reason.startswith("interrupted: the daemon stopped during the robot phase"), reason
    assert [a.type for a in decision.actions] == ["pick", "place"]
    assert json.loads(state_file.read_text())["phase"] == "stopped"
    assert "decision ev0001" in stdout


# Why the daemon used to keep driving the arm for seconds after a SIGTERM now and then: an
# asyncio cancellation is delivered once, and two places swallowed it.


async def test_a_cancelled_guard_does_not_swallow_its_cancellation() -> None:
    # The step has just finished and the guard is cancelling its watch on people, which takes
    # a moment (as is_clear's worker thread does), when the shutdown cancels the guard.
    watch_cancelling = asyncio.Event()
    calls = 0

    async def is_clear() -> bool:
        nonlocal calls
        calls += 1
        if calls == 1:
            return True
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            watch_cancelling.set()
            await asyncio.sleep(0.05)
            raise
        return True

    async def step() -> str:
        await asyncio.sleep(0.01)
        return "moved"

    guard = ClearanceGuard(None, is_clear, timeout_s=1.0, poll_s=0.01)  # type: ignore[arg-type]
    task = asyncio.ensure_future(guard.run("approach", step))
    await watch_cancelling.wait()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task  # before the fix: "moved", and the primitive went on to its next step


async def test_a_serial_call_that_ends_as_it_is_cancelled_is_still_cancelled() -> None:
    # Python < 3.12's wait_for returns the result when the awaited future is done at the moment
    # of cancellation; the driver's poll loop then carried on moving the arm.
    loop = asyncio.get_running_loop()
    future: asyncio.Future[int] = loop.create_future()
    task = asyncio.ensure_future(bounded(future, 5.0))
    await asyncio.sleep(0)
    future.set_result(42)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


async def test_shutdown_cancels_again_a_stage_that_swallowed_its_cancellation() -> None:
    second_cancel = asyncio.Event()

    async def stubborn() -> None:
        asyncio.get_running_loop().call_soon(supervisor.request_stop, "test")
        with contextlib.suppress(asyncio.CancelledError):  # swallowed, as wait_for did above
            await asyncio.Event().wait()
        try:
            await asyncio.Event().wait()
        finally:
            second_cancel.set()

    supervisor = Supervisor(SupervisorConfig(shutdown_timeout_s=4.0))
    supervisor.add_stage(Stage("stubborn", stubborn))
    started = time.monotonic()
    await supervisor.run()
    assert second_cancel.is_set()
    assert time.monotonic() - started < 2.0  # not the whole shutdown timeout
