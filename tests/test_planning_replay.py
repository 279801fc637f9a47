"""The replay planner: a recorded decision re-runs to the same outcome without a model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from assistd.config import PlannerConfig
from assistd.errors import SessionError
from assistd.planning.base import PlanResult
from assistd.planning.replay import ReplayPlanner, VirtualClock
from assistd.planning.rules import RulesPlanner
from assistd.session.event_dir import write_event_dir, write_plan_records
from tests.fake_vlm import (
    GOOD_PLAN,
    FakeVLM,
    Reply,
    completion,
    make_request,
    pick_place,
    plan_json,
    plan_once,
)


def cfg(vlm: FakeVLM, **overrides: Any) -> PlannerConfig:
    values: dict[str, Any] = {
        "read_timeout_s": 0.3,
        "deadline_s": 3.0,
        "retry_backoff_s": 0.02,
        "retry_backoff_max_s": 0.1,
    }
    return vlm.planner_config(**(values | overrides))


async def live(replies: list[Reply], **overrides: Any) -> PlanResult:
    with FakeVLM(replies) as vlm:
        return await plan_once(cfg(vlm, **overrides))


def same_decision(a: PlanResult, b: PlanResult) -> None:
    assert a.plan == b.plan
    assert a.rejection_reason == b.rejection_reason
    assert a.raw_answer == b.raw_answer
    assert a.prompt_version == b.prompt_version
    assert [(c.turn, c.attempt, c.status, c.error, c.finish_reason) for c in a.calls] == [
        (c.turn, c.attempt, c.status, c.error, c.finish_reason) for c in b.calls
    ]
    assert [c.backoff_s for c in a.calls] == pytest.approx([c.backoff_s for c in b.calls])
    assert (a.prompt_tokens, a.completion_tokens) == (b.prompt_tokens, b.completion_tokens)


SCRIPTS = {
    "plain": [completion(GOOD_PLAN)],
    "retries and a re-ask": [
        Reply(500, "down"),
        Reply(delay_s=1.0),  # a timeout
        completion(GOOD_PLAN[:30], finish_reason="length"),
        completion(GOOD_PLAN),
    ],
    "rejected": [
        completion(plan_json(pick_place(42, 3))),
        completion("I think the answer is five."),
    ],
    "deadline": [Reply(delay_s=2.0) for _ in range(6)],
}


@pytest.mark.parametrize("script", sorted(SCRIPTS))
async def test_replay_reproduces_the_recorded_decision(script: str, tmp_path: Path) -> None:
    overrides = {"deadline_s": 1.0, "max_retries": 6} if script == "deadline" else {}
    original = await live(SCRIPTS[script], **overrides)
    request = make_request()
    event_dir = write_event_dir(
        tmp_path / "events" / request.event_id, request.event, request.payload
    )
    write_plan_records(event_dir, original)
    # No server runs now: the replay must not need one.
    replay = ReplayPlanner.from_event_dir(event_dir)
    again = await replay.plan(request)
    assert again.planner == "replay"
    same_decision(original, again)
    # And a replay of the replay's own records is the same again.
    write_plan_records(tmp_path / "again", again)
    third = await ReplayPlanner.from_event_dir(tmp_path / "again").plan(request)
    same_decision(original, third)


async def test_replay_from_a_session_by_event_id_then_by_order(tmp_path: Path) -> None:
    first = await live([completion(GOOD_PLAN)])
    wait_plan = plan_json(
        [{"type": "wait", "code": "no_valid_completion", "reason": "no valid completion"}]
    )
    second_request = make_request(event_id="e0002")
    with FakeVLM([completion(wait_plan)]) as vlm:
        second = await plan_once(cfg(vlm), second_request)
    session = tmp_path / "session"
    write_plan_records(session / "events" / "e0001", first)
    write_plan_records(session / "events" / "e0002", second)
    replay = ReplayPlanner.from_session(session)
    same_decision(first, await replay.plan(make_request(event_id="e0001")))
    same_decision(second, await replay.plan(second_request))
    # A re-run whose events are numbered differently is matched by order.
    renumbered = ReplayPlanner.from_session(session)
    same_decision(first, await renumbered.plan(make_request(event_id="x1")))
    same_decision(second, await renumbered.plan(make_request(event_id="x2")))
    missing = await renumbered.plan(make_request(event_id="x3"))
    assert missing.plan is None and "no recorded planner answer" in (missing.rejection_reason or "")


async def test_replay_of_a_rules_decision_revalidates_the_answer(tmp_path: Path) -> None:
    from assistd.geometry.calibration import load_default
    from assistd.sim.scenarios import suite
    from tests.test_planning_rules import object_map_of

    cal = load_default()
    scenario = suite("demo", cal)[0]
    object_map = object_map_of(scenario.final_world(), cal)
    request = make_request("post_only", object_map)
    original = await RulesPlanner(cal).plan(request)
    write_plan_records(tmp_path, original)
    again = await ReplayPlanner.from_event_dir(tmp_path).plan(request)
    assert again.plan == original.plan and again.ok
    # Against a scene where the chosen block is gone, the recorded answer no longer passes.
    fewer = make_request("post_only", type(object_map)({1: object_map[1]}))
    stale = await ReplayPlanner.from_event_dir(tmp_path).plan(fewer)
    assert stale.plan is None and "is not in the object map" in (stale.rejection_reason or "")


async def test_a_diverging_replay_is_a_rejection(tmp_path: Path) -> None:
    original = await live([completion("prose"), completion(GOOD_PLAN)])
    record = dict(original.response_record)
    record["exchanges"] = record["exchanges"][:1]  # the re-ask's answer is lost
    (tmp_path / "response.json").write_text(json.dumps(record))
    result = await ReplayPlanner.from_event_dir(tmp_path).plan(make_request())
    assert result.plan is None
    assert "replay diverged" in (result.rejection_reason or "")


async def test_a_broken_record_is_a_rejection_not_an_exception(tmp_path: Path) -> None:
    (tmp_path / "response.json").write_text("{not json")
    result = await ReplayPlanner.from_event_dir(tmp_path).plan(make_request())
    assert result.plan is None and "unreadable planner record" in (result.rejection_reason or "")
    with pytest.raises(SessionError):
        ReplayPlanner.from_session(tmp_path / "nowhere")


async def test_virtual_clock() -> None:
    clock = VirtualClock()
    await clock.sleep(1.5)
    await clock.sleep(-1)
    assert clock() == 1.5


def test_a_record_nested_too_deeply_is_one_line(tmp_path: Path) -> None:
    from assistd.errors import SessionError
    from assistd.planning.replay import load_record

    path = tmp_path / "response.json"
    path.write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(SessionError, match="nested too deeply"):
        load_record(path)


async def test_an_answer_recorded_before_waits_had_a_code_replays_with_the_code_inferred(
    tmp_path: Path,
) -> None:
    request = make_request()
    event_dir = write_event_dir(tmp_path / "e", request.event, request.payload)
    old = {"reasoning": "", "goal": "complete 2+3=", "actions": [{"type": "wait", "reason": ""}]}
    for reason, code in [
        ("no valid completion: the candidates hold no 5", "no_valid_completion"),
        ("the person is still moving", "other"),
    ]:
        old["actions"] = [{"type": "wait", "reason": reason}]
        answer = json.dumps(old)
        recorded = PlanResult(
            planner="rules",
            mode="proposed",
            event_id=request.event_id,
            plan=None,
            rejection_reason="invalid plan: actions[0].wait.code: Field required",
            raw_answer=answer,
            response_record={"kind": "answer", "planner": "rules", "answer": answer},
        )
        write_plan_records(event_dir, recorded)
        again = await ReplayPlanner.from_event_dir(event_dir).plan(request)
        assert again.plan is not None, again.rejection_reason
        (wait,) = again.plan.actions
        assert (wait.type, getattr(wait, "code", None)) == ("wait", code)


async def test_a_backoff_that_overslept_the_deadline_replays_as_it_ran(tmp_path: Path) -> None:
    """On a loaded machine a backoff can sleep past the deadline; the client then gives up
    before its next call. The replay's clock sleeps exactly, so it must be told (the record's
    ``deadline_passed_after``) or it would make a call the recording does not have. The
    model is mocked (httpx.MockTransport): every call times out after 0.3 s of a manual clock,
    and every sleep overshoots by 0.3 s."""
    import httpx

    clock = VirtualClock()

    def time_out(request: httpx.Request) -> httpx.Response:
        clock.now += 0.3
        raise httpx.ReadTimeout("no answer", request=request)

    async def oversleep(seconds: float) -> None:
        clock.now += seconds + 0.3

    config = PlannerConfig(
        kind="openai", base_url="http://model.invalid/v1", read_timeout_s=0.3,
        deadline_s=1.0, retry_backoff_s=0.02, retry_backoff_max_s=0.05, max_retries=6,
    )  # fmt: skip
    request = make_request()
    original = await plan_once(
        config, request, transport=httpx.MockTransport(time_out), sleep=oversleep, clock=clock
    )
    assert "the decision deadline passed" in (original.rejection_reason or ""), original
    assert len(original.calls) == 2
    event_dir = write_event_dir(
        tmp_path / "events" / request.event_id, request.event, request.payload
    )
    write_plan_records(event_dir, original)
    again = await ReplayPlanner.from_event_dir(event_dir).plan(request)
    same_decision(original, again)
