"""The closed loop's decision stage: one event in, one recorded decision out.

For each snapshot the monitor emits::

    parse I⁺ → payload → plan ─┬─ a newer event arrives first → STALE (the call is cancelled)
                               └─ plan → wait / rejection → recorded, the robot stays still
                                       → act → re-check a fresh observation → STALE if changed
                                             → gate the monitor → ground, execute, verify
                                             → EXECUTED (verified) or FAILED → monitor again

**The world does not wait for the model.** While the planner call is in flight the controller
also waits for the next event: a person who starts (and finishes) a new interaction makes the
pending plan stale, it is dropped — recorded as such, never executed — and the new event is
planned instead. A plan that does come back is re-checked against a fresh observation just
before the arm moves: if any object the plan names has moved or gone
(:mod:`assistd.perception.premotion_check`), or a person is in the middle of an interaction, it is
stale too.

Every snapshot gets exactly one final :class:`~assistd.types.Decision` in ``decisions.jsonl``
(a plan that moves the arm is preceded by an ``executing`` line of the same event, fsynced with
the event's files before the first arm command: no motion without its record), whatever
fails on the way (a parse error, a planner that cannot be reached, an arm that does not answer):
failures become REJECTED or FAILED decisions with the reason, never a lost event. So does a
shutdown (SIGTERM, a fatal camera error) that cancels the stage mid-decision: REJECTED before the
robot phase, FAILED during it, the reason starting "interrupted".

It is over 400 lines because it is one state machine: the event in hand, the plan in flight,
the queued writes of the event's files and the decision owed on a shutdown share its state.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypedDict, TypeVar

from assistd.channels import Channel
from assistd.errors import AssistdError, ChannelClosed
from assistd.logs import get_logger
from assistd.loop.decision_text import describe_actions
from assistd.loop.operator import LastEvent, Operator, Verdict
from assistd.perception.early_parse import Lookahead
from assistd.perception.premotion_check import moved_since
from assistd.planning.base import (
    POST_MARKED,
    FailedAttempt,
    Mode,
    Planner,
    PlannerPayload,
    PlanRequest,
    PlanResult,
)
from assistd.types import (
    Decision,
    DecisionStatus,
    Event,
    EventSnapshot,
    Frame,
    ObjectMap,
    Outcome,
    PickAction,
    PlaceAction,
    Plan,
    Trigger,
)

if TYPE_CHECKING:
    from typing_extensions import Unpack  # typing's from Python 3.11

log = get_logger("assistd.controller")
T = TypeVar("T")

_NOT_GO = {
    Verdict.VETOED: (DecisionStatus.VETOED, "vetoed on the operator page"),
    Verdict.PAUSED: (DecisionStatus.VETOED, "assistance is paused on the operator page"),
    Verdict.NOT_CONFIRMED: (DecisionStatus.WAITED, "not_confirmed: no OK on the operator page"),
}
"""How a plan the operator did not let go is recorded."""


class Parser(Protocol):
    def parse(self, frame: Frame, previous: ObjectMap | None = None) -> ObjectMap: ...


class Gate(Protocol):
    """The monitor, as the controller sees it: gate it while the robot acts, and ask whether
    a person is in the middle of an interaction."""

    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def busy(self) -> bool: ...


PayloadBuilder = Callable[[EventSnapshot, ObjectMap, Mode], PlannerPayload]


@dataclass(frozen=True)
class ActResult:
    """What the robot phase did: the verified outcome, and the record of every step."""

    outcome: Outcome
    steps: list[dict[str, Any]] = field(default_factory=list)
    verify_frame: Frame | None = None
    verify_map: ObjectMap | None = None
    dry_run: bool = False
    """Nothing moved (``arm.kind = "none"``): the plan was grounded and logged only."""
    after_frame: Frame | None = None
    after_map: ObjectMap | None = None
    """A failed robot phase's last look, once recovery is done (what a re-plan plans on)."""


class Actuator(Protocol):
    """Grounds, executes and verifies one plan (with retries and recovery); never raises for
    a failure of the arm or of verification — those are in the returned outcome."""

    async def act(self, plan: Plan, objects: ObjectMap, event: Event) -> ActResult: ...


class EventSink(Protocol):
    """Where each event's files go (the session's event directory, or nowhere). Methods are
    coroutines: a sink writes files, and it does so off the event loop."""

    async def event(self, event: Event, payload: PlannerPayload) -> None: ...
    async def plan(self, event_id: str, result: PlanResult) -> None: ...
    async def act(self, event_id: str, result: ActResult) -> None: ...
    async def decision(self, decision: Decision) -> None: ...


class NullSink:
    async def event(self, event: Event, payload: PlannerPayload) -> None:
        pass

    async def plan(self, event_id: str, result: PlanResult) -> None:
        pass

    async def act(self, event_id: str, result: ActResult) -> None:
        pass

    async def decision(self, decision: Decision) -> None:
        pass


@dataclass
class ControllerStats:
    decisions: int = 0
    by_status: dict[str, int] = field(default_factory=dict)
    planner_calls: int = 0
    stale_in_flight: int = 0
    stale_on_recheck: int = 0
    fallback_used: int = 0

    def add(self, decision: Decision) -> None:
        self.decisions += 1
        self.by_status[decision.status.value] = self.by_status.get(decision.status.value, 0) + 1
        self.planner_calls += decision.planner_calls


class _Details(TypedDict, total=False):
    """What a decision records besides its event, status and start (see ``_decision``)."""

    result: PlanResult | None
    reason: str | None
    outcome: Outcome | None
    replan_of: str | None


def referenced_ids(plan: Plan) -> set[int]:
    ids: set[int] = set()
    for action in plan.actions:
        if isinstance(action, PickAction):
            ids.add(action.target_id)
        elif isinstance(action, PlaceAction):
            ids.add(action.reference_id)
    return ids


REPLAN_FAILURES = frozenset({"Pick", "Place", "Lost", "Grasp", "Occupied"})
"""Verification's findings that a re-plan may mend (not the arm's, safety's or grounding's)."""


def needs_replan(act: ActResult) -> bool:
    """The plan moved and failed verification past the arm's own retries, and the robot phase
    left a fresh observation after its recovery to plan on."""
    return (
        not act.dry_run
        and not act.outcome.verified
        and act.outcome.failure in REPLAN_FAILURES
        and act.after_frame is not None
        and act.after_map is not None
    )


def _replan_of(event: Event) -> str | None:
    """The event that a re-plan's sub-event plans again (None for an event of its own)."""
    if event.snapshot.trigger is not Trigger.REPLAN:
        return None
    return event.event_id.rsplit("-r", 1)[0]


def is_unreachable(result: PlanResult) -> bool:
    """The model could not be reached at all: every call failed before any HTTP answer."""
    return bool(result.calls) and all(c.status is None for c in result.calls)


class Controller:
    def __init__(
        self,
        *,
        events: Channel[EventSnapshot],
        gate: Gate,
        parser: Parser,
        payloads: PayloadBuilder,
        planner: Planner,
        mode: Mode,
        actuator: Actuator,
        latest_frame: Callable[[], Frame | None],
        on_event: Callable[[EventSnapshot], None] = lambda s: None,
        sink: EventSink | None = None,
        fallback: Planner | None = None,
        on_decision: Callable[[Decision], None] = lambda d: None,
        on_phase: Callable[[str], None] = lambda p: None,
        busy_timeout_s: float = 30.0,
        replan_on_failure: int = 0,
        on_event_done: Callable[[str], None] = lambda e: None,
        operator: Operator | None = None,
    ) -> None:
        self.events = events
        self.gate = gate
        self.payloads = payloads
        self.planner = planner
        self.fallback = fallback
        self.mode = mode
        self.actuator = actuator
        self.latest_frame = latest_frame
        self.on_event = on_event
        self.sink = sink or NullSink()
        self.on_decision = on_decision
        self.on_phase = on_phase
        self.busy_timeout_s = busy_timeout_s
        self.replan_on_failure = replan_on_failure
        self.on_event_done = on_event_done
        """Called with an event's ID once all its decisions are recorded (its re-plans')."""
        self.operator = operator or Operator()
        """The operator page's veto, confirmation, pause and stop (inert without a page)."""
        self.lookahead = Lookahead(parser)
        self.stats = ControllerStats()
        self.planner_status = "unknown"
        self.previous_map: ObjectMap | None = None
        self._undecided: tuple[str, float, PlanResult | None] | None = None
        """The event in hand whose decision is not recorded yet: id, start, plan result."""
        self._acting = False
        self._writes: asyncio.Task[None] | None = None
        self._disk_may_run = asyncio.Event()
        """Clear while the decision in hand is on its way to the arm (see _write)."""
        self._disk_may_run.set()

    # --- the stage ----------------------------------------------------------------------

    async def run(self) -> None:
        pending: EventSnapshot | None = None
        while True:
            if pending is None:
                try:
                    pending = await self.events.get()
                except ChannelClosed:
                    return
                self.on_event(pending)
            snapshot, pending = pending, None
            try:
                pending = await self._decide(snapshot)
            except asyncio.CancelledError:
                await self._interrupted()
                raise
            self.on_event_done(snapshot.event_id)

    async def _interrupted(self) -> None:
        """The stage was cancelled (the daemon is stopping) before the event in hand had its
        decision: record one anyway, so that no event goes without."""
        pending, self._undecided = self._undecided, None
        if pending is None:
            return
        event_id, started, result = pending
        if self._acting:
            status = DecisionStatus.FAILED
            reason = "interrupted: the daemon stopped during the robot phase (the arm is stopped)"
        else:
            status = DecisionStatus.REJECTED
            reason = "interrupted: the daemon stopped before the decision was made"
        log.warning("decision interrupted", event_id=event_id, status=status.value)
        await self._record(event_id, status, started, result=result, reason=reason)

    async def _decide(self, snapshot: EventSnapshot) -> EventSnapshot | None:
        """Make and record the decision for ``snapshot``; return a newer snapshot that made it
        stale (to be decided next), or None."""
        started = time.monotonic()
        self._undecided, self._acting = (snapshot.event_id, started, None), False
        self._disk_may_run.clear()
        log_ = log.bind(event_id=snapshot.event_id)
        self.on_phase("planning")
        self.operator.begin(snapshot.event_id)
        try:
            event, payload = await self._prepare(snapshot)
        except (AssistdError, ValueError) as exc:
            log_.error("event not parsed", error=str(exc))
            await self._record(
                snapshot.event_id, DecisionStatus.REJECTED, started, reason=f"parse: {exc}"
            )
            return None
        self.operator.seen(LastEvent(event.event_id, snapshot.pre, payload.image(POST_MARKED)))
        self._write(self.sink.event(event, payload))
        result, newer = await self._plan_or_newer(event, payload)
        if newer is not None:
            await self._superseded(snapshot.event_id, started, newer)
            return newer
        assert result is not None
        newer, act = await self._carry_out(event, result, started)
        plan = result.plan
        for n in range(1, self.replan_on_failure + 1):
            if newer is not None or act is None or plan is None or not needs_replan(act):
                break
            newer, act, plan = await self._replan(event, plan, act, n)
        return newer

    async def _carry_out(
        self, event: Event, result: PlanResult, started: float
    ) -> tuple[EventSnapshot | None, ActResult | None]:
        """Record ``result`` and, when it acts, re-check, move and verify; the newer snapshot
        that made the plan stale (or None), and what the robot phase did (None: no motion)."""
        snapshot, replan_of = event.snapshot, _replan_of(event)
        log_ = log.bind(event_id=snapshot.event_id)
        self._undecided = (snapshot.event_id, started, result)
        self._write(self.sink.plan(snapshot.event_id, result))
        final = result.final_status
        if final is not None:
            await self._record(
                snapshot.event_id,
                final,
                started,
                result=result,
                reason=result.rejection_reason,
                replan_of=replan_of,
            )
            return None, None
        assert result.plan is not None
        if self.operator.confirm == "ui":
            self.on_phase("confirming")
        verdict, newer = await self._or_newer(
            self.operator.approve(
                snapshot.event_id, describe_actions(result.plan.goal, result.plan.actions)
            )
        )
        if newer is not None:
            await self._superseded(snapshot.event_id, started, newer, replan_of=replan_of)
            return newer, None
        if verdict is not Verdict.GO:
            status, reason = _NOT_GO[verdict or Verdict.VETOED]
            if verdict is Verdict.NOT_CONFIRMED:
                reason += f" within {self.operator.confirm_timeout_s:g} s"
            log_.info("plan not let go by the operator", verdict=str(verdict))
            await self._record(
                snapshot.event_id,
                status,
                started,
                result=result,
                reason=reason,
                replan_of=replan_of,
            )
            return None, None
        why = await self._recheck(event, result.plan)
        if why:
            self.stats.stale_on_recheck += 1
            log_.info("plan stale on re-check", reason=why)
            await self._record(
                snapshot.event_id,
                DecisionStatus.STALE,
                started,
                result=result,
                reason=why,
                replan_of=replan_of,
            )
            newer = self.events.get_nowait()
            if newer is not None:
                self.on_event(newer)
            return newer, None
        # No motion without its record: the event's files and an "executing" line are on disk
        # (fsynced) before the first arm command; if they cannot be, nothing moves.
        await self._written()
        await self.sink.decision(
            self._decision(
                snapshot.event_id,
                DecisionStatus.EXECUTING,
                started,
                result=result,
                replan_of=replan_of,
            )
        )
        act = await self._act(event, result.plan)
        self._write(self.sink.act(snapshot.event_id, act))
        if act.dry_run:
            status = DecisionStatus.DRY_RUN
        else:
            status = DecisionStatus.EXECUTED if act.outcome.verified else DecisionStatus.FAILED
        await self._record(
            snapshot.event_id,
            status,
            started,
            result=result,
            outcome=act.outcome,
            replan_of=replan_of,
        )
        if act.verify_map is not None:
            self.previous_map = act.verify_map
        return None, None if act.dry_run else act

    async def _superseded(
        self, event_id: str, started: float, newer: EventSnapshot, replan_of: str | None = None
    ) -> None:
        """Record ``event_id`` as stale: ``newer`` arrived while the planner was working."""
        self.stats.stale_in_flight += 1
        log.info("plan stale: a new event arrived while planning", event_id=event_id,
                 newer=newer.event_id)  # fmt: skip
        await self._record(
            event_id,
            DecisionStatus.STALE,
            started,
            reason=f"superseded by {newer.event_id} while the planner was working",
            replan_of=replan_of,
        )
        self.on_event(newer)

    async def _replan(
        self, event: Event, plan: Plan, act: ActResult, n: int
    ) -> tuple[EventSnapshot | None, ActResult | None, Plan | None]:
        """Ask the planner again after ``plan`` failed verification: a sub-event
        (``<event>-r<n>``, its own folder and decision line) whose I⁺ and object map are the
        verification's, and whose request says what was tried and what was seen."""
        assert act.after_frame is not None and act.after_map is not None
        started = time.monotonic()
        original = _replan_of(event) or event.event_id
        snapshot = dataclasses.replace(
            event.snapshot,
            event_id=f"{original}-r{n}",
            trigger=Trigger.REPLAN,
            post=act.after_frame,
        )
        log.info("re-planning after a failed execution", event_id=snapshot.event_id,
                 failure=act.outcome.failure)  # fmt: skip
        self.on_phase("planning")
        self.operator.begin(snapshot.event_id)
        sub = Event(snapshot, act.after_map)
        failed = FailedAttempt(f"{original}-r{n - 1}" if n > 1 else original, plan, act.outcome)
        payload = await asyncio.to_thread(self.payloads, snapshot, act.after_map, self.mode)
        payload = dataclasses.replace(payload, failed=failed)
        self._write(self.sink.event(sub, payload))
        result, newer = await self._plan_or_newer(sub, payload)
        if newer is not None:
            await self._superseded(snapshot.event_id, started, newer, replan_of=original)
            return newer, None, None
        assert result is not None
        newer, again = await self._carry_out(sub, result, started)
        return newer, again, result.plan

    # --- the event directory -------------------------------------------------------------

    def _write(self, write: Coroutine[Any, Any, None]) -> None:
        """Queue a write of the event's files behind the ones before it. Neither the planner
        nor the arm waits for the disk, nor shares the CPU with it: a PNG of depth and
        compressed masks cost tens of milliseconds of CPU, several times that when they run
        beside planning, so the writes start once the robot phase begins (or the decision is
        made without one). The decision is recorded only once all of them are done."""
        previous = self._writes

        async def in_order() -> None:
            try:
                if previous is not None:
                    await previous
                await self._disk_may_run.wait()
            except BaseException:
                write.close()  # an earlier write failed (or we are stopping): this one never runs
                raise
            await write

        self._writes = asyncio.create_task(in_order(), name="event files")

    async def _written(self) -> None:
        self._disk_may_run.set()
        writes, self._writes = self._writes, None
        if writes is not None:
            await asyncio.shield(writes)

    # --- the steps ----------------------------------------------------------------------

    def prefetch(self, frame: Frame) -> None:
        """Start parsing the monitor's I⁺ candidate (see :mod:`assistd.perception.early_parse`);
        not while a decision is in hand, whose outcome may change the previous map."""
        if self._undecided is None:
            self.lookahead.prefetch(frame, self.previous_map)

    async def _prepare(self, snapshot: EventSnapshot) -> tuple[Event, PlannerPayload]:
        objects = await self.lookahead.parse(snapshot.post, self.previous_map)
        self.previous_map = objects
        event = Event(snapshot, objects)
        payload = await asyncio.to_thread(self.payloads, snapshot, objects, self.mode)
        return event, payload

    async def _plan_or_newer(
        self, event: Event, payload: PlannerPayload
    ) -> tuple[PlanResult | None, EventSnapshot | None]:
        request = PlanRequest(event, self.mode, payload)
        if self.mode == "always_on":
            # The baseline's schedule is the trigger: its next query waits for this answer
            # instead of superseding it (the trigger is held while the planner works).
            self.gate.pause()
            try:
                return await self._plan(request), None
            finally:
                self.gate.resume()
        return await self._or_newer(self._plan(request))

    async def _or_newer(
        self, work: Coroutine[Any, Any, T]
    ) -> tuple[T | None, EventSnapshot | None]:
        """``work``'s result, unless a newer event arrives first: then ``work`` is cancelled
        and the newer snapshot returned (the plan in hand is stale)."""
        working = asyncio.create_task(work)
        newer = asyncio.create_task(self.events.get(), name="next event")
        try:
            await asyncio.wait({working, newer}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            working.cancel()
            newer.cancel()
            raise
        if newer.done() and newer.exception() is None:
            working.cancel()
            await asyncio.gather(working, return_exceptions=True)
            return None, newer.result()
        # Channel.get() takes nothing before it returns, so cancelling it loses no event; a
        # closed channel (the source ended) leaves the work to finish.
        newer.cancel()
        await asyncio.gather(newer, return_exceptions=True)
        return await working, None

    async def _plan(self, request: PlanRequest) -> PlanResult:
        result = await self.planner.plan(request)
        if is_unreachable(result):
            self.planner_status = "unreachable"
            if self.fallback is not None:
                self.stats.fallback_used += 1
                log.warning(
                    "planner unreachable: using the fallback",
                    event_id=request.event_id,
                    fallback=self.fallback.name,
                    reason=result.rejection_reason,
                )
                return await self.fallback.plan(request)
        elif result.calls:
            answered = [c.status for c in result.calls if c.status is not None]
            if any(200 <= status < 300 for status in answered):
                self.planner_status = "ok"
            else:  # the server is up but failing (a 500, a 503 while a model loads, a 401)
                self.planner_status = f"failing: HTTP {answered[-1]}"
        return result

    async def _recheck(self, event: Event, plan: Plan) -> str:
        """Why the plan no longer fits the workspace, or "" when it may run now."""
        deadline = time.monotonic() + self.busy_timeout_s
        while self.gate.busy():
            # A person is mid-interaction: their event will supersede this plan.
            if len(self.events) or time.monotonic() > deadline:
                return "a person is interacting with the workspace"
            await asyncio.sleep(0.05)
        if len(self.events):
            return "a new event arrived before the arm moved"
        frame = self.latest_frame()
        if frame is None or frame.frame_number == event.snapshot.post.frame_number:
            return ""  # no newer frame than I⁺
        # A depth comparison over the named objects' footprints, not a second parse.
        return moved_since(event.snapshot.post, frame, event.object_map, referenced_ids(plan))

    async def _act(self, event: Event, plan: Plan) -> ActResult:
        self.on_phase("executing")
        self.gate.pause()
        self._acting = True  # until the next event: tells _interrupted the arm had its turn
        self._disk_may_run.set()
        motion = asyncio.create_task(self.actuator.act(plan, event.object_map, event))
        self.operator.moving(motion)
        try:
            await asyncio.wait({motion})
        except asyncio.CancelledError:  # the daemon is stopping: so is the robot phase
            motion.cancel()
            await asyncio.gather(motion, return_exceptions=True)
            raise
        finally:
            self.operator.moving(None)
            self.gate.resume()
            self.on_phase("monitoring")
        if motion.cancelled():  # Stop on the operator page: the arm was stopped first
            log.warning("robot phase stopped on the operator page", event_id=event.event_id)
            detail = "stopped on the operator page (assistance paused)"
            return ActResult(Outcome(verified=False, attempts=1, failure="Stopped", detail=detail))
        return motion.result()

    async def _record(
        self, event_id: str, status: DecisionStatus, started: float, **details: Unpack[_Details]
    ) -> Decision:
        await self._written()
        if self._undecided is not None and self._undecided[0] == event_id:
            self._undecided = None
        self.operator.done(event_id)
        decision = self._decision(event_id, status, started, **details)
        self.stats.add(decision)
        await self.sink.decision(decision)
        self.on_decision(decision)
        self.on_phase("monitoring")
        return decision

    def _decision(
        self, event_id: str, status: DecisionStatus, started: float, **details: Unpack[_Details]
    ) -> Decision:
        result = details.get("result")
        plan = result.plan if result is not None else None
        return Decision(
            event_id=event_id,
            mode=self.mode,
            planner=result.planner if result is not None else self.planner.name,
            planner_calls=result.planner_calls if result is not None else 0,
            status=status,
            rejection_reason=details.get("reason")
            if status
            not in (DecisionStatus.EXECUTED, DecisionStatus.DRY_RUN, DecisionStatus.EXECUTING)
            else None,
            goal=plan.goal if plan is not None else None,
            actions=list(plan.actions) if plan is not None else [],
            verification=details.get("outcome"),
            latency_s=round(time.monotonic() - started, 6),
            prompt_version=result.prompt_version if result is not None else None,
            replan_of=details.get("replan_of"),
        )
