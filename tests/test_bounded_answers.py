"""Bounded answers: a model server that sends without end, or announces a huge body, costs
the daemon at most ``planner.max_response_bytes`` of memory and the decision's deadline, and
``assistd doctor`` has one deadline for its network check whatever the server does.

The servers are real (``tests/fake_vlm.py``'s ThreadingHTTPServer on 127.0.0.1), streaming
chunk by chunk; :attr:`FakeVLM.streamed` counts what left the server, which bounds what the
client can have read. Unbounded, the client would read ~30 MB/s from these servers for the
whole deadline (and the doctor check for ever).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pydantic import SecretStr, ValidationError

from assistd.config import Config, PlannerConfig
from assistd.doctor import check_endpoint
from assistd.planning.base import PlanResult
from assistd.planning.prompts import PromptSet
from assistd.planning.replay import ReplayPlanner
from assistd.planning.vlm import RECORD_BODY_CHARS
from assistd.planning.vlm_planner import VlmPlanner
from assistd.session.event_dir import write_event_dir, write_plan_records
from tests.fake_vlm import API_KEY, GOOD_PLAN, FakeVLM, Stream, completion, make_request

LIMIT = 200_000
"""The tests' ``max_response_bytes``: small, so that the cut is far from the socket buffers."""

STREAM_BOUND = 16_000_000
"""What a server may have sent once the client stopped at LIMIT: the limit plus what the
loopback socket buffers hold (a few MB each way). Unbounded reading passes it in < 1 s."""

ANSWER_START = b'{"choices": [{"index": 0, "message": {"role": "assistant", "content": "'
ENDLESS = Stream(prefix=ANSWER_START, interval_s=0.002)
"""An HTTP 200 whose answer never ends: 64 KB every 2 ms, ~30 MB/s, until the client hangs up."""


def config(vlm: FakeVLM, **overrides: Any) -> PlannerConfig:
    values: dict[str, Any] = {
        "model": "test-vlm",
        "connect_timeout_s": 1.0,
        "read_timeout_s": 1.0,
        "deadline_s": 3.0,
        "max_retries": 0,
        "retry_backoff_s": 0.02,
        "retry_backoff_max_s": 0.05,
        "max_response_bytes": LIMIT,
    }
    return vlm.planner_config(**(values | overrides))


async def plan(vlm: FakeVLM, **overrides: Any) -> tuple[PlanResult, float]:
    planner = VlmPlanner(config(vlm, **overrides), SecretStr(API_KEY))
    start = time.monotonic()
    try:
        return await planner.plan(make_request()), time.monotonic() - start
    finally:
        await planner.aclose()


def test_the_limit_is_a_validated_planner_key() -> None:
    assert PlannerConfig().max_response_bytes == 4_000_000
    assert PlannerConfig(max_response_bytes=1000).max_response_bytes == 1000
    with pytest.raises(ValidationError, match="max_response_bytes"):
        PlannerConfig(max_response_bytes=0)


async def test_an_endless_answer_is_cut_at_the_limit_and_re_asked_once(tmp_path: Path) -> None:
    with FakeVLM([ENDLESS, ENDLESS]) as vlm:
        result, elapsed = await plan(vlm)
        streamed = vlm.streamed
        calls = vlm.calls
    reason = result.rejection_reason or ""
    assert result.plan is None
    assert "larger than planner.max_response_bytes (200000 bytes)" in reason, reason
    assert "(after a re-ask)" in reason and calls == 2  # an unusable answer: one re-ask, no loop
    assert streamed < 2 * STREAM_BOUND, streamed  # two calls, each stopped at the limit
    assert elapsed < 3.0, elapsed  # not the deadline's doing
    # What is kept for the session is bounded too, and says what was cut.
    write_plan_records(tmp_path, result)
    assert (tmp_path / "response.json").stat().st_size < 4 * RECORD_BODY_CHARS
    exchanges = json.loads((tmp_path / "response.json").read_text())["exchanges"]
    assert [e["status"] for e in exchanges] == [200, 200]
    for exchange in exchanges:
        assert len(exchange["body"]) <= RECORD_BODY_CHARS
        assert "over planner.max_response_bytes (200000)" in exchange["body_note"]
        assert "larger than planner.max_response_bytes" in exchange["error"]


async def test_a_huge_content_length_is_refused_without_reading(tmp_path: Path) -> None:
    huge = Stream(prefix=ANSWER_START, declared=300_000_000, total=300_000_000, interval_s=0.002)
    with FakeVLM([huge, completion(GOOD_PLAN)]) as vlm:
        result, elapsed = await plan(vlm)
        streamed = vlm.streamed
    assert result.ok, result.rejection_reason  # the re-ask got a usable answer
    assert streamed < STREAM_BOUND, streamed
    assert elapsed < 3.0, elapsed
    first = result.response_record["exchanges"][0]
    assert "Content-Length 300000000 is over" in first["body_note"]
    assert "the body was not read" in first["body_note"]
    # The record replays to the same decision: the refusal, the re-ask, the plan.
    request = make_request()
    event_dir = write_event_dir(tmp_path / "e", request.event, request.payload)
    write_plan_records(event_dir, result)
    replayed = await ReplayPlanner.from_event_dir(event_dir, prompts=PromptSet.load()).plan(request)
    assert replayed.ok and replayed.plan == result.plan
    assert [c.error for c in replayed.calls] == [c.error for c in result.calls]


async def test_every_attempt_is_bounded_in_bytes_and_time() -> None:
    # Server errors with endless bodies are retried as server errors, each read stopped.
    error = Stream(status=503, prefix=b'{"error": {"message": "', interval_s=0.002)
    with FakeVLM([error, error]) as vlm:
        result, elapsed = await plan(vlm, max_retries=1)
        streamed = vlm.streamed
        calls = vlm.calls
    reason = result.rejection_reason or ""
    assert "HTTP 503" in reason and "gave up after 2 attempts" in reason, reason
    assert calls == 2 and streamed < 2 * STREAM_BOUND, streamed
    assert elapsed < 3.0, elapsed
    # A body that trickles in under the limit never trips the per-read timeout (a chunk
    # every 50 ms): the decision's deadline covers the reading and ends it.
    trickle = Stream(prefix=ANSWER_START, chunk=b"a" * 1024, interval_s=0.05)
    with FakeVLM([trickle]) as vlm:
        result, elapsed = await plan(vlm, deadline_s=1.5)
    assert result.plan is None and "timeout" in (result.rejection_reason or "")
    assert elapsed < 1.5 + 0.5, elapsed


def _doctor(vlm: FakeVLM, timeout_s: float) -> tuple[threading.Thread, dict[str, Any]]:
    """``check_endpoint`` on a thread of its own: a check that never returns fails the test
    instead of hanging it."""
    out: dict[str, Any] = {}
    cfg = Config(planner=vlm.planner_config())

    def run() -> None:
        start = time.monotonic()
        out["check"] = check_endpoint(cfg, timeout_s=timeout_s)
        out["elapsed"] = time.monotonic() - start

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s + 2.0)
    return thread, out


def test_doctor_reads_no_endless_body() -> None:
    with FakeVLM([ENDLESS]) as vlm:
        thread, out = _doctor(vlm, timeout_s=2.0)
        streamed = vlm.streamed
        assert not thread.is_alive(), f"doctor still reading after 4 s ({streamed} bytes)"
    assert out["check"].status == "ok" and "HTTP 200" in out["check"].detail
    assert streamed < STREAM_BOUND, streamed
    assert vlm.received[0].path == "/v1/models"


def test_doctor_has_one_deadline_for_headers_that_never_end() -> None:
    drip = Stream(drip_headers=True, interval_s=0.2)  # a byte per 0.2 s: no read times out
    with FakeVLM([drip]) as vlm:
        thread, out = _doctor(vlm, timeout_s=1.0)
        assert not thread.is_alive(), "doctor still waiting for the headers after 3 s"
    check = out["check"]
    assert check.status == "fail" and "no answer within 1 s" in check.detail, check.detail
    assert out["elapsed"] < 2.0
