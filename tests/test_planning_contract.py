"""The exported JSON Schema (strict-output subset, faithful to the models) and the prompts."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator
from jsonschema.exceptions import SchemaError
from pydantic import ValidationError

from assistd.errors import ConfigError
from assistd.planning.base import MODES
from assistd.planning.contract import (
    MAX_OBJECT_ID,
    STRICT_KEYWORDS,
    _bound_integers,
    plan_json_schema,
    schema_text,
    strict_schema_problems,
)
from assistd.planning.prompts import DEFAULT_DIR, PromptSet, data_url, elide_images
from assistd.planning.validate import _check_id_range
from assistd.types import Plan
from tests.fake_vlm import jpeg
from tests.test_planning_validate import answers, near_valid, valid_answers


def bounded_schema() -> dict[str, Any]:
    """The models' own JSON Schema with the ID bound: what the wire schema is derived from.

    It keeps every bound as a keyword (the wire schema moves them into descriptions), so a
    stock JSON Schema validator on it must reach the same verdict as the models.
    """
    raw = Plan.model_json_schema()
    _bound_integers(raw)
    return raw


def schema_accepts(data: Any, schema: dict[str, Any]) -> bool:
    """The verdict of ``jsonschema``'s Draft 2020-12 validator (an outside implementation)."""
    return bool(Draft202012Validator(schema).is_valid(data))


def contract_accepts(data: Any) -> bool:
    """The contract's own verdict: the pydantic models, then the ID bound (validate's step 3)."""
    try:
        plan = Plan.model_validate(data)
    except ValidationError:
        return False
    return _check_id_range(plan) is None


GOOD: dict[str, Any] = {
    "reasoning": "2+3= needs a 5",
    "goal": "complete the equation",
    "actions": [
        {"type": "pick", "target_id": 3},
        {"type": "place", "reference_id": 7, "relative_pos": "right", "offset_scale": 1.0},
    ],
}
WAIT: dict[str, Any] = {
    "reasoning": "",
    "goal": "",
    "actions": [{"type": "wait", "code": "other", "reason": "x"}],
}


def with_action(change: dict[str, Any], index: int = 0, drop: str = "") -> dict[str, Any]:
    actions = [dict(a) for a in GOOD["actions"]]
    actions[index].update(change)
    actions[index].pop(drop, None)
    return {**GOOD, "actions": actions}


def without(key: str) -> dict[str, Any]:
    return {k: v for k, v in GOOD.items() if k != key}


PAIR = GOOD["actions"]
VALID: dict[str, Any] = {
    "pick and place": GOOD,
    "wait": WAIT,
    "an integer offset": with_action({"offset_scale": 2}, 1),
    "the smallest offset": with_action({"offset_scale": 0.5}, 1),
    "the largest offset": with_action({"offset_scale": 3.0}, 1),
    "ID 0": with_action({"target_id": 0}),
    "ID MAX_OBJECT_ID": with_action({"reference_id": MAX_OBJECT_ID}, 1),
    "eight actions": {**GOOD, "actions": PAIR * 4},
    "the longest texts": {**GOOD, "reasoning": "r" * 4000, "goal": "g" * 500},
    "the longest wait reason": {
        **WAIT,
        "actions": [{"type": "wait", "code": "other", "reason": "w" * 500}],
    },
}
STRUCTURAL: dict[str, Any] = {  # off-contract shapes: both schemas must reject them
    "an ID as a string": with_action({"target_id": "3"}),
    "an ID as a boolean": with_action({"target_id": True}),
    "an ID as null": with_action({"reference_id": None}, 1),
    "a fractional ID": with_action({"target_id": 3.5}),
    "an offset as a string": with_action({"offset_scale": "1"}, 1),
    "an offset as a boolean": with_action({"offset_scale": True}, 1),
    "an unknown side": with_action({"relative_pos": "up"}, 1),
    "an unknown primitive": with_action({"type": "push"}),
    "a primitive in capitals": with_action({"type": "PICK"}),
    "reasoning as a number": {**GOOD, "reasoning": 5},
    "goal as null": {**GOOD, "goal": None},
    "actions as an object": {**GOOD, "actions": PAIR[0]},
    "an action as a string": {**GOOD, "actions": ["pick 3"]},
    "no reasoning": without("reasoning"),
    "no goal": without("goal"),
    "no actions": without("actions"),
    "no target_id": with_action({}, 0, drop="target_id"),
    "no relative_pos": with_action({}, 1, drop="relative_pos"),
    "no wait reason": {**WAIT, "actions": [{"type": "wait", "code": "other"}]},
    "no wait code": {**WAIT, "actions": [{"type": "wait", "reason": "x"}]},
    "an unknown wait code": {**WAIT, "actions": [{"type": "wait", "code": "bored", "reason": "x"}]},
    "no action type": with_action({}, 0, drop="type"),
    "an extra top-level field": {**GOOD, "confidence": 0.9},
    "an extra action field": with_action({"note": "x"}),
    "a pick with a place's field": with_action({"offset_scale": 1.0}),
    "a list at the root": [GOOD],
    "a string at the root": "pick 3",
    "null at the root": None,
}
BOUNDS: dict[str, Any] = {  # right shape, out of range: the wire schema states these in text
    "an ID above MAX_OBJECT_ID": with_action({"target_id": MAX_OBJECT_ID + 1}),
    "a huge ID": with_action({"reference_id": 10**30}, 1),
    "a negative ID": with_action({"target_id": -1}),
    "an offset below 0.5": with_action({"offset_scale": 0.2}, 1),
    "an offset above 3.0": with_action({"offset_scale": 3.5}, 1),
    "no action at all": {**GOOD, "actions": []},
    "nine actions": {**GOOD, "actions": [*PAIR * 4, PAIR[0]]},
    "reasoning too long": {**GOOD, "reasoning": "r" * 4001},
    "a goal too long": {**GOOD, "goal": "g" * 501},
    "a wait reason too long": {
        **WAIT,
        "actions": [{"type": "wait", "code": "other", "reason": "w" * 501}],
    },
}


def test_the_schemas_are_valid_draft_2020_12() -> None:
    """Checked by jsonschema against the Draft 2020-12 meta-schema, not by hand."""
    Draft202012Validator.check_schema(json.loads(schema_text()))
    Draft202012Validator.check_schema(plan_json_schema())
    Draft202012Validator.check_schema(bounded_schema())
    broken = {**plan_json_schema(), "required": "reasoning"}  # the check can fail
    with pytest.raises(SchemaError):
        Draft202012Validator.check_schema(broken)


@pytest.mark.parametrize(
    ("name", "data", "expected"),
    [pytest.param(n, d, True, id=n) for n, d in VALID.items()]
    + [pytest.param(n, d, False, id=n) for n, d in {**STRUCTURAL, **BOUNDS}.items()],
)
def test_jsonschema_and_the_models_agree(name: str, data: Any, expected: bool) -> None:
    assert contract_accepts(data) is expected, name
    assert schema_accepts(data, bounded_schema()) is expected, name
    wire = plan_json_schema()
    if name in BOUNDS:
        # The wire schema carries bounds as text only (strict-output subset): it lets the
        # value through and local validation, the models above, rejects it.
        assert schema_accepts(data, wire), name
    else:
        assert schema_accepts(data, wire) is expected, name
    text = json.loads(json.dumps(data))  # what a decoded answer is: the same verdicts
    assert contract_accepts(text) is expected


def test_a_whole_float_is_an_integer_to_json_schema_only() -> None:
    """The one spec difference: JSON Schema's ``integer`` admits 3.0; the contract does not.

    A decoded ``3.0`` is a Python float, and the strict models refuse it as an ID (no
    coercion), so the contract is the stricter of the two here; the property below leaves
    such values out.
    """
    data = with_action({"target_id": 3.0})
    assert schema_accepts(data, bounded_schema()) and schema_accepts(data, plan_json_schema())
    assert not contract_accepts(data)


def _is_json(data: Any) -> bool:
    try:
        json.dumps(data, allow_nan=False)
    except ValueError:
        return False  # NaN and Infinity are no JSON: decoding rejects them before the schema
    return True


def _whole_float_id(data: Any) -> bool:
    actions = data.get("actions") if isinstance(data, dict) else None
    return isinstance(actions, list) and any(
        isinstance(a, dict)
        and any(isinstance(a.get(k), float) for k in ("target_id", "reference_id"))
        for a in actions
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(answers(), near_valid(), valid_answers()))
def test_jsonschema_agrees_with_the_models_on_generated_answers(data: Any) -> None:
    assume(_is_json(data) and not _whole_float_id(data))
    assert schema_accepts(data, bounded_schema()) == contract_accepts(data), data


def test_the_schema_is_inside_the_strict_subset() -> None:
    schema = plan_json_schema()
    assert strict_schema_problems(schema) == []
    assert schema["type"] == "object" and schema["additionalProperties"] is False
    assert schema["required"] == ["reasoning", "goal", "actions"]  # reasoning first

    def keywords(node: Any) -> set[str]:
        if isinstance(node, dict):
            found = set(node) - {"properties"}
            for key, value in node.items():
                if key == "properties":
                    for prop in value.values():
                        found |= keywords(prop)
                else:
                    found |= keywords(value)
            return found
        if isinstance(node, list):
            return set().union(*(keywords(v) for v in node)) if node else set()
        return set()

    assert keywords(schema) <= STRICT_KEYWORDS | {"description"}
    assert "$ref" not in schema_text() and "default" not in schema_text()


def test_the_schema_mirrors_the_contract() -> None:
    options = plan_json_schema()["properties"]["actions"]["items"]["anyOf"]
    by_type = {o["properties"]["type"]["enum"][0]: o for o in options}
    assert set(by_type) == {"pick", "place", "wait"}
    for option in options:
        assert next(iter(option["properties"])) == "type"  # the tag comes first
    assert by_type["pick"]["required"] == ["type", "target_id"]
    place = by_type["place"]
    assert place["required"] == ["type", "reference_id", "relative_pos", "offset_scale"]
    assert place["properties"]["relative_pos"]["enum"] == ["left", "right", "above", "below"]
    assert place["properties"]["reference_id"]["type"] == "integer"
    assert "0.5" in place["properties"]["offset_scale"]["description"]  # bounds kept as text
    assert by_type["wait"]["required"] == ["type", "code", "reason"]


@settings(max_examples=150, deadline=None)
@given(valid_answers())
def test_every_valid_plan_conforms_to_the_wire_schema(data: dict[str, Any]) -> None:
    assert schema_accepts(data, plan_json_schema())
    assert schema_accepts(data, bounded_schema()) and contract_accepts(data)


@pytest.mark.parametrize(
    ("schema", "problem"),
    [
        ({"anyOf": [{"type": "object"}]}, "(root): must be an object"),
        (
            {"type": "object", "properties": {"a": {"type": "string"}}, "required": ["a"]},
            "additionalProperties",
        ),
        (
            {
                "type": "object",
                "properties": {"a": {"type": "string"}},
                "required": [],
                "additionalProperties": False,
            },
            "required must list every property",
        ),
        (
            {
                "type": "object",
                "properties": {"a": {"type": "string", "default": "x"}},
                "required": ["a"],
                "additionalProperties": False,
            },
            "keyword 'default'",
        ),
    ],
)
def test_strict_problems_are_found(schema: dict[str, Any], problem: str) -> None:
    assert any(problem in p for p in strict_schema_problems(schema))


# --- prompts -------------------------------------------------------------------------------


def test_every_mode_has_a_complete_system_prompt() -> None:
    prompts = PromptSet.load()
    versions = set()
    for mode in MODES:
        text = prompts.system_prompt(mode)
        assert "{" + "observation_block}" not in text and "{" + "schema}" not in text
        assert schema_text() in text
        assert prompts.blocks[mode] in text
        for primitive in ("pick(target_id)", "place(reference_id", "wait(code, reason)"):
            assert primitive in text
        versions.add(prompts.version(mode))
        assert prompts.version(mode) == PromptSet.load().version(mode)  # deterministic
    assert len(versions) == len(MODES)
    assert prompts.instruction == "Complete the equation by placing the appropriate block."


def test_a_prompt_change_changes_the_version(tmp_path: Path) -> None:
    copy = tmp_path / "prompts"
    shutil.copytree(DEFAULT_DIR, copy)
    before = {m: PromptSet.load(copy).version(m) for m in MODES}
    (copy / "reask.md").write_text("Try again: {reason}.")
    after = {m: PromptSet.load(copy).version(m) for m in MODES}
    assert all(before[m] != after[m] for m in MODES)
    (copy / "request_driven_instruction.txt").write_text("Put the right block after '='.")
    again = {m: PromptSet.load(copy).version(m) for m in MODES}
    assert again["request_driven"] != after["request_driven"]
    assert again["proposed"] == after["proposed"]  # the instruction is not part of proposed


def test_broken_prompt_folders_are_config_errors(tmp_path: Path) -> None:
    copy = tmp_path / "prompts"
    shutil.copytree(DEFAULT_DIR, copy)
    (copy / "mode_always_on.md").unlink()
    with pytest.raises(ConfigError, match=r"mode_always_on\.md: prompt file not found"):
        PromptSet.load(copy)
    shutil.copy(DEFAULT_DIR / "mode_always_on.md", copy)
    (copy / "system.md").write_text("no placeholders")
    with pytest.raises(ConfigError, match="observation_block"):
        PromptSet.load(copy)


def test_messages_and_reask() -> None:
    from assistd.planning.base import PayloadObject

    prompts = PromptSet.load()
    images = [("pre", jpeg(1)), ("post_marked", jpeg(2))]
    objects = [PayloadObject(3, (10.4, 20.6)), PayloadObject(7, (30.0, 40.0))]
    messages = prompts.messages("proposed", images, objects, image_detail="low")
    parts = messages[1]["content"]
    assert [p["type"] for p in parts].count("image_url") == 2
    assert parts[1]["image_url"] == {"url": data_url(images[0][1]), "detail": "low"}
    id_text = next(p["text"] for p in parts if p["type"] == "text" and "[{" in p["text"])
    assert json.loads(id_text.split("\n", 1)[1]) == [
        {"id": 3, "anchor": [10, 21]},
        {"id": 7, "anchor": [30, 40]},
    ]
    extended = prompts.reask(messages, "x" * 5000, "the answer is not JSON")
    assert extended[:2] == messages
    assert extended[2] == {"role": "assistant", "content": "x" * 2000}
    assert "the answer is not JSON" in extended[3]["content"]
    assert len(prompts.reask(messages, None, "empty")) == 3
    elided = elide_images(messages)
    assert "base64,<" in json.dumps(elided) and data_url(images[0][1]) not in json.dumps(elided)
