"""Local validation: exact reasons, and a property test over generated model outputs.

The property test checks ``validate_plan`` against an oracle written here from the contract's
rules alone: on every generated answer, whatever its shape, validation accepts exactly when
the oracle does — nothing invalid passes, everything valid does.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from assistd.planning.validate import AnswerError, Limits, decode_answer, validate_plan
from assistd.types import WAIT_CODES, ObjectMap, Plan
from tests.fake_vlm import number_scene

SCENE = number_scene()
IDS = frozenset(SCENE.ids())  # 0, 1, 2, 3, 5, 6, 7
RELATIONS = ("left", "right", "above", "below")


# --- the oracle ---------------------------------------------------------------------------


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)


def oracle(data: Any, ids: frozenset[int] = IDS, max_actions: int = 8) -> bool:
    """The contract, written out independently of the code under test."""
    if not isinstance(data, dict) or set(data) != {"reasoning", "goal", "actions"}:
        return False
    reasoning, goal, actions = data["reasoning"], data["goal"], data["actions"]
    if not (isinstance(reasoning, str) and len(reasoning) <= 4000):
        return False
    if not (isinstance(goal, str) and len(goal) <= 500):
        return False
    if not (isinstance(actions, list) and 1 <= len(actions) <= max_actions):
        return False
    held: int | None = None
    for action in actions:
        if not isinstance(action, dict):
            return False
        kind = action.get("type")
        if kind == "pick":
            target = action.get("target_id")
            if set(action) != {"type", "target_id"} or not _is_int(target):
                return False
            if target not in ids or held is not None:
                return False
            held = target
        elif kind == "place":
            keys = {"type", "reference_id", "relative_pos", "offset_scale"}
            ref, rel, scale = (
                action.get(k) for k in ("reference_id", "relative_pos", "offset_scale")
            )
            if set(action) != keys or not _is_int(ref) or ref not in ids:
                return False
            if rel not in RELATIONS or not _is_number(scale) or not 0.5 <= scale <= 3.0:
                return False
            if held is None or ref == held:
                return False
            held = None
        elif kind == "wait":
            reason = action.get("reason")
            if set(action) != {"type", "code", "reason"} or not isinstance(reason, str):
                return False
            if action.get("code") not in WAIT_CODES:
                return False
            if len(reason) > 500 or len(actions) != 1:
                return False
        else:
            return False
    return held is None


# --- generated model outputs ------------------------------------------------------------

known_id = st.sampled_from(sorted(IDS))
any_id = st.one_of(
    known_id,
    known_id,
    known_id,
    st.integers(-3, 12),
    st.integers(10**6, 10**20),
    st.sampled_from(["5", "3", "five", None, True, False, 5.0, 3.5, [5], {"id": 5}]),
)
scale = st.one_of(
    st.sampled_from([0.5, 1, 1.0, 1.5, 2, 3.0]),
    st.floats(0.0, 4.0),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.49, 3.01, "1.0", None, True]),
)
relation = st.one_of(st.sampled_from(RELATIONS), st.sampled_from(["Right", "up", "", "next to", 1]))
text = st.one_of(st.text(max_size=30), st.just("x" * 501), st.just("y" * 4001), st.integers())


def _with_noise(action: st.SearchStrategy[dict[str, Any]]) -> st.SearchStrategy[Any]:
    """Sometimes an extra field, sometimes a missing one."""

    def mutate(value: dict[str, Any], how: int, key: str) -> dict[str, Any]:
        out = dict(value)
        if how == 1:
            out[key] = 0.12
        elif how == 2 and len(out) > 1:
            out.pop(sorted(k for k in out if k != "type")[0], None)
        return out

    return st.builds(
        mutate, action, st.sampled_from([0] * 8 + [1, 2]), st.sampled_from(["x", "score", "id"])
    )


pick = st.fixed_dictionaries({"type": st.just("pick"), "target_id": any_id})
place = st.fixed_dictionaries(
    {
        "type": st.just("place"),
        "reference_id": any_id,
        "relative_pos": relation,
        "offset_scale": scale,
    }
)
wait_code = st.one_of(
    st.sampled_from(WAIT_CODES), st.sampled_from(["No_valid_completion", "", "done", 1, None])
)
wait = st.fixed_dictionaries({"type": st.just("wait"), "code": wait_code, "reason": text})
other = st.one_of(
    st.fixed_dictionaries(
        {"type": st.sampled_from(["push", "move", "Pick", "", "grasp"]), "target_id": known_id}
    ),
    st.fixed_dictionaries({"target_id": known_id}),
    st.sampled_from(["pick 5", 5, None, []]),
)
action = st.one_of(_with_noise(pick), _with_noise(place), _with_noise(wait), other)


@st.composite
def pairs(draw: st.DrawFn) -> list[Any]:
    """Mostly well-formed pick/place pairs, so a good share of plans is valid."""
    n = draw(st.integers(1, 5))
    out: list[Any] = []
    for _ in range(n):
        target = draw(known_id)
        ref = draw(known_id)
        out.append({"type": "pick", "target_id": target})
        out.append(
            {
                "type": "place",
                "reference_id": ref,
                "relative_pos": draw(st.sampled_from(RELATIONS)),
                "offset_scale": draw(st.sampled_from([0.5, 1.0, 1, 2.5, 3.0])),
            }
        )
    return out


actions_list = st.one_of(
    pairs(),
    pairs().map(lambda a: a[1:]),  # a place first
    pairs().map(lambda a: a[:-1]),  # ends holding
    st.lists(action, min_size=0, max_size=10),
    st.just([{"type": "wait", "code": "no_valid_completion", "reason": "no valid completion"}]),
    st.sampled_from([None, "pick 5", {"type": "pick", "target_id": 5}]),
)


@st.composite
def answers(draw: st.DrawFn) -> Any:
    data: dict[str, Any] = {
        "reasoning": draw(st.one_of(st.text(max_size=40), text)),
        "goal": draw(st.one_of(st.text(max_size=40), text)),
        "actions": draw(actions_list),
    }
    how = draw(st.sampled_from([0] * 8 + [1, 2, 3]))
    if how == 1:
        data["confidence"] = 0.9
    elif how == 2:
        data.pop(draw(st.sampled_from(sorted(data))))
    elif how == 3:
        return draw(st.sampled_from([[data], "plan", 5, None]))
    return data


@st.composite
def valid_answers(draw: st.DrawFn) -> dict[str, Any]:
    if draw(st.booleans()) and draw(st.booleans()):
        actions: list[Any] = [
            {
                "type": "wait",
                "code": draw(st.sampled_from(WAIT_CODES)),
                "reason": draw(st.text(max_size=500)),
            }
        ]
    else:
        actions = draw(pairs().filter(lambda a: len(a) <= 8))
        for i in range(0, len(actions), 2):
            if actions[i + 1]["reference_id"] == actions[i]["target_id"]:
                others = sorted(IDS - {actions[i]["target_id"]})
                actions[i + 1]["reference_id"] = draw(st.sampled_from(others))
    return {
        "reasoning": draw(st.text(max_size=4000)),
        "goal": draw(st.text(max_size=500)),
        "actions": actions,
    }


@st.composite
def near_valid(draw: st.DrawFn) -> Any:
    """A valid answer with one mutation: the cases that matter most for soundness."""
    data = draw(valid_answers())
    actions: list[Any] = data["actions"]
    i = draw(st.integers(0, len(actions) - 1))
    how = draw(st.integers(0, 11))
    if how == 0:
        key = "target_id" if "target_id" in actions[i] else "reference_id"
        actions[i][key] = draw(st.sampled_from([4, 8, -1, "5", 5.0, True, None]))
    elif how == 1:
        actions[i]["note"] = "extra"
    elif how == 2:
        actions[i].pop(draw(st.sampled_from(sorted(k for k in actions[i] if k != "type"))))
    elif how == 3:
        actions[i]["type"] = draw(st.sampled_from(["push", "PICK", "move_to", "stop"]))
    elif how == 4:
        actions.insert(i, {"type": "pick", "target_id": draw(known_id)})
    elif how == 5:
        del actions[i]
        if not actions:
            actions.append(dict(PLACE3))
    elif how == 6 and "offset_scale" in actions[i]:
        actions[i]["offset_scale"] = draw(st.sampled_from([math.nan, math.inf, 0.2, 3.5, "1"]))
    elif how == 7 and actions[i]["type"] == "place":
        actions[i]["reference_id"] = actions[i - 1]["target_id"]
    elif how == 8:
        actions.append({"type": "wait", "code": "other", "reason": "done"})
    elif how == 9:
        data["actions"] = actions * 5
    elif how == 10:
        data[draw(st.sampled_from(["reasoning", "goal"]))] = "z" * 4001
    else:
        actions.reverse()
    return data


PROPERTY = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY
@given(st.one_of(answers(), near_valid(), valid_answers()))
def test_validation_agrees_with_the_contract(data: Any) -> None:
    expected = oracle(data)
    as_text = validate_plan(json.dumps(data), SCENE)  # NaN/Infinity become JSON literals
    assert as_text.ok == expected, (data, as_text.reason)
    if isinstance(data, dict):
        assert validate_plan(data, SCENE).ok == expected
    if not expected:
        assert as_text.plan is None and as_text.reason
    else:
        assert as_text.reason is None and isinstance(as_text.plan, Plan)


@PROPERTY
@given(valid_answers())
def test_every_valid_plan_passes_unchanged(data: dict[str, Any]) -> None:
    assert oracle(data)
    result = validate_plan(json.dumps(data), SCENE)
    assert result.ok, result.reason
    assert result.plan is not None
    dumped = result.plan.model_dump(mode="json")
    for action in data["actions"]:
        if action["type"] == "place":
            action["offset_scale"] = float(action["offset_scale"])
    assert dumped == data


@settings(max_examples=200, deadline=None)
@given(st.one_of(answers(), valid_answers(), near_valid()), st.integers(1, 8))
def test_a_tighter_action_limit_is_enforced(data: Any, max_actions: int) -> None:
    result = validate_plan(json.dumps(data), SCENE, limits=Limits(max_actions=max_actions))
    assert result.ok == oracle(data, max_actions=max_actions)


# --- exact reasons ----------------------------------------------------------------------


def plan(*actions: dict[str, Any]) -> str:
    return json.dumps({"reasoning": "r", "goal": "g", "actions": list(actions)})


PICK5 = {"type": "pick", "target_id": 5}
PLACE3 = {"type": "place", "reference_id": 3, "relative_pos": "right", "offset_scale": 1.0}


@pytest.mark.parametrize(
    ("answer", "reason"),
    [
        ("Sure! I'd pick the five.", "the answer is not JSON"),
        ("", "the answer is empty"),
        ("[1, 2]", "the answer is a JSON list, not an object"),
        (
            '{"reasoning": "r", "reasoning": "s", "goal": "g", "actions": []}',
            "the answer repeats the key 'reasoning'",
        ),
        (
            plan(PICK5, {**PLACE3, "offset_scale": "Infinity"}),
            "actions[1].offset_scale: Input should be a valid number",
        ),
        (
            plan({"type": "teleport", "target_id": 5}),
            "actions[0]: unknown primitive 'teleport' (allowed: pick, place, wait)",
        ),
        (
            plan({"type": "pick", "target_id": 4}, PLACE3),
            "actions[0].target_id: object 4 is not in the object map (IDs: 0, 1, 2, 3, 5, 6, 7)",
        ),
        (
            plan(PICK5, {**PLACE3, "reference_id": 99}),
            "actions[1].reference_id: object 99 is not in the object map",
        ),
        (
            plan(PICK5, {"type": "pick", "target_id": 6}, PLACE3, PLACE3),
            "actions[1]: pick 6 while object 5 is still held (one object at a time)",
        ),
        (plan(PLACE3), "actions[0]: place without a preceding pick"),
        (
            plan(PICK5, {**PLACE3, "reference_id": 5}),
            "actions[1]: place relative to object 5, which is the one being held",
        ),
        (plan(PICK5), "the plan ends holding object 5: every pick needs a place"),
        (
            plan(PICK5, PLACE3, {"type": "wait", "code": "other", "reason": "done"}),
            "actions[2]: a wait must be the plan's only action",
        ),
        (
            plan(PICK5, {**PLACE3, "offset_scale": 7}),
            "actions[1].offset_scale: Input should be less than or equal to 3",
        ),
        (
            plan(PICK5, {**PLACE3, "relative_pos": "behind"}),
            "actions[1].relative_pos: Input should be 'left', 'right', 'above' or 'below'",
        ),
        (
            plan({"type": "pick", "target_id": True}, PLACE3),
            "actions[0].target_id: Input should be a valid integer (got True)",
        ),
        (plan(), "actions: List should have at least 1 item"),
        (json.dumps({"reasoning": "r", "actions": [PICK5, PLACE3]}), "goal: Field required"),
    ],
)
def test_rejection_reasons_are_exact(answer: str, reason: str) -> None:
    result = validate_plan(answer, SCENE)
    assert result.plan is None
    assert result.reason is not None and result.reason.startswith(reason), result.reason


def test_nan_literal_is_rejected_by_the_decoder() -> None:
    with pytest.raises(AnswerError, match="non-finite number NaN"):
        decode_answer('{"x": NaN}')
    text = plan(PICK5, PLACE3).replace("1.0", "NaN")
    assert validate_plan(text, SCENE).reason == (
        "the answer contains the non-finite number NaN, which JSON forbids"
    )


def test_fenced_json_is_accepted_but_fenced_prose_is_not() -> None:
    assert validate_plan(f"```json\n{plan(PICK5, PLACE3)}\n```", SCENE).ok
    assert not validate_plan("```\nI'd pick 5\n```", SCENE).ok
    assert not validate_plan(f"Here you go: {plan(PICK5, PLACE3)}", SCENE).ok


def test_empty_object_map_rejects_every_reference() -> None:
    result = validate_plan(plan(PICK5, PLACE3), ObjectMap())
    assert result.reason == (
        "actions[0].target_id: object 5 is not in the object map (the object map is empty)"
    )


def test_ground_check_is_consulted_last_and_its_failure_rejects() -> None:
    seen: list[Plan] = []

    def check(p: Plan, m: ObjectMap) -> str | None:
        seen.append(p)
        return None

    assert validate_plan(plan(PICK5, PLACE3), SCENE, ground_check=check).ok
    assert len(seen) == 1
    assert not validate_plan(plan(PLACE3), SCENE, ground_check=check).ok
    assert len(seen) == 1  # not consulted for a plan that already failed

    def broken(p: Plan, m: ObjectMap) -> str | None:
        raise RuntimeError("no depth at the target")

    result = validate_plan(plan(PICK5, PLACE3), SCENE, ground_check=broken)
    assert (
        result.reason == "grounding: the check itself failed: RuntimeError: no depth at the target"
    )


def test_a_plan_object_is_checked_too() -> None:
    valid = Plan.model_validate_json(plan(PICK5, PLACE3))
    assert validate_plan(valid, SCENE).ok
    tight = Limits(max_actions=1)
    assert validate_plan(valid, SCENE, limits=tight).reason == (
        "the plan has 2 actions; at most 1 are allowed"
    )
    no_wait = Limits(allowed=frozenset({"pick", "place"}))
    waiting = Plan.model_validate_json(plan({"type": "wait", "code": "other", "reason": "x"}))
    assert validate_plan(waiting, SCENE, limits=no_wait).reason == (
        "primitive 'wait' is not allowed here"
    )
