"""What the robot did before, as planning sees it: the assist history and the undo policy.

The session's assist memory (:mod:`assistd.session.assist_memory`) keeps the robot's decisions
and notices when the person undoes an assist (takes a block the robot placed away again). For
each event it hands planning an :class:`AssistHistory`: the last few entries (what the robot
placed for which expression, verified or not; what the person took back), the expression the
work area reads now, and the undone assists that ``memory.after_undo = "do_not_repeat"``
forbids repeating for it. The history travels in the
:class:`~assistd.planning.base.PlannerPayload`, so the event folder records it and a re-plan of
that folder (``assistd plan``) asks the same question.

:func:`repeated_undo` is the policy's one check, shared by the rules planner and the wrapper
around model planners (:mod:`assistd.planning.undo_policy`): a plan that picks a block showing
a symbol the person took back, while the work area still reads what it read then, is replaced
by :func:`undone_wait`, a wait coded ``undone``. The data types live here, below the session
layer, so that planning never imports the memory itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from assistd.planning.arith import normalise
from assistd.types import ObjectMap, PickAction, Plan, WaitAction

EntryKind = Literal["assist", "undone"]

HISTORY_INTRO = "The robot's recent assists in this session, oldest first:"


def _quoted(symbols: tuple[str, ...]) -> str:
    return ", ".join(repr(s) for s in symbols)


@dataclass(frozen=True, slots=True)
class AssistEntry:
    """One line of the history: an assist the robot made, or one the person undid."""

    kind: EntryKind
    event_id: str
    """The event of the decision (assist) or of the change that reversed it (undone)."""
    expression: str
    """assist: the work area as read before the robot acted (``"2+3="``); undone: as the
    person left it (the expression the policy then holds for)."""
    symbols: tuple[str, ...]
    """The symbols placed (assist) or taken back (undone), in reading order."""
    verified: bool = False
    """assist: verification saw the blocks where they were put."""
    status: str = ""
    """assist: the decision's status (``executed``, ``failed``, ``dry_run``)."""
    assist_event_id: str | None = None
    """undone: the event whose assist the person reversed."""
    placed_at: str | None = None
    """assist: where, in words (``"right of '='"``)."""

    def describe(self) -> str:
        """The entry as one line for a prompt."""
        if self.kind == "undone":
            return (
                f"{self.event_id}: the person took the robot's {_quoted(self.symbols)} away "
                f"again (undoing {self.assist_event_id}); the work area reads "
                f"{self.expression!r}."
            )
        where = f" {self.placed_at}" if self.placed_at else ""
        verb, outcome = ("placed", "verified") if self.verified else ("tried to place", self.status)
        return (
            f"{self.event_id}: the robot {verb} {_quoted(self.symbols)}{where} to complete "
            f"{self.expression!r} ({outcome})."
        )

    def as_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "event_id": self.event_id,
            "expression": self.expression,
            "symbols": list(self.symbols),
            "verified": self.verified,
            "status": self.status,
            "assist_event_id": self.assist_event_id,
            "placed_at": self.placed_at,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> AssistEntry:
        """ValueError (or KeyError/TypeError, as ValueError) when ``data`` is not an entry."""
        try:
            kind = data["kind"]
            if kind not in ("assist", "undone"):
                raise ValueError(f"kind {kind!r} is not 'assist' or 'undone'")
            symbols = data["symbols"]
            if not isinstance(symbols, list) or not all(isinstance(s, str) for s in symbols):
                raise ValueError("symbols: expected a list of strings")
            assist = data.get("assist_event_id")
            placed_at = data.get("placed_at")
            return cls(
                kind=kind,
                event_id=str(data["event_id"]),
                expression=str(data["expression"]),
                symbols=tuple(symbols),
                verified=bool(data.get("verified", False)),
                status=str(data.get("status", "")),
                assist_event_id=None if assist is None else str(assist),
                placed_at=None if placed_at is None else str(placed_at),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not an assist history entry: {type(exc).__name__}: {exc}") from exc


@dataclass(frozen=True, slots=True)
class AssistHistory:
    """What a planner is told of the session so far, for one event."""

    entries: tuple[AssistEntry, ...] = ()
    """The most recent entries, oldest first (already bounded by ``memory.history_items``)."""
    expression: str | None = None
    """The work area as the memory read it for this event (None: not read)."""
    blocked: tuple[AssistEntry, ...] = ()
    """Undone entries in force for this event (``after_undo = "do_not_repeat"``): their
    symbols are not placed while the work area reads their expression."""
    tell_model: bool = True
    """``memory.history_in_request``: the model's request carries :meth:`text`."""
    max_chars: int = 800
    """``memory.history_max_chars``: the longest :meth:`text`."""

    @property
    def empty(self) -> bool:
        return not self.entries and not self.blocked

    def text(self) -> str:
        """The history for a prompt, at most ``max_chars`` characters ("" when empty): the
        rule of a blocked assist first, then as many recent lines as fit (newest kept)."""
        if self.empty:
            return ""
        rules = [
            f"Do not place {_quoted(b.symbols)} again while the work area reads "
            f"{b.expression!r}: the person undid that assist ({b.event_id}). Wait with code "
            '"undone" instead; once the expression changes, this no longer holds.'
            for b in self.blocked
        ]
        tail = "\n".join(rules)
        budget = self.max_chars - len(HISTORY_INTRO) - len(tail) - 2
        lines: list[str] = []
        for entry in reversed(self.entries):
            line = f"- {entry.describe()}"
            if len(line) + 1 > budget:
                break
            lines.insert(0, line)
            budget -= len(line) + 1
        text = "\n".join([HISTORY_INTRO, *lines, *([tail] if tail else [])])
        return text if len(text) <= self.max_chars else text[: self.max_chars - 1] + "…"

    def as_json(self) -> dict[str, Any]:
        return {
            "entries": [e.as_json() for e in self.entries],
            "expression": self.expression,
            "blocked": [e.as_json() for e in self.blocked],
            "tell_model": self.tell_model,
            "max_chars": self.max_chars,
        }

    @classmethod
    def from_json(cls, data: Any) -> AssistHistory:
        """The history as :meth:`as_json` wrote it; ValueError naming what is wrong."""
        if not isinstance(data, dict):
            raise ValueError("expected a JSON object")
        entries, blocked = data.get("entries", []), data.get("blocked", [])
        if not isinstance(entries, list) or not isinstance(blocked, list):
            raise ValueError("entries and blocked must be lists")
        expression = data.get("expression")
        max_chars = data.get("max_chars", 800)
        if not isinstance(max_chars, int) or isinstance(max_chars, bool) or max_chars < 1:
            raise ValueError(f"max_chars: expected a positive integer, got {max_chars!r}")
        return cls(
            entries=tuple(AssistEntry.from_json(e) for e in entries),
            expression=None if expression is None else str(expression),
            blocked=tuple(AssistEntry.from_json(e) for e in blocked),
            tell_model=bool(data.get("tell_model", True)),
            max_chars=max_chars,
        )


def repeated_undo(
    plan: Plan, object_map: ObjectMap, history: AssistHistory | None
) -> tuple[AssistEntry, str] | None:
    """The undone assist ``plan`` would repeat, and the symbol it picks, or None.

    A plan repeats one when it picks a block whose (read) symbol the person took back while
    the work area read what it reads now; blocks the reader could not read are not counted.
    """
    if history is None or not history.blocked:
        return None
    for action in plan.actions:
        if not isinstance(action, PickAction) or action.target_id not in object_map:
            continue
        raw = object_map[action.target_id].symbol
        symbol = normalise(raw) if raw is not None else None
        if symbol is None:
            continue
        for entry in history.blocked:
            if entry.expression == history.expression and symbol in entry.symbols:
                return entry, symbol
    return None


def undone_wait(entry: AssistEntry, symbol: str, repeated: Plan) -> Plan:
    """The wait that replaces a plan repeating ``entry`` (``repeated``: the plan refused)."""
    reason = (
        f"the person undid placing {symbol!r} for {entry.expression!r} "
        f"({entry.event_id}, reversing {entry.assist_event_id}): not repeating it until the "
        "expression changes"
    )
    return Plan(
        reasoning=f"{repeated.reasoning[:3000]} [memory: {reason}]",
        goal=repeated.goal,
        actions=[WaitAction(type="wait", code="undone", reason=reason[:500])],
    )
