"""One robot phase: ground → execute → observe → verify, with bounded retries and recovery.

The controller hands :meth:`ControllerStep.run` a validated plan and the post-event object map
it was planned on. What it plugs in:

``observe``
    ``async () -> ObjectMap``: a fresh, stable observation parsed into an object map (the
    pipeline's parser on the next stable frame; in tests and benchmarks the simulator's
    ground truth, :func:`assistd.sim.true_object_map.observe_world`).
``recover``
    ``async () -> str``: what to do after a persistent failure, returning a description
    (default: :meth:`~assistd.execution.primitives.Primitives.recover` — open the gripper and
    retreat to the observation pose, under the same watch for people).

The whole plan is grounded first (a plan that cannot be grounded moves nothing; grounding
runs in a worker thread, it is inverse kinematics over every waypoint), then
executed one pick-and-place pair at a time: each pair is grounded on the latest observation —
IDs translated through the verification's matches, so a digit goes next to where the previous
one really landed — executed, observed and verified against the *original* plan and map.
A failed verification that is recoverable (``Place``, ``Grasp``: see
:mod:`assistd.execution.verify`) repeats the pairs it names, up to ``max_retries`` retries in
all for the plan; anything else, or running out of retries, ends in recovery. The outcome's
``attempts`` is 1 + the retries used; the result records every execution for the session.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from assistd.errors import AssistdError
from assistd.execution.executor import ExecutionReport, Executor
from assistd.execution.grounded_plan import GroundedPlan, GroundingError
from assistd.execution.grounding import Grounder
from assistd.execution.verify import Verdict, Verifier
from assistd.logs import get_logger
from assistd.types import Action, ObjectMap, Outcome, PickAction, PlaceAction, Plan

log = get_logger("assistd.loop.controller")

Observe = Callable[[], Awaitable[ObjectMap]]
Recover = Callable[[], Awaitable[str]]


@dataclass
class Attempt:
    number: int
    plan: Plan
    grounded: GroundedPlan
    report: ExecutionReport
    verdict: Verdict | None = None
    observation_error: str | None = None
    pair: int = 0
    """Which pick-and-place pair of the original plan this execution was."""
    second_look: bool = False
    """The first look after a clean execution failed verification; the verdict is a second
    look's."""

    def to_json(self) -> dict[str, Any]:
        verdict = self.verdict
        return {
            "attempt": self.number,
            "pair": self.pair,
            "actions": [a.model_dump() for a in self.plan.actions],
            "targets": [str(t) for t in self.grounded.targets],
            "execution": self.report.to_json(),
            "verified": None if verdict is None else verdict.verified,
            "failure": None if verdict is None else verdict.failure,
            "detail": self.observation_error if verdict is None else verdict.detail,
            "second_look": self.second_look,
        }


@dataclass
class StepResult:
    """The outcome of one robot phase and everything that led to it."""

    outcome: Outcome
    attempts: list[Attempt] = field(default_factory=list)
    rejection: str | None = None
    """Set when the plan could not be grounded at all (nothing moved)."""
    recovery: str | None = None
    seconds: float = 0.0
    final_map: ObjectMap | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome.model_dump(),
            "rejection": self.rejection,
            "recovery": self.recovery,
            "seconds": round(self.seconds, 3),
            "attempts": [a.to_json() for a in self.attempts],
        }


class ControllerStep:
    """See the module docstring."""

    def __init__(
        self,
        grounder: Grounder,
        executor: Executor,
        verifier: Verifier,
        observe: Observe,
        *,
        max_retries: int = 2,
        recover: Recover | None = None,
    ) -> None:
        self.grounder = grounder
        self.executor = executor
        self.verifier = verifier
        self.observe = observe
        self.max_retries = max_retries
        self.recover = recover or self._default_recover

    async def run(self, plan: Plan, object_map: ObjectMap) -> StepResult:
        start = time.monotonic()
        try:
            original = await asyncio.to_thread(self.grounder.ground, plan, object_map)
        except GroundingError as exc:
            outcome = Outcome(verified=False, attempts=0, failure="Grounding", detail=exc.reason)
            return StepResult(outcome, rejection=exc.reason, seconds=time.monotonic() - start)
        if not original.acts:
            outcome = Outcome(verified=True, attempts=0, detail="nothing to do: the plan waits")
            return StepResult(outcome, seconds=time.monotonic() - start, final_map=object_map)
        result = await self._pairs(original, object_map)
        result.seconds = time.monotonic() - start
        log.info(
            "robot phase done",
            verified=result.outcome.verified,
            attempts=result.outcome.attempts,
            failure=result.outcome.failure,
            detail=result.outcome.detail,
            seconds=round(result.seconds, 2),
        )
        return result

    async def _pairs(self, original: GroundedPlan, object_map: ObjectMap) -> StepResult:
        """One pick-and-place pair at a time, each grounded on the latest observation (so a
        digit goes next to where the previous one really landed) and verified before the
        next; a recoverable failure repeats the pairs :meth:`Verdict.redo` names."""
        attempts: list[Attempt] = []
        matches = {i: i for i in object_map.objects}
        latest = object_map
        done: list[int] = []
        pending = list(range(len(original.pairs())))
        retries = 0
        while pending:
            index = pending[0]
            plan = pairs_plan(original, [index], matches)
            try:
                grounded = await asyncio.to_thread(self.grounder.ground, plan, latest)
            except GroundingError as exc:
                return await self._failed(
                    attempts, latest, "Grounding", f"pair {index + 1} refused: {exc.reason}"
                )
            report = await self.executor.execute(grounded)
            attempt = Attempt(len(attempts) + 1, plan, grounded, report, pair=index)
            attempts.append(attempt)
            try:
                latest = await self.observe()
            except AssistdError as exc:
                attempt.observation_error = f"observation failed: {exc}"
                return await self._failed(attempts, None, "Observation", attempt.observation_error)
            unfinished = [] if report.ok else [index]
            verdict = self.verifier.verify(
                original, latest, report, pairs=[*done, index], unfinished=unfinished
            )
            if report.ok and not verdict.verified:
                # Blocks do not vanish or jump while the arm rests, but one noisy frame can
                # parse two touching ones as one: a second look decides.
                try:
                    latest = await self.observe()
                except AssistdError as exc:
                    log.warning("no second look after a failed verification", error=str(exc))
                else:
                    attempt.second_look = True
                    verdict = self.verifier.verify(
                        original, latest, report, pairs=[*done, index], unfinished=unfinished
                    )
            attempt.verdict = verdict
            matches = verdict.matches
            if verdict.verified:
                done.append(pending.pop(0))
                continue
            log.warning(
                "verification failed",
                attempt=attempt.number,
                pair=index,
                failure=verdict.failure,
                detail=verdict.detail,
                recoverable=verdict.recoverable,
            )
            if not verdict.recoverable or retries >= self.max_retries:
                extra = f"still failing after {retries} retries" if verdict.recoverable else ""
                outcome = verdict.outcome(retries + 1, extra)
                return await self._recovered(outcome, attempts, latest)
            retries += 1
            redo = [i for i in verdict.redo(original) if i in done or i == index]
            done = [i for i in done if i not in redo]
            pending = redo + [i for i in pending if i not in redo]
        last = attempts[-1].verdict
        assert last is not None
        return StepResult(last.outcome(retries + 1), attempts, final_map=latest)

    async def _failed(
        self, attempts: list[Attempt], latest: ObjectMap | None, label: str, detail: str
    ) -> StepResult:
        retries = max(0, len(attempts) - 1)
        outcome = Outcome(verified=False, attempts=retries + 1, failure=label, detail=detail)
        if not attempts:  # nothing moved yet
            return StepResult(outcome, attempts, rejection=detail, final_map=latest)
        return await self._recovered(outcome, attempts, latest)

    async def _recovered(
        self, outcome: Outcome, attempts: list[Attempt], post: ObjectMap | None
    ) -> StepResult:
        recovery = await self.recover()
        detail = f"{outcome.detail}; recovery: {recovery}"
        return StepResult(
            outcome.model_copy(update={"detail": detail}),
            attempts,
            recovery=recovery,
            final_map=post,
        )

    async def _default_recover(self) -> str:
        try:
            await self.executor.primitives.recover(is_clear=self.executor.is_clear)
        except AssistdError as exc:
            log.error("recovery failed", error=str(exc))
            return f"failed: {exc}"
        return "gripper opened, arm at the observation pose"


def pairs_plan(original: GroundedPlan, indices: list[int], matches: dict[int, int]) -> Plan:
    """The pairs ``indices`` of ``original`` as a plan on another map (``matches``: original
    ID → ID in that map)."""
    actions: list[Action] = []
    pairs = original.pairs()
    for i in indices:
        pick, place = pairs[i]
        actions.append(PickAction(type="pick", target_id=matches[pick.object_id]))
        actions.append(
            PlaceAction(
                type="place",
                reference_id=matches[place.reference_id],
                relative_pos=place.relation,
                offset_scale=place.offset_scale,
            )
        )
    return Plan(reasoning=original.plan.reasoning, goal=original.plan.goal, actions=actions)


def retry_plan(original: GroundedPlan, verdict: Verdict) -> Plan:
    """The pairs ``verdict`` says must be repeated, with IDs of the refreshed map."""
    return pairs_plan(original, verdict.redo(original), verdict.matches)
