"""The VLM planner against a real chat-completions server on 127.0.0.1.

Every fault ends in a recorded rejection or a retried success within the deadline — never an
exception out of the planner and never a plan that would not pass validation.
"""

from __future__ import annotations

import asyncio
import base64
import json
import time
from typing import Any

import pytest
from pydantic import SecretStr

from assistd.config import PlannerConfig
from assistd.planning.base import PlanResult
from assistd.planning.contract import SCHEMA_NAME, plan_json_schema
from assistd.planning.prompts import PromptSet
from assistd.planning.validate import validate_plan
from assistd.planning.vlm import parse_retry_after
from assistd.planning.vlm_planner import VlmPlanner
from assistd.types import PickAction, PlaceAction
from tests.fake_vlm import (
    API_KEY,
    GOOD_PLAN,
    FakeVLM,
    Reply,
    completion,
    make_request,
    pick_place,
    plan_json,
    plan_once,
)


def config(vlm: FakeVLM, **overrides: Any) -> PlannerConfig:
    values: dict[str, Any] = {
        "model": "test-vlm",
        "provider": "openai",
        "connect_timeout_s": 1.0,
        "read_timeout_s": 1.0,
        "deadline_s": 5.0,
        "max_retries": 3,
        "retry_backoff_s": 0.02,
        "retry_backoff_max_s": 0.1,
    }
    return vlm.planner_config(**(values | overrides))


async def run(vlm: FakeVLM, request: Any = None, **overrides: Any) -> PlanResult:
    return await plan_once(config(vlm, **overrides), request)


def assert_safe(result: PlanResult, request: Any = None) -> None:
    """A rejection has no plan; a plan passes validation against the event's object map."""
    if result.plan is None:
        assert result.rejection_reason
    else:
        object_map = (request or make_request()).event.object_map
        assert validate_plan(result.plan, object_map).ok
    assert result.response_record["exchanges"] is not None  # every call is on record
    assert len(result.response_record["exchanges"]) == result.planner_calls


def user_parts(body: dict[str, Any]) -> list[dict[str, Any]]:
    user = next(m for m in body["messages"] if m["role"] == "user")
    parts: list[dict[str, Any]] = user["content"]
    return parts


# --- the request ---------------------------------------------------------------------------


async def test_request_carries_images_ids_schema_and_bearer_key() -> None:
    request = make_request("proposed")
    with FakeVLM([completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, request)
    assert result.ok, result.rejection_reason
    assert result.plan is not None
    assert result.plan.actions[0] == PickAction(type="pick", target_id=5)
    assert isinstance(result.plan.actions[1], PlaceAction)
    (received,) = vlm.received
    assert received.path == "/v1/chat/completions"
    assert received.headers["Authorization"] == f"Bearer {API_KEY}"
    body = received.body
    assert body["model"] == "test-vlm"
    assert body["temperature"] == 0.0
    fmt = body["response_format"]
    assert fmt["type"] == "json_schema"
    assert fmt["json_schema"]["name"] == SCHEMA_NAME
    assert fmt["json_schema"]["strict"] is True
    assert fmt["json_schema"]["schema"] == plan_json_schema()
    # The images are the payload's JPEG bytes, as base64 data URLs, I⁻ before I⁺.
    urls = [p["image_url"]["url"] for p in user_parts(body) if p["type"] == "image_url"]
    prefix = "data:image/jpeg;base64,"
    assert all(u.startswith(prefix) for u in urls)
    sent = [base64.b64decode(u[len(prefix) :]) for u in urls]
    payload = request.payload
    assert sent == [payload.image("pre"), payload.image("post_marked")]
    # Every object ID with its anchor, as JSON.
    texts = "\n".join(p["text"] for p in user_parts(body) if p["type"] == "text")
    id_list = json.loads(texts.split("pixels):\n", 1)[1].split("\n", 1)[0])
    expected = [
        {"id": o.id, "anchor": [round(o.anchor[0]), round(o.anchor[1])]} for o in payload.objects
    ]
    assert id_list == expected
    # Tokens, latency and the prompt version are recorded.
    assert result.planner_calls == 1
    assert result.prompt_tokens == 1200 and result.completion_tokens == 80
    assert result.latency_s > 0
    assert result.prompt_version == PromptSet.load().version("proposed")
    # The session's request record has the images elided, not inlined.
    recorded = json.dumps(result.request_record)
    assert "base64,<" in recorded and urls[0] not in recorded


@pytest.mark.parametrize(
    ("mode", "labels"),
    [
        ("proposed", ["pre", "post_marked"]),
        ("post_only", ["post_marked"]),
        ("request_driven", ["post_marked"]),
        ("always_on", ["clip_00", "clip_01", "clip_02", "clip_03", "post_marked"]),
    ],
)
async def test_modes_decide_what_the_payload_carries(mode: Any, labels: list[str]) -> None:
    request = make_request(mode)
    with FakeVLM([completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, request)
    assert result.ok and result.mode == mode
    body = vlm.received[0].body
    urls = [p["image_url"]["url"] for p in user_parts(body) if p["type"] == "image_url"]
    expected = [request.payload.image(label) for label in labels]
    assert [base64.b64decode(u.split(",", 1)[1]) for u in urls] == expected
    system = body["messages"][0]["content"]
    texts = " ".join(p["text"] for p in user_parts(body) if p["type"] == "text")
    instruction = "Complete the equation by placing the appropriate block."
    assert (instruction in texts) == (mode == "request_driven")
    if mode == "proposed":
        assert "before and after an interaction" in system
    elif mode == "always_on":
        assert "a sequence of observations" in system
    else:
        assert "one observation of the current workspace state" in system
        assert "interaction" not in system  # the event-driven description is removed


async def test_proposed_without_the_pre_image_is_rejected_without_a_call() -> None:
    with FakeVLM([completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, make_request("proposed", with_pre=False))
    assert result.plan is None and vlm.calls == 0
    assert "pre-event image" in (result.rejection_reason or "")


@pytest.mark.parametrize(
    ("provider", "field", "absent"),
    [
        ("vllm", "structured_outputs", "response_format"),
        ("ollama", "response_format", "structured_outputs"),
        ("gemini", "response_format", "structured_outputs"),
        ("none", None, "response_format"),
    ],
)
async def test_structured_output_by_provider(provider: str, field: str | None, absent: str) -> None:
    with FakeVLM([completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, provider=provider)
    assert result.ok
    body = vlm.received[0].body
    assert absent not in body
    assert "max_tokens" in body and "max_completion_tokens" not in body
    if provider == "vllm":
        assert body["structured_outputs"] == {"json": plan_json_schema()}
    elif field == "response_format":
        assert body["response_format"]["json_schema"]["schema"] == plan_json_schema()
        assert "strict" not in body["response_format"]["json_schema"]
    else:
        assert "structured_outputs" not in body
    # Whatever the provider does with it, the contract is stated in the system prompt.
    assert '"target_id"' in body["messages"][0]["content"]


# --- transport faults ---------------------------------------------------------------------


async def test_timeout_is_retried_and_succeeds_within_the_deadline() -> None:
    replies = [Reply(delay_s=2.0), completion(GOOD_PLAN)]
    with FakeVLM(replies) as vlm:
        t0 = time.monotonic()
        result = await run(vlm, read_timeout_s=0.3, deadline_s=3.0)
        elapsed = time.monotonic() - t0
    assert result.ok, result.rejection_reason
    assert [c.error is not None for c in result.calls] == [True, False]
    assert (result.calls[0].error or "").startswith("timeout")
    assert elapsed < 3.0


async def test_persistent_timeouts_end_in_a_rejection_at_the_deadline() -> None:
    replies = [Reply(delay_s=5.0) for _ in range(10)]
    with FakeVLM(replies) as vlm:
        t0 = time.monotonic()
        result = await run(vlm, read_timeout_s=0.4, deadline_s=1.0, max_retries=10)
        elapsed = time.monotonic() - t0
    assert result.plan is None
    assert "timeout" in (result.rejection_reason or "")
    assert elapsed < 1.0 + 0.5
    assert_safe(result)


async def test_server_error_is_retried() -> None:
    replies = [Reply(500, {"error": {"message": "overloaded"}}), completion(GOOD_PLAN)]
    with FakeVLM(replies) as vlm:
        result = await run(vlm)
    assert result.ok
    assert [c.status for c in result.calls] == [500, 200]
    assert result.calls[0].backoff_s > 0


async def test_persistent_server_errors_are_rejected_after_bounded_retries() -> None:
    with FakeVLM([Reply(503, "busy") for _ in range(10)]) as vlm:
        result = await run(vlm, max_retries=2)
    assert result.plan is None and vlm.calls == 3
    assert "HTTP 503" in (result.rejection_reason or "")
    assert "gave up after 3 attempts" in (result.rejection_reason or "")
    assert_safe(result)


async def test_429_waits_for_retry_after() -> None:
    replies = [Reply(429, {"error": {"message": "slow down"}}, {"Retry-After": "1"})]
    with FakeVLM([*replies, completion(GOOD_PLAN)]) as vlm:
        t0 = time.monotonic()
        result = await run(vlm)
        elapsed = time.monotonic() - t0
    assert result.ok
    assert result.calls[0].status == 429 and result.calls[0].retry_after_s == 1.0
    assert result.calls[0].backoff_s >= 1.0
    assert 1.0 <= elapsed < 3.0


async def test_429_with_a_retry_after_beyond_the_limit_is_rejected_at_once() -> None:
    with FakeVLM([Reply(429, "", {"Retry-After": "120"}), completion(GOOD_PLAN)]) as vlm:
        t0 = time.monotonic()
        result = await run(vlm, max_retry_after_s=10.0)
        elapsed = time.monotonic() - t0
    assert result.plan is None and vlm.calls == 1
    assert "Retry-After 120 s" in (result.rejection_reason or "")
    assert elapsed < 1.0


async def test_429_retry_after_past_the_deadline_is_rejected() -> None:
    with FakeVLM([Reply(429, "", {"Retry-After": "4"}), completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, deadline_s=2.0)
    assert result.plan is None and vlm.calls == 1
    assert "no time left to retry within the deadline" in (result.rejection_reason or "")


async def test_client_errors_are_not_retried() -> None:
    with FakeVLM([Reply(400, {"error": {"message": "bad model"}}), completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm)
    assert result.plan is None and vlm.calls == 1
    assert "HTTP 400" in (result.rejection_reason or "") and "bad model" in (
        result.rejection_reason or ""
    )


async def test_unreachable_endpoint_is_rejected() -> None:
    with FakeVLM() as vlm:
        url = vlm.base_url  # the port is closed once the server has stopped
        cfg = config(vlm, max_retries=1)
    result = await plan_once(cfg.model_copy(update={"base_url": url}))
    assert result.plan is None
    assert "connect" in (result.rejection_reason or "")
    assert result.planner_calls == 2


async def test_malformed_200_is_retried() -> None:
    with FakeVLM([Reply(200, {"unexpected": True}), completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm)
    assert result.ok and vlm.calls == 2


# --- answer faults --------------------------------------------------------------------------

TRUNCATED = GOOD_PLAN[: len(GOOD_PLAN) // 2]

BAD_ANSWERS = {
    "truncated": (completion(TRUNCATED, finish_reason="length"), "finish_reason=length"),
    "refusal": (completion(None, refusal="I can't help with that."), "the model refused"),
    "empty": (completion(""), "the answer is empty"),
    "prose": (completion("I would pick the 5 and put it after the equals sign."), "not JSON"),
    "unknown primitive": (
        completion(plan_json([{"type": "push", "target_id": 5}])),
        "unknown primitive 'push'",
    ),
    "unknown id": (
        completion(plan_json(pick_place(42, 3))),
        "object 42 is not in the object map",
    ),
    "nan": (
        completion(
            '{"reasoning": "r", "goal": "g", "actions": [{"type": "pick", "target_id": 5}, '
            '{"type": "place", "reference_id": 3, "relative_pos": "right", "offset_scale": NaN}]}'
        ),
        "non-finite number NaN",
    ),
    "extra field": (
        completion(plan_json([{"type": "pick", "target_id": 5, "x": 0.12}, *pick_place(5, 3)[1:]])),
        "actions[0].x: Extra inputs are not permitted",
    ),
    "string id": (
        completion(plan_json([{"type": "pick", "target_id": "5"}, *pick_place(5, 3)[1:]])),
        "actions[0].target_id: Input should be a valid integer",
    ),
    "forty actions": (
        completion(plan_json(pick_place(5, 3) * 20)),
        "the plan has 40 actions; at most 8",
    ),
    "place without pick": (
        completion(plan_json(pick_place(5, 3)[1:])),
        "place without a preceding pick",
    ),
    "top-level extra": (
        completion(json.dumps({**json.loads(GOOD_PLAN), "confidence": 0.9})),
        "confidence: Extra inputs are not permitted",
    ),
    "content filter": (
        completion(None, finish_reason="content_filter"),
        "content filter",
    ),
}


@pytest.mark.parametrize("fault", sorted(BAD_ANSWERS))
async def test_unusable_answers_are_rejected_after_one_reask(fault: str) -> None:
    reply, reason = BAD_ANSWERS[fault]
    with FakeVLM([reply, reply, reply]) as vlm:
        result = await run(vlm)
    assert result.plan is None
    assert reason in (result.rejection_reason or ""), result.rejection_reason
    expected_calls = 1 if fault == "content filter" else 2  # a filter's verdict is final
    assert vlm.calls == expected_calls
    if expected_calls == 2:
        assert "(after a re-ask)" in (result.rejection_reason or "")
        reask = vlm.received[1].body["messages"][-1]
        assert reask["role"] == "user" and "could not be used" in reask["content"]
    assert_safe(result)


@pytest.mark.parametrize("fault", ["truncated", "refusal", "prose", "unknown id", "nan"])
async def test_a_reask_can_recover(fault: str) -> None:
    reply, reason = BAD_ANSWERS[fault]
    with FakeVLM([reply, completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm)
    assert result.ok, result.rejection_reason
    assert [c.turn for c in result.calls] == [0, 1]
    reask = vlm.received[1].body["messages"][-1]["content"]
    assert reason.split("'")[0].strip() in reask  # the re-ask says what was wrong
    assert_safe(result)


async def test_no_reask_when_disabled() -> None:
    reply, _ = BAD_ANSWERS["prose"]
    with FakeVLM([reply, completion(GOOD_PLAN)]) as vlm:
        result = await run(vlm, max_reasks=0)
    assert result.plan is None and vlm.calls == 1


async def test_a_wait_plan_is_accepted() -> None:
    wait = plan_json(
        [{"type": "wait", "code": "no_valid_completion", "reason": "no valid completion"}],
        goal="2+3=?",
    )
    with FakeVLM([completion(wait)]) as vlm:
        result = await run(vlm)
    assert result.ok and result.outcome == "wait"


async def test_ground_check_rejects_what_grounding_cannot_do() -> None:
    calls: list[int] = []

    def outside_envelope(plan: Any, object_map: Any) -> str | None:
        calls.append(len(plan.actions))
        return "place right of 3 leaves the workspace envelope"

    with FakeVLM([completion(GOOD_PLAN), completion(GOOD_PLAN)]) as vlm:
        result = await plan_once(config(vlm), ground_check=outside_envelope)
    assert result.plan is None and calls == [2, 2]
    assert "grounding: place right of 3 leaves the workspace envelope" in (
        result.rejection_reason or ""
    )


async def test_cancellation_propagates() -> None:
    with FakeVLM([Reply(delay_s=5.0)]) as vlm:
        planner = VlmPlanner(config(vlm), SecretStr(API_KEY))
        task = asyncio.create_task(planner.plan(make_request()))
        await asyncio.sleep(0.2)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        await planner.aclose()


def test_retry_after_parsing() -> None:
    assert parse_retry_after("3") == 3.0
    assert parse_retry_after(" 0 ") == 0.0
    assert parse_retry_after("-5") == 0.0
    assert parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert parse_retry_after("inf") is None
    date = "Wed, 21 Oct 2015 07:28:30 GMT"
    assert parse_retry_after(date, now=1445412480.0) == pytest.approx(30.0)


async def test_a_redirect_is_not_followed() -> None:
    with FakeVLM(
        [Reply(307, "", {"Location": "http://example.invalid/v1/chat/completions"})]
    ) as vlm:
        result = await run(vlm)
    assert result.plan is None and vlm.calls == 1
    assert "HTTP 307" in (result.rejection_reason or "")
