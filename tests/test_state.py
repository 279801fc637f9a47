"""The daemon publishes its state; ``assistd status`` reads it and tells healthy from not."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config, SimCamera
from assistd.loop.pipeline import build_pipeline
from assistd.state import DaemonState, StateFile, health


async def test_a_running_pipeline_publishes_phase_events_and_counters(tmp_path: Path) -> None:
    path = tmp_path / "run" / "state.json"
    config = Config(camera=SimCamera(scenario="demo", speed=1000.0, seed=4))
    seen: list[dict[str, Any]] = []

    def on_event(record: dict[str, Any]) -> None:
        # The state is published before the callback runs.
        seen.append(json.loads(path.read_text()))
        pipeline.supervisor.request_stop("one event seen")

    pipeline = build_pipeline(config, None, on_event=on_event, state_file=path)
    assert await pipeline.run() == 0
    during = seen[0]
    assert during["phase"] == "monitoring"
    assert during["last_event"]["event_id"] == pipeline.event_records[0]["event_id"]
    assert during["counters"]["events"] == 1
    assert during["camera"] == "sim"
    final = json.loads(path.read_text())
    assert final["phase"] == "stopped"
    assert final["counters"]["frames"] == pipeline.stats.frames > 0
    assert health(final) == "stopped"
    assert not list(path.parent.glob("*.tmp"))  # atomic replace leaves no debris


def test_status_reports_ok_stale_dead_and_missing(tmp_path: Path) -> None:
    runner = CliRunner()
    path = tmp_path / "state.json"
    state = DaemonState(phase="monitoring", camera="sim", planner="rules", arm="sim arm")
    state.last_decision = {"event_id": "ev-0003", "status": "executed", "summary": "placed 5"}
    StateFile(path).write(state)

    ok = runner.invoke(app, ["status", "--state-file", str(path)])
    assert ok.exit_code == 0, ok.output
    assert "assistd: ok" in ok.output and "ev-0003 executed — placed 5" in ok.output

    data = json.loads(path.read_text())
    data["updated_at"] = time.time() - 60
    path.write_text(json.dumps(data))
    stale = runner.invoke(app, ["status", "--state-file", str(path)])
    assert stale.exit_code == 1 and "assistd: stale" in stale.output

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    data["pid"] = gone.pid
    path.write_text(json.dumps(data))
    dead = runner.invoke(app, ["status", "--state-file", str(path), "--json"])
    assert dead.exit_code == 1 and json.loads(dead.stdout)["pid"] == gone.pid
    assert f"state file: {path}" in dead.stderr

    missing = runner.invoke(app, ["status", "--state-file", str(tmp_path / "nope.json")])
    assert missing.exit_code == 1 and "is assistd running" in missing.output
    (tmp_path / "bad.json").write_text("{not json")
    bad = runner.invoke(app, ["status", "--state-file", str(tmp_path / "bad.json")])
    assert bad.exit_code == 1 and "unreadable state file" in bad.output


def test_status_finds_the_service_where_systemd_puts_its_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # /run/assistd/ is the unit's RuntimeDirectory; a shell has no $RUNTIME_DIRECTORY. The
    # system path is pointed into tmp_path: the test must not write under /run.
    import assistd.state

    system = tmp_path / "run" / "assistd" / "state.json"
    monkeypatch.setattr(assistd.state, "SYSTEM_STATE_FILE", system)
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "user"))
    runner = CliRunner()

    nothing = runner.invoke(app, ["status"])
    assert nothing.exit_code == 1
    assert str(system) in nothing.stderr and str(tmp_path / "user" / "assistd") in nothing.stderr

    StateFile(system).write(DaemonState(phase="monitoring", camera="realsense"))
    found = runner.invoke(app, ["status"])
    assert found.exit_code == 0, found.output
    assert found.stdout.startswith(f"state file: {system}\n")

    # Under the unit (or with it exported) $RUNTIME_DIRECTORY comes first.
    runtime = tmp_path / "rt"
    StateFile(runtime / "state.json").write(DaemonState(phase="executing", camera="sim"))
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(runtime))
    first = runner.invoke(app, ["status", "--json"])
    assert json.loads(first.stdout)["phase"] == "executing"
    assert f"state file: {runtime / 'state.json'}" in first.stderr
