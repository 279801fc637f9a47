"""Session directories: what is written, that it reads back, and that secrets stay out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from assistd.config import Config, parse_config
from assistd.errors import SessionError
from assistd.session import layout
from assistd.session.reader import SessionReader
from assistd.session.recorder import SessionRecorder
from assistd.types import Decision, DecisionStatus, Outcome, PickAction, PlaceAction
from tests.decision_helpers import rules_decision

REPO = Path(__file__).resolve().parents[1]


def config_with_calibration(tmp_path: Path) -> Config:
    calib = tmp_path / "calib"
    calib.mkdir()
    (calib / "camera_to_base.json").write_text('{"x": 1}')
    return parse_config({"calibration": {"dir": str(calib)}}, "test")


def decision(event_id: str, status: DecisionStatus) -> Decision:
    return rules_decision(
        event_id,
        status,
        actions=[
            PickAction(type="pick", target_id=3),
            PlaceAction(type="place", reference_id=1, relative_pos="right", offset_scale=1.0),
        ],
        verification=Outcome(verified=True, attempts=1),
    )


def test_session_layout_and_round_trip(tmp_path: Path) -> None:
    root = tmp_path / "s1"
    recorder = SessionRecorder(root, config_with_calibration(tmp_path), "run")
    recorder.record_decision(decision("e0001", DecisionStatus.EXECUTED))
    recorder.record_decision(decision("e0002", DecisionStatus.WAITED))
    event_dir = recorder.event_dir("e0001")
    recorder.close("completed", frames=12)

    assert event_dir == root / "events" / "e0001" and event_dir.is_dir()
    assert (root / "calibration" / "camera_to_base.json").read_text() == '{"x": 1}'
    reader = SessionReader(root)
    assert reader.manifest["status"] == "completed"
    assert reader.manifest["command"] == "run"
    assert reader.manifest["counters"] == {
        "decisions_executed": 1,
        "decisions_waited": 1,
        "frames": 12,
    }
    assert reader.manifest["ended_at"] >= reader.manifest["started_at"]
    assert reader.versions()["assistd"] == "0.1.0"
    assert reader.config()["camera"]["kind"] == "sim"
    assert [d.event_id for d in reader.decisions()] == ["e0001", "e0002"]
    assert reader.decisions()[0] == decision("e0001", DecisionStatus.EXECUTED)
    assert reader.event_ids() == ["e0001"]


def test_decisions_survive_a_crash_before_close(tmp_path: Path) -> None:
    recorder = SessionRecorder(tmp_path / "s", Config(), "run")
    recorder.record_decision(decision("e1", DecisionStatus.REJECTED))
    # No close(): the process died. The decision is on disk, the manifest says running.
    reader = SessionReader(tmp_path / "s")
    assert reader.manifest["status"] == "running"
    assert [d.status for d in reader.decisions()] == [DecisionStatus.REJECTED]
    recorder.close("completed")


def test_default_location_is_under_the_data_dir(tmp_path: Path) -> None:
    config = parse_config({"session": {"data_dir": str(tmp_path)}}, "test")
    recorder = SessionRecorder.create(config, "run")
    assert recorder.root.parent == tmp_path / "sessions"
    recorder.close("completed")


def test_state_directory_is_the_default_under_systemd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "state"))
    assert Config().session.resolved_data_dir() == tmp_path / "state"


def test_refuses_a_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / "precious.txt").write_text("keep me")
    with pytest.raises(SessionError, match="not empty"):
        SessionRecorder(tmp_path, Config(), "run")
    assert (tmp_path / "precious.txt").read_text() == "keep me"


def test_api_key_is_in_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    secret = "sk-do-not-write-me-4242"
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", secret)
    config = parse_config({"planner": {"kind": "openai"}}, "test")
    recorder = SessionRecorder(tmp_path / "s", config, "run")
    recorder.close("completed")
    for path in (tmp_path / "s").rglob("*"):
        if path.is_file():
            assert secret not in path.read_text(), path
    masked = json.loads((tmp_path / "s" / layout.CONFIG_FILE).read_text())
    assert masked["planner"]["api_key"].startswith("********")


def test_reader_names_a_broken_decision_line(tmp_path: Path) -> None:
    recorder = SessionRecorder(tmp_path / "s", Config(), "run")
    recorder.record_decision(decision("e1", DecisionStatus.EXECUTED))
    recorder.close("completed")
    with (tmp_path / "s" / layout.DECISIONS_FILE).open("a") as fh:
        fh.write('{"event_id": "e2", "status": "teleported"}\n')
    with pytest.raises(SessionError, match=r"decisions.jsonl:2: not a decision"):
        SessionReader(tmp_path / "s").decisions()


def test_a_decision_written_before_waits_had_a_code_is_read_with_it_inferred(
    tmp_path: Path,
) -> None:
    recorder = SessionRecorder(tmp_path / "s", Config(), "run")
    recorder.close("completed")
    old = {"mode": "proposed", "planner": "vlm", "planner_calls": 1, "status": "waited"}
    with (tmp_path / "s" / layout.DECISIONS_FILE).open("a") as fh:
        for n, reason in enumerate(("No valid completion: no 4 in the tray", "hand in view")):
            wait = {"type": "wait", "reason": reason}
            fh.write(json.dumps({**old, "event_id": f"e{n}", "actions": [wait]}) + "\n")
    first, second = SessionReader(tmp_path / "s").decisions()
    assert first.wait_code_inferred and second.wait_code_inferred
    assert [a.code for d in (first, second) for a in d.actions if a.type == "wait"] == [
        "no_valid_completion",
        "other",
    ]
    # Written again, it keeps the mark.
    assert Decision.model_validate_json(first.model_dump_json()).wait_code_inferred is True
    assert not decision("e2", DecisionStatus.WAITED).wait_code_inferred


def test_reader_refuses_what_is_not_a_session(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="not a session directory"):
        SessionReader(tmp_path)
    (tmp_path / layout.SESSION_FILE).write_text("{truncated")
    with pytest.raises(SessionError, match=r"session\.json: unreadable"):
        SessionReader(tmp_path)


def test_each_event_reads_as_its_last_line(tmp_path: Path) -> None:
    # A plan that moves the arm is recorded as "executing" before the first arm command; its
    # outcome follows. One left last is a daemon that died mid-motion.
    recorder = SessionRecorder(tmp_path / "s", config_with_calibration(tmp_path), "run")
    recorder.record_decision(decision("e0001", DecisionStatus.EXECUTING))
    recorder.record_decision(decision("e0002", DecisionStatus.WAITED))
    recorder.record_decision(decision("e0001", DecisionStatus.EXECUTED))
    recorder.record_decision(decision("e0003", DecisionStatus.EXECUTING))
    recorder.close("completed")
    reader = SessionReader(tmp_path / "s")
    assert [(d.event_id, d.status) for d in reader.decisions()] == [
        ("e0001", DecisionStatus.EXECUTED),
        ("e0002", DecisionStatus.WAITED),
        ("e0003", DecisionStatus.EXECUTING),
    ]
    assert len(reader.decisions(lines=True)) == 4
