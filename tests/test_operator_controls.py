"""The controller under the operator's controls: confirmation, veto, pause and stop.

The frames are the simulator's and the parser is the real one; the planner and the robot phase
are the stand-ins of test_controller_recheck (a fixed plan, an actuator that records that it
was called), and "the page" is the test calling :class:`~assistd.loop.operator.Operator` the
way the page's handlers do (the page itself, in a browser, is tests/test_operator_page.py).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from assistd.channels import Channel, Overflow
from assistd.loop.controller import ActResult, Controller
from assistd.loop.operator import Operator
from assistd.types import (
    Decision,
    DecisionStatus,
    Event,
    EventSnapshot,
    Frame,
    ObjectMap,
    Outcome,
    Plan,
    Trigger,
)
from tests.test_controller_recheck import RecordingActuator, frames, make_controller

__all__ = ["frames"]  # the fixture, shared with test_controller_recheck

Page = Callable[[Operator, Controller], Awaitable[None]]


class EndlessActuator(RecordingActuator):
    """A robot phase that moves until it is cancelled."""

    def __init__(self) -> None:
        super().__init__()
        self.cancelled = False

    async def act(self, plan: Plan, objects: ObjectMap, event: Event) -> ActResult:
        self.plans.append(plan)
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            self.cancelled = True
            raise
        raise AssertionError("unreachable")


async def decide(
    post: Frame,
    operator: Operator,
    page: Page | None = None,
    actuator: RecordingActuator | None = None,
    newer: EventSnapshot | None = None,
) -> tuple[list[Decision], RecordingActuator]:
    events: Channel[EventSnapshot] = Channel("events", 4, Overflow.BLOCK)
    actuator = actuator or RecordingActuator()
    decisions: list[Decision] = []
    controller = make_controller(
        events, post, actuator, on_decision=decisions.append, operator=operator
    )
    await events.put(EventSnapshot("ev0001", Trigger.EVENT, None, post, 0, 0, 0.0, 0.0))
    if newer is None:
        events.close()
    running = asyncio.create_task(controller.run())
    if page is not None:
        await page(operator, controller)
    if newer is not None:
        await events.put(newer)
        events.close()
    await asyncio.wait_for(running, 20)
    return decisions, actuator


async def until_pending(operator: Operator) -> None:
    for _ in range(400):
        if operator.pending is not None:
            return
        await asyncio.sleep(0.01)
    raise AssertionError("no plan came to wait for confirmation")


async def test_without_ok_in_time_the_plan_becomes_a_not_confirmed_wait(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    post = frames[0]
    decisions, actuator = await decide(post, Operator("ui", confirm_timeout_s=0.2))
    (decision,) = decisions
    assert decision.status is DecisionStatus.WAITED
    assert decision.rejection_reason == "not_confirmed: no OK on the operator page within 0.2 s"
    assert decision.actions  # what was proposed is on record
    assert actuator.plans == []


async def test_ok_lets_the_plan_move_the_arm(frames: tuple[Frame, Frame, Frame]) -> None:
    async def press_ok(operator: Operator, controller: Controller) -> None:
        await until_pending(operator)
        assert operator.pending is not None and operator.pending.deadline is not None
        assert "pick" in operator.pending.text
        assert operator.ok() == "ev0001"

    decisions, actuator = await decide(frames[0], Operator("ui", 30.0), press_ok)
    assert [d.status for d in decisions] == [DecisionStatus.EXECUTED]
    assert len(actuator.plans) == 1


async def test_a_veto_during_confirmation_is_recorded_and_nothing_moves(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    async def press_veto(operator: Operator, controller: Controller) -> None:
        await until_pending(operator)
        assert operator.veto() == "ev0001"
        assert operator.ok() is None  # too late for OK

    decisions, actuator = await decide(frames[0], Operator("ui", 30.0), press_veto)
    (decision,) = decisions
    assert decision.status is DecisionStatus.VETOED
    assert decision.rejection_reason == "vetoed on the operator page"
    assert actuator.plans == []


async def test_a_veto_while_the_planner_works_holds_a_plan_that_needs_no_confirmation(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    operator = Operator("never")
    operator.begin("ev0001")  # the controller took the event; the page's veto comes now
    assert operator.veto() == "ev0001"
    assert await operator.approve("ev0001", "pick 1, place right of 2") == "vetoed"
    operator.done("ev0001")
    assert operator.veto() is None  # nothing in hand any more
    assert await operator.approve("ev0002", "pick 1, place right of 2") == "go"


async def test_while_paused_no_plan_moves_and_resume_lets_the_next_one(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    operator = Operator("never")
    operator.pause()
    decisions, actuator = await decide(frames[0], operator)
    (decision,) = decisions
    assert decision.status is DecisionStatus.VETOED
    assert decision.rejection_reason == "assistance is paused on the operator page"
    assert actuator.plans == []
    operator.resume()
    decisions, actuator = await decide(frames[0], operator)
    assert [d.status for d in decisions] == [DecisionStatus.EXECUTED]


async def test_stop_sends_the_arm_stop_cancels_the_motion_and_pauses(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    stops: list[str] = []

    async def arm_stop() -> None:
        stops.append("stop")

    async def press_stop(operator: Operator, controller: Controller) -> None:
        for _ in range(400):
            if operator._motion is not None:
                break
            await asyncio.sleep(0.01)
        assert await operator.stop() is True

    actuator = EndlessActuator()
    operator = Operator("never", stop_arm=arm_stop)
    decisions, _ = await decide(frames[0], operator, press_stop, actuator)
    assert stops == ["stop"] and actuator.cancelled and operator.paused
    (failed,) = decisions
    assert failed.status is DecisionStatus.FAILED
    assert failed.verification == Outcome(
        verified=False,
        attempts=1,
        failure="Stopped",
        detail="stopped on the operator page (assistance paused)",
    )


async def test_a_new_event_during_confirmation_makes_the_plan_stale(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    post = frames[0]
    newer = EventSnapshot("ev0002", Trigger.EVENT, None, post, 0, 0, 0.0, 0.0)

    async def wait_for_pending(operator: Operator, controller: Controller) -> None:
        await until_pending(operator)

    operator = Operator("ui", confirm_timeout_s=0.5)
    decisions, actuator = await decide(post, operator, wait_for_pending, newer=newer)
    assert [(d.event_id, d.status) for d in decisions] == [
        ("ev0001", DecisionStatus.STALE),
        ("ev0002", DecisionStatus.WAITED),  # not confirmed in its own window
    ]
    assert "superseded by ev0002" in (decisions[0].rejection_reason or "")
    assert actuator.plans == []
