"""The API key reaches the model endpoint and nothing else: no log line, no session file.

The key is deliberately *not* registered with the log redaction here, so the test checks that
planning never writes it in the first place (redaction is only the last line of defence),
including when a provider quotes the key back in an error body.
"""

from __future__ import annotations

import base64
import io
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from assistd import logs
from assistd.config import Config, PlannerConfig
from assistd.logs import configure_logging
from assistd.session.event_dir import write_event_dir, write_plan_records
from assistd.session.recorder import SessionRecorder
from assistd.types import Decision, DecisionStatus
from tests.fake_vlm import API_KEY, GOOD_PLAN, FakeVLM, Reply, completion, make_request, plan_once

ECHO = {"error": {"message": f"Incorrect API key provided: {API_KEY}", "key": API_KEY}}


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> Iterator[io.StringIO]:
    monkeypatch.setattr(logs, "_secrets", set())
    stream = io.StringIO()
    configure_logging("debug", "json", stream=stream)
    root = logging.getLogger()
    levels = {name: logging.getLogger(name).level for name in ("", "httpx", "httpcore")}
    for name in levels:
        logging.getLogger(name).setLevel(logging.DEBUG)  # every library line, too
    yield stream
    for name, level in levels.items():
        logging.getLogger(name).setLevel(level)
    root.handlers.clear()
    configure_logging("info")


def _files_under(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()]


async def test_the_key_is_in_no_log_line_and_no_file(captured: io.StringIO, tmp_path: Path) -> None:
    scripts = [
        [Reply(401, ECHO)],
        [Reply(500, ECHO), Reply(429, ECHO, {"Retry-After": "0"}), completion(GOOD_PLAN)],
        [completion(f"no JSON, but the key: {API_KEY}"), completion(GOOD_PLAN)],
        [Reply(403, f"forbidden for key {API_KEY}")],
    ]
    session = SessionRecorder.create(
        Config(planner=PlannerConfig(kind="openai")), "test", tmp_path / "session"
    )
    for n, script in enumerate(scripts):
        request = make_request(event_id=f"e{n:04d}")
        with FakeVLM(script) as vlm:
            result = await plan_once(vlm.planner_config(retry_backoff_s=0.01), request)
        assert all(r.headers["Authorization"] == f"Bearer {API_KEY}" for r in vlm.received)
        event_dir = session.event_dir(request.event_id)
        write_event_dir(event_dir, request.event, request.payload)
        write_plan_records(event_dir, result)
        status = result.final_status or DecisionStatus.EXECUTED
        session.record_decision(Decision(status=status, **result.decision_fields()))
        assert API_KEY not in repr(result)
    session.close("ok")

    log_text = captured.getvalue()
    assert "planned" in log_text and "rejection_reason" in log_text  # logging did happen
    encoded = base64.b64encode(API_KEY.encode()).decode()
    assert API_KEY not in log_text and encoded not in log_text
    files = _files_under(tmp_path)
    assert any(p.name == "response.json" for p in files)
    for path in files:
        data = path.read_bytes()
        assert API_KEY.encode() not in data, path
        assert encoded.encode() not in data, path
    # The provider's echo is kept, with the key scrubbed out.
    first = (tmp_path / "session" / "events" / "e0000" / "response.json").read_text()
    assert "Incorrect API key provided: ***" in first
