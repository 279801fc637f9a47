"""Local validation of a planner's answer, before anything moves.

An answer passes only if every check holds, in this order; the first that fails is the
rejection reason, worded so a person reading the session knows exactly what was wrong:

1. it is one JSON object (no prose, no NaN/Infinity literals, no duplicate keys, nested at
   most ``MAX_DEPTH`` deep, no integer longer than ``MAX_INT_DIGITS``);
2. every action is an allowed primitive and there are at most ``max_actions`` of them;
3. it matches the strict contract (:class:`~assistd.types.Plan`: no unknown fields, IDs are
   integers in 0..``MAX_OBJECT_ID`` and never strings, numbers finite and within their
   bounds);
4. a ``wait`` stands alone (a plan either acts or waits);
5. every referenced ID exists in the post-event object map T⁺;
6. the sequence is executable by one gripper: a place follows a pick, one object is held at a
   time, the reference of a place is not the held object, nothing is still held at the end;
7. the optional ``ground_check`` (workspace envelope, clearance — the execution side's
   grounding) accepts the plan.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from assistd.planning.contract import MAX_OBJECT_ID
from assistd.types import (
    MAX_PLAN_ACTIONS,
    ObjectMap,
    PickAction,
    PlaceAction,
    Plan,
    WaitAction,
    with_wait_codes,
)

GroundCheck = Callable[[Plan, ObjectMap], str | None]
"""Geometric feasibility from the execution side: None when every target is reachable and
clear, else the reason (e.g. "place right of 4 leaves the workspace envelope")."""

PRIMITIVES = frozenset({"pick", "place", "wait"})


@dataclass(frozen=True, slots=True)
class Limits:
    max_actions: int = MAX_PLAN_ACTIONS
    min_offset_scale: float = 0.5
    max_offset_scale: float = 3.0
    allowed: frozenset[str] = PRIMITIVES


@dataclass(frozen=True, slots=True)
class Validation:
    """Either a plan that passed every check, or the reason it did not."""

    plan: Plan | None
    reason: str | None

    @property
    def ok(self) -> bool:
        return self.plan is not None


class AnswerError(ValueError):
    """The answer text is not one JSON object; the message is the rejection reason."""


def _no_constants(name: str) -> Any:
    raise AnswerError(f"the answer contains the non-finite number {name}, which JSON forbids")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise AnswerError(f"the answer repeats the key {key!r}")
        out[key] = value
    return out


def _strip_fence(text: str) -> str:
    """The inside of one ```-fenced block that is the whole answer (prompt-only providers
    often fence JSON); anything else is returned unchanged and must be JSON as it stands."""
    stripped = text.strip()
    if stripped.startswith("```") and stripped.endswith("```") and len(stripped) >= 6:
        inner = stripped[3:-3]
        first_line, _, rest = inner.partition("\n")
        if first_line.strip() in ("", "json", "JSON"):
            return rest.strip()
    return stripped


MAX_INT_DIGITS = 20
"""Longer integers are refused while parsing: no contract number comes near, and Python's
``int`` refuses strings past 4300 digits with a ValueError of its own."""

MAX_DEPTH = 16
"""Deepest nesting of arrays and objects accepted (a plan needs 3); deeper values would
reach Python's recursion limit in validation and in the error text."""


def _bounded_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise AnswerError(
            f"the answer contains a {digits}-digit integer ({text[:12]}…), outside every "
            f"range the contract allows (IDs are 0..{MAX_OBJECT_ID})"
        )
    return int(text)


def _too_deep(data: Any, limit: int = MAX_DEPTH) -> bool:
    """Whether ``data`` nests arrays/objects deeper than ``limit`` (iteratively: no recursion)."""
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            children: Any = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


def decode_answer(text: str | bytes) -> dict[str, Any]:
    """Parse the model's text into one JSON object, strictly; every way it can fail (not
    JSON, nested too deeply, a number too long) is an :class:`AnswerError` with a reason."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise AnswerError(f"the answer is not UTF-8 text: {exc}") from exc
    body = _strip_fence(text)
    if not body:
        raise AnswerError("the answer is empty")
    try:
        data = json.loads(
            body,
            parse_constant=_no_constants,
            parse_int=_bounded_int,
            object_pairs_hook=_no_duplicates,
        )
    except json.JSONDecodeError as exc:
        preview = body[:60].replace("\n", " ")
        raise AnswerError(
            f"the answer is not JSON ({exc.msg} at char {exc.pos}): {preview!r}"
        ) from exc
    except RecursionError:
        raise AnswerError(
            "the answer nests arrays or objects too deeply to parse (a plan needs 3 levels)"
        ) from None
    except AnswerError:
        raise
    except ValueError as exc:  # any other refusal of the decoder: still one line
        raise AnswerError(f"the answer cannot be parsed: {exc}") from None
    if _too_deep(data):
        raise AnswerError(
            f"the answer nests arrays or objects more than {MAX_DEPTH} levels deep (a plan needs 3)"
        )
    if not isinstance(data, dict):
        raise AnswerError(f"the answer is a JSON {type(data).__name__}, not an object")
    return data


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _location(loc: tuple[int | str, ...]) -> str:
    out = ""
    for i, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        elif i == 2 and loc[0] == "actions" and part in PRIMITIVES:
            continue  # the discriminated union's tag, not a key of the answer
        else:
            out += f".{part}" if out else part
    return out or "(plan)"


def _schema_reason(exc: ValidationError) -> str:
    errors = exc.errors(include_url=False)
    first = errors[0]
    reason = f"{_location(tuple(first['loc']))}: {first['msg']}"
    if first["type"] not in ("missing", "union_tag_invalid"):
        reason += f" (got {_short(first.get('input'))})"
    if len(errors) > 1:
        reason += f" (and {len(errors) - 1} more)"
    return reason


def _precheck(data: Mapping[str, Any], limits: Limits) -> str | None:
    """Primitive names and the action count, worded better than a schema error would be."""
    actions = data.get("actions")
    if not isinstance(actions, list):
        return None  # the schema check names it
    if len(actions) > limits.max_actions:
        return f"the plan has {len(actions)} actions; at most {limits.max_actions} are allowed"
    for i, action in enumerate(actions):
        if isinstance(action, Mapping) and "type" in action:
            kind = action["type"]
            if kind not in limits.allowed:
                allowed = ", ".join(sorted(limits.allowed))
                return f"actions[{i}]: unknown primitive {_short(kind)} (allowed: {allowed})"
    return None


def _ids_text(object_map: ObjectMap) -> str:
    ids = object_map.ids()
    if not ids:
        return "the object map is empty"
    shown = ", ".join(str(i) for i in ids[:20])
    return f"IDs: {shown}" + (", …" if len(ids) > 20 else "")


def _check_id_range(plan: Plan) -> str | None:
    """Every ID within the contract's 0..MAX_OBJECT_ID (the schema step's upper bound)."""
    for i, action in enumerate(plan.actions):
        if isinstance(action, PickAction):
            name, value = "target_id", action.target_id
        elif isinstance(action, PlaceAction):
            name, value = "reference_id", action.reference_id
        else:
            continue
        if value > MAX_OBJECT_ID:
            return f"actions[{i}].{name}: must be at most {MAX_OBJECT_ID} (got {_short(value)})"
    return None


def _check_sequence(plan: Plan, object_map: ObjectMap, limits: Limits) -> str | None:
    actions = plan.actions
    waits = [i for i, a in enumerate(actions) if isinstance(a, WaitAction)]
    if waits and len(actions) > 1:
        return (
            f"actions[{waits[0]}]: a wait must be the plan's only action "
            f"(the plan has {len(actions)})"
        )
    held: int | None = None
    for i, action in enumerate(actions):
        if isinstance(action, PickAction):
            if action.target_id not in object_map:
                return (
                    f"actions[{i}].target_id: object {action.target_id} is not in the object "
                    f"map ({_ids_text(object_map)})"
                )
            if held is not None:
                return (
                    f"actions[{i}]: pick {action.target_id} while object {held} is still held "
                    "(one object at a time)"
                )
            held = action.target_id
        elif isinstance(action, PlaceAction):
            if action.reference_id not in object_map:
                return (
                    f"actions[{i}].reference_id: object {action.reference_id} is not in the "
                    f"object map ({_ids_text(object_map)})"
                )
            if held is None:
                return f"actions[{i}]: place without a preceding pick (nothing is held)"
            if action.reference_id == held:
                return f"actions[{i}]: place relative to object {held}, which is the one being held"
            if not limits.min_offset_scale <= action.offset_scale <= limits.max_offset_scale:
                return (
                    f"actions[{i}].offset_scale: {action.offset_scale} is outside "
                    f"{limits.min_offset_scale}..{limits.max_offset_scale}"
                )
            held = None
    if held is not None:
        return f"the plan ends holding object {held}: every pick needs a place"
    return None


def validate_plan(
    answer: str | bytes | Mapping[str, Any] | Plan,
    object_map: ObjectMap,
    *,
    limits: Limits | None = None,
    ground_check: GroundCheck | None = None,
) -> Validation:
    """Check an answer (text, decoded JSON or a Plan) against the contract and T⁺."""
    limits = limits or Limits()
    if isinstance(answer, Plan):
        plan = answer
        if len(plan.actions) > limits.max_actions:
            return Validation(
                None,
                f"the plan has {len(plan.actions)} actions; at most {limits.max_actions} "
                "are allowed",
            )
        disallowed = [a.type for a in plan.actions if a.type not in limits.allowed]
        if disallowed:
            return Validation(None, f"primitive {disallowed[0]!r} is not allowed here")
    else:
        try:
            data = dict(answer) if isinstance(answer, Mapping) else decode_answer(answer)
        except AnswerError as exc:
            return Validation(None, str(exc))
        reason = _precheck(data, limits)
        if reason is not None:
            return Validation(None, reason)
        try:
            plan = Plan.model_validate(data)
        except ValidationError as exc:
            return Validation(None, _schema_reason(exc))
    reason = _check_id_range(plan) or _check_sequence(plan, object_map, limits)
    if reason is not None:
        return Validation(None, reason)
    if ground_check is not None:
        try:
            reason = ground_check(plan, object_map)
        except Exception as exc:  # a broken check must reject, never let a plan through
            reason = f"the check itself failed: {type(exc).__name__}: {exc}"
        if reason is not None:
            return Validation(None, f"grounding: {reason}")
    return Validation(plan, None)


def with_legacy_wait_codes(answer: str) -> tuple[str | dict[str, Any], bool]:
    """A recorded answer from before waits had a code, each wait's code inferred from its text
    (:func:`assistd.types.infer_wait_code`), and whether any was: only replay reads old
    answers so. An answer that is not one JSON object is returned as it is, to be refused."""
    try:
        data = decode_answer(answer)
    except AnswerError:
        return answer, False
    upgraded, inferred = with_wait_codes(data)
    return (upgraded if inferred and isinstance(upgraded, dict) else answer), inferred
