"""One line for every bad input: a config, a model answer or a session file that would make
a parser recurse without end, convert a number without end or read a torn file is refused
with one line naming it — never a traceback — and what can still be used is used.

* configs: a TOML value nested 100,000 deep, an integer of 5,000 digits → ``check-config``
  exits 2 with one line;
* model answers: nested 200,000 deep, a 5,000-digit ID, an ID past the contract's bound →
  an unusable answer with a one-line reason, re-asked once, the raw answer (capped) kept in
  ``response.json``;
* sessions: a ``masks.npz`` cut short, a torn ``event.json``, a JPEG without its end, a torn
  last line of ``decisions.jsonl`` / ``events.jsonl`` → the damaged event or line is named
  and skipped, the others are read (``assistd replay SESSION``, ``assistd report``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config
from assistd.errors import SessionError
from assistd.planning.base import PlanResult
from assistd.planning.contract import MAX_OBJECT_ID, plan_json_schema
from assistd.planning.validate import validate_plan
from assistd.planning.vlm import RECORD_BODY_CHARS
from assistd.session import layout
from assistd.session.event_dir import read_event_dir, write_event_dir, write_plan_records
from assistd.session.recorder import SessionRecorder
from tests.decision_helpers import waited_decision
from tests.fake_vlm import (
    GOOD_PLAN,
    FakeVLM,
    Reply,
    completion,
    make_request,
    number_scene,
    pick_place,
    plan_json,
    plan_once,
)

runner = CliRunner()

DEEP = "[" * 200_000 + "]" * 200_000
"""An answer nested 200,000 deep: Python's json recurses once per level."""

LONG_ID = plan_json(pick_place(5, 3)).replace('"target_id": 5', '"target_id": ' + "7" * 5000)
"""A plan whose first ID has 5,000 digits: past what Python's int() converts from text."""


# --- configs ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("a = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
        ("[planner]\nmax_tokens = 1" + "0" * 5000 + "\n", "digits"),
    ],
    ids=["nested", "5000 digits"],
)
def test_a_config_that_breaks_the_parser_is_one_line_and_exit_2(
    tmp_path: Path, text: str, words: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = runner.invoke(app, ["check-config", str(path)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"error: {path}: not valid TOML") and words in lines[0], lines


# --- model answers --------------------------------------------------------------------------


async def plan(vlm: FakeVLM, **overrides: Any) -> PlanResult:
    values: dict[str, Any] = {
        "model": "test-vlm",
        "connect_timeout_s": 1.0,
        "read_timeout_s": 2.0,
        "deadline_s": 10.0,
        "max_retries": 0,
        "retry_backoff_s": 0.02,
        "retry_backoff_max_s": 0.05,
    }
    return await plan_once(vlm.planner_config(**(values | overrides)))


def response_json(tmp_path: Path, result: PlanResult) -> dict[str, Any]:
    """The decision's records as the session keeps them."""
    write_plan_records(tmp_path, result)
    record: dict[str, Any] = json.loads((tmp_path / "response.json").read_text())
    return record


async def test_an_answer_nested_200000_deep_is_re_asked_and_kept_capped(tmp_path: Path) -> None:
    with FakeVLM([completion(DEEP), completion(GOOD_PLAN)]) as vlm:
        result = await plan(vlm)
    assert result.ok, result.rejection_reason
    reask = vlm.received[1].body["messages"][-1]["content"]
    assert "nests arrays or objects too deeply" in reask
    first = response_json(tmp_path, result)["exchanges"][0]
    assert first["body"].startswith('{"id": "chatcmpl-test"') and "[[[[" in first["body"]
    assert len(first["body"]) == RECORD_BODY_CHARS  # the 400 kB answer, capped …
    assert f"the first {RECORD_BODY_CHARS} of" in first["body_note"]  # … with its size


async def test_unusable_answers_of_any_size_are_rejected_with_one_line(tmp_path: Path) -> None:
    cases = {
        "deep": (DEEP, "nests arrays or objects too deeply to parse"),
        "5000 digits": (LONG_ID, "5000-digit integer"),
        "past the ID bound": (
            plan_json(pick_place(5, 3)).replace('"target_id": 5', '"target_id": 12345678'),
            f"actions[0].target_id: must be at most {MAX_OBJECT_ID} (got 12345678)",
        ),
    }
    for name, (answer, words) in cases.items():
        with FakeVLM([completion(answer), completion(answer)]) as vlm:
            result = await plan(vlm)
        reason = result.rejection_reason or ""
        assert result.plan is None and vlm.calls == 2, (name, reason)
        assert words in reason and reason.endswith("(after a re-ask)"), (name, reason)
        assert "\n" not in reason and len(reason) < 300, (name, reason)
        record = response_json(tmp_path / name.replace(" ", "_"), result)
        assert len(record["exchanges"]) == 2
        assert all(len(e["body"]) <= RECORD_BODY_CHARS for e in record["exchanges"])


async def test_a_response_body_nested_too_deeply_is_a_recorded_malformed_response(
    tmp_path: Path,
) -> None:
    # Not the answer inside a completion: the HTTP body itself (a broken proxy).
    deep = Reply(200, '{"choices": ' + DEEP + "}")
    with FakeVLM([deep, deep]) as vlm:
        result = await plan(vlm, max_retries=1)
    reason = result.rejection_reason or ""
    assert "malformed response" in reason and "nested too deeply" in reason, reason
    exchanges = response_json(tmp_path, result)["exchanges"]
    assert len(exchanges) == 2 == vlm.calls  # every call on record
    assert all(len(e["body"]) == RECORD_BODY_CHARS for e in exchanges)


def test_ids_have_a_bound_in_the_schema_and_in_validation() -> None:
    pick = plan_json_schema()["properties"]["actions"]["items"]["anyOf"][0]
    assert f"at most {MAX_OBJECT_ID}" in pick["properties"]["target_id"]["description"]
    objects = number_scene()
    too_big = validate_plan(plan_json(pick_place(MAX_OBJECT_ID + 1, 3)), objects)
    assert too_big.reason == (
        f"actions[0].target_id: must be at most {MAX_OBJECT_ID} (got {MAX_OBJECT_ID + 1})"
    )
    assert "5000-digit integer" in (validate_plan(LONG_ID, objects).reason or "")


# --- session files ------------------------------------------------------------------------


EVENTS = ("ev-0001", "ev-0002", "ev-0003", "ev-0004")


def damaged_session(tmp_path: Path) -> Path:
    """A session of four events, three of them damaged as a crash or a bad disk leaves them:
    ev-0001's masks.npz cut in half, ev-0002's event.json torn, ev-0003's post_marked.jpg
    without its end; decisions.jsonl and events.jsonl end in a torn line."""
    root = tmp_path / "session"
    recorder = SessionRecorder(root, Config(), "run")
    for event_id in EVENTS:
        request = make_request(event_id=event_id)
        write_event_dir(recorder.event_dir(event_id), request.event, request.payload)
        with (root / layout.EVENTS_FILE).open("a") as fh:
            fh.write(json.dumps({"event_id": event_id, "trigger": "event"}) + "\n")
        recorder.record_decision(waited_decision(event_id))
    recorder.close("completed")
    events = root / layout.EVENTS_DIR
    masks = events / "ev-0001" / "masks.npz"
    masks.write_bytes(masks.read_bytes()[: masks.stat().st_size // 2])
    meta = events / "ev-0002" / "event.json"
    meta.write_text(meta.read_text()[:40])
    marked = events / "ev-0003" / "post_marked.jpg"
    marked.write_bytes(marked.read_bytes()[: marked.stat().st_size // 2])
    with (root / layout.DECISIONS_FILE).open("a") as fh:
        fh.write(waited_decision("ev-0005").model_dump_json()[:30])  # the crash, mid-write
    with (root / layout.EVENTS_FILE).open("a") as fh:
        fh.write('{"event_id": "ev-00')
    return root


def test_a_damaged_event_directory_names_the_file(tmp_path: Path) -> None:
    events = damaged_session(tmp_path) / layout.EVENTS_DIR
    expected = {
        "ev-0001": r"masks\.npz: unreadable: BadZipFile",
        "ev-0002": r"event\.json: unreadable",
        "ev-0003": r"post_marked\.jpg: truncated JPEG",
    }
    for event_id, words in expected.items():
        with pytest.raises(SessionError, match=words) as caught:
            read_event_dir(events / event_id)
        assert "\n" not in str(caught.value)
    assert read_event_dir(events / "ev-0004").event.event_id == "ev-0004"


def test_replaying_a_damaged_session_reports_each_damaged_event_and_plans_the_rest(
    tmp_path: Path,
) -> None:
    root = damaged_session(tmp_path)
    result = runner.invoke(app, ["replay", str(root), "--planner", "rules"])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stdout.splitlines() if line.startswith("event ")]
    assert len(lines) == 4, result.stdout
    assert "ev-0001: not re-planned" in lines[0] and "masks.npz" in lines[0]
    assert "ev-0002: not re-planned" in lines[1] and "event.json" in lines[1]
    assert "ev-0003: not re-planned" in lines[2] and "post_marked.jpg" in lines[2]
    assert lines[3].startswith("event ev-0004 [rules]: ")  # the intact one is planned
    assert "4 recorded events re-planned" in result.stdout


def test_the_report_of_a_damaged_session_names_what_it_skipped(tmp_path: Path) -> None:
    root = damaged_session(tmp_path)
    result = runner.invoke(app, ["report", str(root)])
    assert result.exit_code == 0, result.output
    page = (root / layout.REPORT_FILE).read_text()
    assert "decisions.jsonl:5: skipped a torn last line" in page
    assert "events.jsonl:5: skipped a torn last line" in page
    assert "ev-0001/masks.npz: unreadable: BadZipFile" in page
    assert "ev-0002/event.json: unreadable" in page
    assert "ev-0003/post_marked.jpg: truncated JPEG" in page
    assert page.count("class='event'") == 4  # every event still has its section
    assert '<img src="events/ev-0003/post_marked.jpg"' not in page  # the torn JPEG is skipped
    assert '<img src="events/ev-0003/post.jpg"' in page  # for the whole I⁺ beside it
    assert '<img src="events/ev-0004/post_marked.jpg"' in page
    assert page.count('class="status waited"') == 4  # the four whole decisions


def test_a_damaged_line_before_the_last_is_still_an_error(tmp_path: Path) -> None:
    root = damaged_session(tmp_path)
    path = root / layout.DECISIONS_FILE
    lines = path.read_text().splitlines()
    lines[1] = lines[1][:25]
    path.write_text("\n".join(lines))
    result = runner.invoke(app, ["report", str(root)])
    assert result.exit_code == 2
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1 and f"{path}:2: not a decision" in errors[0], errors
