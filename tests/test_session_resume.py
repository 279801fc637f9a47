"""``assistd run --resume``: a daemon restarted on the same session directory continues it.

The session's records are appended to (a line a crash tore is cut first), its events number on
after the last one recorded, and the assist memory is restored: a person who undid an assist
before the restart is not served it again after. The restart test runs the real pipeline twice
on the simulator, as systemd would start the daemon twice.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config
from assistd.errors import SessionError
from assistd.events.monitor import Phase
from assistd.loop.pipeline import Pipeline
from assistd.session.reader import SessionReader
from assistd.session.recorder import SessionRecorder
from assistd.sim.human_undo import undo_robot_placements
from assistd.sources.sim import SimSource
from assistd.types import Decision, DecisionStatus, WaitAction
from tests.decision_helpers import waited_decision
from tests.loop_helpers import SOLVABLE_FIRST, run_loop, until, write_loop_config


def waited(event_id: str) -> Decision:
    return waited_decision(event_id, "not_finished", "still building", latency_s=0.1)


def test_a_resumed_session_appends_and_numbers_on(tmp_path: Path) -> None:
    root = tmp_path / "s"
    first = SessionRecorder(root, Config(), "run")
    first.event_dir("ev0001")
    first.record_decision(waited("ev0001"))
    first.record_decision(waited("ev0003"))
    first.close("failed", "the arm stopped answering")
    # The crash tore a line: the next run cuts it, so what it appends reads back.
    with (root / "decisions.jsonl").open("a") as f:
        f.write('{"event_id": "ev0004", "mo')
    again = SessionRecorder(root, Config(), "run", resume=True)
    assert again.event_offset == 3  # the torn ev0004 is not an event on record
    again.record_decision(waited("ev0004"))
    again.close("completed")
    reader = SessionReader(root)
    assert [d.event_id for d in reader.decisions()] == ["ev0001", "ev0003", "ev0004"]
    assert reader.warnings == []
    manifest = reader.manifest
    assert manifest["status"] == "completed" and "failure" not in manifest
    assert [(r["status"]) for r in manifest["runs"]] == ["failed", "completed"]
    assert manifest["counters"]["decisions_waited"] == 3


def test_without_resume_a_used_folder_is_refused_and_with_it_a_foreign_one(
    tmp_path: Path,
) -> None:
    root = tmp_path / "s"
    SessionRecorder(root, Config(), "run").close("completed")
    with pytest.raises(SessionError, match="session directory is not empty"):
        SessionRecorder(root, Config(), "run")
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(SessionError, match="session directory is not empty"):
        SessionRecorder(foreign, Config(), "run", resume=True)
    fresh = SessionRecorder(tmp_path / "new", Config(), "run", resume=True)  # nothing yet
    fresh.close("completed")
    assert fresh.event_offset == 0 and (tmp_path / "new" / "events").is_dir()


def test_resume_needs_a_session_directory(tmp_path: Path) -> None:
    config = write_loop_config(tmp_path)
    result = CliRunner().invoke(app, ["run", "--config", str(config), "--resume"])
    assert result.exit_code == 2
    assert result.output.strip().splitlines()[-1] == (
        "error: --resume needs --session-dir: the session to continue"
    )


PERSON_WAIT_S = 90.0


async def undo_once_executed(pipeline: Pipeline) -> None:
    """Once the robot's assist is executed and the monitor watches again, the person takes
    the robot's block back to the tray."""
    source = pipeline.source
    assert isinstance(source, SimSource)

    def executed() -> bool:
        return any(d.status is DecisionStatus.EXECUTED for d in pipeline.decisions)

    await until(executed, "the robot's assist", timeout_s=80.0)
    await until(
        lambda: getattr(pipeline.trigger, "phase", None) is Phase.PRE_EVENT,
        "the monitor watching again",
    )
    assert undo_robot_placements(source.scene)


async def test_an_undo_before_a_restart_is_remembered_after_it(tmp_path: Path) -> None:
    config = write_loop_config(tmp_path, scenario=SOLVABLE_FIRST, person_wait_s=PERSON_WAIT_S)
    root = tmp_path / "s"
    _, code = await run_loop(config, root, max_events=2, inject=undo_once_executed, timeout_s=150.0)
    assert code == 0
    first = {d.event_id: d for d in SessionReader(root).decisions()}
    assert first["ev0001"].status is DecisionStatus.EXECUTED
    assert first["ev0002"].actions[0].type == "wait"
    assert first["ev0002"].actions[0].code == "undone"  # type: ignore[union-attr]
    # The daemon starts again on the same session: the person sets the same expression up
    # again, and the memory restored from memory.jsonl still holds the undo.
    _, code = await run_loop(config, root, max_events=1, timeout_s=150.0, resume=True)
    assert code == 0
    decisions = {d.event_id: d for d in SessionReader(root).decisions()}
    assert list(decisions) == ["ev0001", "ev0002", "ev0003"]
    (action,) = decisions["ev0003"].actions
    assert isinstance(action, WaitAction) and action.code == "undone", action
    assert "ev0001" in action.reason
    manifest = json.loads((root / "session.json").read_text())
    assert len(manifest["runs"]) == 2
