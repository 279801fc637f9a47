"""The command line, in-process (typer's runner) and as real subprocesses with signals."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.session.reader import SessionReader
from assistd.sources.rs_writer import write_recording
from tests.loop_helpers import daemon_argv, sigterm_when_ready
from tests.notify_socket import NotifySocket
from tests.rs_helpers import make_frames

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six seconds of small frames at 30 FPS: long enough to signal a paced run mid-way."""
    path = tmp_path_factory.mktemp("rec") / "six_seconds.db3"
    write_recording(path, make_frames(180, 64, 48, depth_value=800), fps=30)
    return path


def recording_config(tmp_path: Path, recording: Path, real_time: bool) -> Path:
    path = tmp_path / "replay.toml"
    path.write_text(
        f"[camera]\nkind = 'recording'\npath = '{recording}'\n"
        f"real_time = {str(real_time).lower()}\n"
        f"[session]\ndata_dir = '{tmp_path / 'data'}'\n"
        "[logging]\nformat = 'json'\n"
    )
    return path


def test_check_config_prints_effective_config_with_key_masked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", "sk-cli-secret-777")
    result = runner.invoke(app, ["check-config", str(REPO / "configs" / "sim.toml")])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["camera"]["kind"] == "sim"
    assert data["planner"]["api_key"].startswith("********")
    assert "sk-cli-secret-777" not in result.output


def test_check_config_rejects_bad_file_with_key_path(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nkind = 'realsense'\nfps = 0\n")
    result = runner.invoke(app, ["check-config", str(bad)])
    assert result.exit_code == 2
    assert f"error: {bad}: camera.fps: Input should be greater than 0" in result.stderr


def test_replay_unpaced_prints_frames_and_rate(recording: Path) -> None:
    result = runner.invoke(app, ["replay", str(recording), "--speed", "max"])
    assert result.exit_code == 0, result.output
    line = result.stdout.strip().splitlines()[-1]
    count, rest = line.split(" frames read at ")
    assert int(count) == 180
    assert float(rest.split()[0]) > 60, "unpaced replay must beat the recorded 30 FPS"


def test_replay_writes_a_session_when_asked(recording: Path, tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["replay", str(recording), "--session-dir", str(tmp_path / "session")]
    )
    assert result.exit_code == 0, result.output
    reader = SessionReader(tmp_path / "session")
    assert reader.manifest["status"] == "completed"
    assert reader.manifest["command"] == "replay"
    assert reader.manifest["counters"]["frames"] == 180


@pytest.mark.parametrize(
    ("content", "words"),
    [(b"\x00garbage" * 100, "not a readable RealSense recording"), (b"", "empty")],
)
def test_replay_of_a_broken_file_is_a_clear_error(
    tmp_path: Path, content: bytes, words: str
) -> None:
    path = tmp_path / "broken.db3"
    path.write_bytes(content)
    result = runner.invoke(app, ["replay", str(path)])
    assert result.exit_code == 2
    assert "Traceback" not in result.stderr
    assert str(path) in result.stderr
    assert words in result.stderr


def test_replay_of_a_missing_source_names_it_before_anything_else(tmp_path: Path) -> None:
    missing = tmp_path / "nothere.db3"
    result = runner.invoke(app, ["replay", str(missing)])
    assert result.exit_code == 2
    assert f"error: {missing}: no such recording or session directory" in result.stderr


def test_replay_without_config_uses_the_shipped_calibration_and_says_it_is_nominal(
    recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Away from the checkout the default calibration is still found: it ships in the package.
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["replay", str(recording)])
    assert result.exit_code == 0, result.output
    assert "is the nominal design pose" in result.stderr
    assert "assistd calibrate" in result.stderr


def test_a_missing_calibration_dir_is_named(recording: Path, tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[calibration]\ndir = 'nowhere'\n")
    result = runner.invoke(app, ["replay", str(recording), "--config", str(config)])
    assert result.exit_code == 2
    assert "nowhere/camera_to_base.json: calibration file not found" in result.stderr
    assert "Traceback" not in result.stderr


def test_run_with_duration_stops_and_records(recording: Path, tmp_path: Path) -> None:
    config = recording_config(tmp_path, recording, real_time=True)
    result = runner.invoke(
        app,
        ["run", "--config", str(config), "--duration", "0.5", "--session-dir", str(tmp_path / "s")],
    )
    assert result.exit_code == 0, result.output
    manifest = SessionReader(tmp_path / "s").manifest
    assert manifest["status"] == "completed"
    assert 5 <= manifest["counters"]["frames"] < 60


def test_doctor_reports_each_check(tmp_path: Path) -> None:
    # The doctor creates session.data_dir ("../data" of the checkout): a copy points it here.
    config = tmp_path / "sim.toml"
    text = (REPO / "configs" / "sim.toml").read_text()
    config.write_text(text.replace('data_dir = "../data"', f'data_dir = "{tmp_path / "data"}"'))
    result = runner.invoke(app, ["doctor", "--config", str(config)])
    out = result.stdout
    assert "[ok  ] libusb" in out
    assert "[ok  ] pyrealsense2" in out
    assert "[ok  ] config" in out
    assert "no RealSense camera found" in out  # a warning: the sim config needs no camera
    assert result.exit_code == 0, out


def test_doctor_fails_on_a_bad_config_and_missing_camera(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm]\nspeed = 0\n")
    result = runner.invoke(app, ["doctor", "--config", str(bad)])
    assert result.exit_code == 1
    assert "[FAIL] config" in result.stdout
    live = tmp_path / "live.toml"
    live.write_text("[camera]\nkind = 'realsense'\n")
    result = runner.invoke(app, ["doctor", "--config", str(live)])
    assert result.exit_code == 1
    assert "[FAIL] cameras" in result.stdout and "fix: plug the D435i" in result.stdout


def test_record_without_a_camera_fails_clearly(tmp_path: Path) -> None:
    live = tmp_path / "live.toml"
    live.write_text("[camera]\nkind = 'realsense'\n")
    result = runner.invoke(
        app, ["record", "--config", str(live), "--out", str(tmp_path / "x.db3"), "--duration", "1"]
    )
    assert result.exit_code != 0
    assert "no RealSense camera" in result.stderr
    assert not (tmp_path / "x.db3").exists()


def test_sigterm_stops_a_running_daemon_cleanly_within_5_s(recording: Path, tmp_path: Path) -> None:
    """A real `assistd run` under a real NOTIFY_SOCKET gets a real SIGTERM mid-recording."""
    sock = NotifySocket(tmp_path)
    config = recording_config(tmp_path, recording, real_time=True)
    env = {**os.environ, "NOTIFY_SOCKET": sock.path, "WATCHDOG_USEC": "400000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        daemon_argv(config, tmp_path / "session"),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )

    def ready() -> None:
        assert sock.wait_for("READY=1", timeout=20), proc.stderr

    stdout, stderr, took = sigterm_when_ready(proc, ready)
    messages = sock.receive(0.1)
    sock.close()
    assert proc.returncode == 0, stderr
    assert took < 5.0
    assert "WATCHDOG=1" in messages
    assert messages[-1] == "STOPPING=1"
    manifest = SessionReader(tmp_path / "session").manifest
    assert manifest["status"] == "completed"
    assert 0 < manifest["counters"]["frames"] < 180, "stopped mid-recording"
    logs = [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]
    assert any(e.get("reason") == "signal SIGTERM" for e in logs)
    assert "frames read at" in stdout
