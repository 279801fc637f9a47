"""The undo policy around a model planner: what the person undid is not proposed again.

A model is told the assist history (:mod:`assistd.planning.history`) and asked not to repeat
an assist the person undid, but a model may ignore what it is told. So the model planner
(:class:`~assistd.planning.vlm_planner.VlmPlanner`, which the replay planner plays recorded
answers through) passes every validated plan through :func:`enforce_undo_policy`, as the
rules planner applies the same check itself: a plan that picks a symbol the person took back,
while the work area reads what it read then, becomes a wait coded ``undone`` with the reason.
The refused plan is kept in the response record (``response.json``'s ``undo_policy``) and
logged with the event, so the session shows both what the model said and why the robot
waited.
"""

from __future__ import annotations

import dataclasses

from assistd.logs import get_logger
from assistd.planning.base import PlanRequest, PlanResult
from assistd.planning.history import repeated_undo, undone_wait
from assistd.types import WaitAction

log = get_logger("assistd.planning.undo_policy")


def enforce_undo_policy(result: PlanResult, request: PlanRequest) -> PlanResult:
    """``result``, or the ``undone`` wait when its plan repeats an undone assist."""
    if result.plan is None or result.is_wait:
        return result
    repeated = repeated_undo(result.plan, request.event.object_map, request.payload.history)
    if repeated is None:
        return result
    entry, symbol = repeated
    wait = undone_wait(entry, symbol, result.plan)
    log.warning(
        "plan repeats an undone assist: waiting instead",
        event_id=request.event_id,
        planner=result.planner,
        symbol=symbol,
        expression=entry.expression,
        undone_at=entry.event_id,
    )
    refused = {
        "refused_plan": result.plan.model_dump(mode="json"),
        "reason": next((a.reason for a in wait.actions if isinstance(a, WaitAction)), ""),
        "undone_at": entry.event_id,
    }
    return dataclasses.replace(
        result, plan=wait, response_record={**result.response_record, "undo_policy": refused}
    )
