"""Decisions as the rules planner records them, for tests that write or render sessions.

Most session, report and log tests need a plausible ``decisions.jsonl`` line, not a planner: the
rules planner in the proposed mode after one call, with the status and fields the test is about.
"""

from __future__ import annotations

from typing import Any

from assistd.types import Decision, DecisionStatus, WaitAction, WaitCode


def rules_decision(event_id: str, status: DecisionStatus, **fields: Any) -> Decision:
    """A decision of the rules planner (proposed mode, one call) with ``status``; ``fields``
    are the rest of the :class:`Decision` (actions, goal, verification, ...)."""
    return Decision(
        event_id=event_id,
        mode="proposed",
        planner="rules",
        planner_calls=1,
        status=status,
        **fields,
    )


def waited_decision(
    event_id: str,
    code: WaitCode = "no_valid_completion",
    reason: str = "no valid completion",
    **fields: Any,
) -> Decision:
    """A :func:`rules_decision` that waited, with one wait action of ``code`` and ``reason``
    (by default: nothing completes the row)."""
    wait = WaitAction(type="wait", code=code, reason=reason)
    return rules_decision(event_id, DecisionStatus.WAITED, actions=[wait], **fields)
