"""One readable line per plan and per decision, for the daemon's state file, the operator page
and ``assistd run``'s output."""

from __future__ import annotations

from collections.abc import Sequence

from assistd.types import Action, Decision, DecisionStatus, PickAction, PlaceAction


def describe_actions(goal: str | None, actions: Sequence[Action]) -> str:
    """A plan in words: ``goal: pick 4, place right of 5``."""
    parts: list[str] = []
    for action in actions:
        if isinstance(action, PickAction):
            parts.append(f"pick {action.target_id}")
        elif isinstance(action, PlaceAction):
            parts.append(f"place {action.relative_pos} of {action.reference_id}")
        else:
            parts.append(f"wait ({action.reason})")
    text = ", ".join(parts) or "-"
    return f"{goal}: {text}" if goal else text


def describe_decision(decision: Decision) -> str:
    """One readable line: what was decided, and what verification found."""
    text = describe_actions(decision.goal, decision.actions)
    if decision.rejection_reason and decision.status.value != "waited":
        text += f" [{decision.rejection_reason}]"
    outcome = decision.verification
    if outcome is not None and decision.status is DecisionStatus.DRY_RUN:
        text += (
            f" -> nothing moved ({outcome.detail})"
            if outcome.failure is None
            else (f" -> {outcome.failure}: {outcome.detail}")
        )
    elif outcome is not None:
        text += (
            f" -> verified after {outcome.attempts} attempt(s)"
            if outcome.verified
            else f" -> NOT verified: {outcome.failure} {outcome.detail}".rstrip()
        )
    return text
