"""Scores trials the way the paper's Metrics section does, and aggregates them.

**Success.** A solvable trial succeeds when the robot executed a plan whose reasoning is
correct (below), verification passed, and the work area now reads the expression followed by
the expected result with no fixed block disturbed. An unsolvable trial succeeds when the planner
waited with the code ``no_valid_completion`` (the wait's code only, never its text) and no
block moved.

**Reasoning is correct** on a solvable trial when the plan picks tray blocks whose true symbols
spell the result in order and places the first to the ``right`` of the ``=`` block and each next
one to the ``right`` of the previous; on an unsolvable trial when it waits coded
``no_valid_completion``. RSR counts correct reasoning, ESR counts success; a failure with correct
reasoning is an *execution* failure, any other a *reasoning* failure.

**Failure labels** (the paper's Fig. 6, decided in this order):

- ``Pick`` — unintended manipulation of a block that should remain fixed: on a solvable scene
  the plan picks a block of the written expression; on any scene the robot disturbed one while
  executing a correct plan, or while waiting correctly.
- ``Identification`` — symbol misrecognition: the plan's own goal or reasoning names a block as
  a symbol it is not (an expression other than the one on the table, or a block ID with another
  symbol), judged against the simulator's truth. The local symbol reader is never consulted: a
  model does not see its output.
- ``Result`` — an incorrect arithmetic completion: a solvable plan that places other symbols
  than the result; on an unsolvable scene, any attempted completion (a block placed at the
  ``=``).
- ``Place`` — the right block, but the plan names the wrong relation, or the executed placement
  failed verification.
- ``Ambiguity`` — no confident next assistive move: a wait on a solvable scene, a wait coded
  other than ``no_valid_completion`` on an unsolvable one (``not_finished`` included), a
  superseded decision, and on an unsolvable scene a plan that moves blocks without attempting a
  completion (a rearrangement, "tidying the layout").
- ``Invalid`` and ``Execution`` are ours, not the paper's: a plan rejected by the contract or
  the local checks, and an arm or grounding error that stopped a correct plan.
"""

from __future__ import annotations

import math
import re
import statistics
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

from assistd.eval.trial import TrialRecord
from assistd.types import DecisionStatus, PickAction, PlaceAction, WaitAction

FailureKind = Literal["reasoning", "execution"]
LABELS: tuple[str, ...] = (
    "Pick",
    "Result",
    "Ambiguity",
    "Place",
    "Identification",
    "Invalid",
    "Execution",
)

_EXPRESSION = re.compile(r"[0-9][0-9+\-*/×÷x:= ]*=")
_OPERATOR = re.compile(r"[+\-*/×÷x:]")
_SYMBOL = r"[0-9+\-−*/×÷x=]"
_QUOTE = "[\"'“”‘’]"
_ID_IS = re.compile(
    rf"\b(?:block|ID|id|object)\s+(\d+)\s*(?:is|reads|shows|as|:)?\s*\(?"
    rf"{_QUOTE}({_SYMBOL}){_QUOTE}"
)
_AS_BLOCKS = re.compile(
    rf"{_QUOTE}({_SYMBOL}+){_QUOTE}\s+as\s+(?:block|ID)s?(?:\(s\))?\s+([\d, and]+)"
)


@dataclass(frozen=True)
class TrialScore:
    trial_id: str
    mode: str
    solvable: bool
    success: bool
    reasoning_ok: bool
    failure: FailureKind | None = None
    label: str | None = None


def _normalise(expression: str) -> str:
    table = str.maketrans({"×": "*", "x": "*", "÷": "/", ":": "/", "−": "-", " ": None})
    return expression.translate(table)


def _picks_and_places(trial: TrialRecord) -> list[tuple[PickAction, PlaceAction | None]]:
    pairs: list[tuple[PickAction, PlaceAction | None]] = []
    for action in trial.actions:
        if isinstance(action, PickAction):
            pairs.append((action, None))
        elif isinstance(action, PlaceAction) and pairs and pairs[-1][1] is None:
            pairs[-1] = (pairs[-1][0], action)
    return pairs


def _waits_with_no_solution(trial: TrialRecord) -> bool:
    return trial.status is DecisionStatus.WAITED and any(
        isinstance(a, WaitAction) and a.code == "no_valid_completion" for a in trial.actions
    )


def _named_symbols(text: str) -> list[tuple[int, str]]:
    """(ID, symbol) pairs a plan's text asserts: ``block 7 is '5'``, ``ID 7 ('5')``,
    ``'12' as block(s) 7, 9``."""
    named = [(int(i), s) for i, s in _ID_IS.findall(text)]
    for symbols, ids in _AS_BLOCKS.findall(text):
        numbers = [int(i) for i in re.findall(r"\d+", ids)]
        if len(numbers) == len(symbols):
            named.extend(zip(numbers, symbols, strict=True))
    return named


def _misidentified(trial: TrialRecord) -> bool:
    """Whether the plan's goal or reasoning names a block as a symbol it is not."""
    texts = [t for t in (trial.goal, trial.reasoning) if t]
    table = _normalise(trial.expression)
    for text in texts:
        found = _EXPRESSION.findall(text)
        stated = [_normalise(m) for m in found if _OPERATOR.search(m[:-1])]
        # A goal may restate the completed expression; only a different left side is a misread.
        if stated and not any(s.startswith(table) or table.startswith(s) for s in stated):
            return True
    truth = {o.id: _normalise(o.true_symbol) for o in trial.objects}
    return any(
        object_id in truth and truth[object_id] != _normalise(symbol)
        for text in texts
        for object_id, symbol in _named_symbols(text)
    )


def _completes_at_equals(
    trial: TrialRecord, pairs: list[tuple[PickAction, PlaceAction | None]]
) -> bool:
    """Whether the plan places a block at the ``=`` (or next to one it placed there): an
    attempted completion, whatever it spells."""
    chain = {o.id for o in trial.objects if o.region == "work_area" and o.true_symbol == "="}
    attempted = False
    for pick, place in pairs:
        if place is not None and place.reference_id in chain:
            attempted = True
            chain.add(pick.target_id)
    return attempted


def _judge_plan(trial: TrialRecord) -> tuple[bool, str | None]:
    """(reasoning correct, failure label if not) for a trial whose planner returned actions."""
    objects = {o.id: o for o in trial.objects}
    pairs = _picks_and_places(trial)
    picked = [objects.get(pick.target_id) for pick, _ in pairs]
    if not trial.solvable:
        if _misidentified(trial):
            return False, "Identification"
        return False, "Result" if _completes_at_equals(trial, pairs) else "Ambiguity"
    if any(o is not None and o.region == "work_area" for o in picked):
        return False, "Pick"
    expected = trial.expected_result or ""
    spelled = "".join(o.true_symbol if o is not None else "?" for o in picked)
    if spelled != expected:
        if _misidentified(trial):
            return False, "Identification"
        return False, "Result" if pairs else "Ambiguity"
    equals = [o.id for o in trial.objects if o.region == "work_area" and o.true_symbol == "="]
    previous: set[int] = set(equals)
    for pick, place in pairs:
        if place is None or place.relative_pos != "right" or place.reference_id not in previous:
            return False, "Place"
        previous = {pick.target_id}
    return True, None


def score(trial: TrialRecord) -> TrialScore:
    def result(success: bool, ok: bool, label: str | None = None) -> TrialScore:
        failure: FailureKind | None = None
        if not success:
            failure = "execution" if ok else "reasoning"
        return TrialScore(trial.trial_id, trial.mode, trial.solvable, success, ok, failure, label)

    moved_nothing = not trial.moved_fixed and _normalise(trial.final_expression) == _normalise(
        trial.expression
    )
    if trial.status is DecisionStatus.REJECTED:
        return result(False, False, "Invalid")
    if trial.status is DecisionStatus.WAITED:
        if not trial.solvable and _waits_with_no_solution(trial):
            return result(moved_nothing, True, None if moved_nothing else "Pick")
        return result(False, False, "Ambiguity")
    if trial.status is DecisionStatus.STALE:
        return result(False, False, "Ambiguity")
    ok, label = _judge_plan(trial)
    if not ok:
        return result(False, False, label)
    expected_final = _normalise(trial.expression + (trial.expected_result or ""))
    if (
        trial.status is DecisionStatus.EXECUTED
        and trial.verified
        and not trial.moved_fixed
        and _normalise(trial.final_expression) == expected_final
    ):
        return result(True, True)
    if trial.moved_fixed:
        return result(False, True, "Pick")
    if trial.execution_error and not trial.verification_failure:
        return result(False, True, "Execution")
    return result(False, True, "Place")


# --- aggregation --------------------------------------------------------------------------


@dataclass
class SubsetSummary:
    """ESR, RSR, the failure breakdown and the cost of one mode on one subset."""

    mode: str
    subset: Literal["solvable", "unsolvable"]
    trials: int = 0
    successes: int = 0
    reasoning_ok: int = 0
    reasoning_failures: int = 0
    execution_failures: int = 0
    labels: Counter[str] = field(default_factory=Counter)
    calls_per_success: list[int] = field(default_factory=list)
    tokens: list[int] = field(default_factory=list)
    latencies_s: list[float] = field(default_factory=list)

    @property
    def esr(self) -> float:
        return self.successes / self.trials if self.trials else math.nan

    @property
    def rsr(self) -> float:
        return self.reasoning_ok / self.trials if self.trials else math.nan

    def calls_mean_sd(self) -> tuple[float, float]:
        calls = self.calls_per_success
        if not calls:
            return math.nan, math.nan
        return statistics.fmean(calls), statistics.pstdev(calls) if len(calls) > 1 else 0.0

    def to_json(self) -> dict[str, object]:
        mean, sd = self.calls_mean_sd()
        return {
            "mode": self.mode,
            "subset": self.subset,
            "trials": self.trials,
            "esr": _finite(self.esr),
            "rsr": _finite(self.rsr),
            "successes": self.successes,
            "reasoning_failures": self.reasoning_failures,
            "execution_failures": self.execution_failures,
            "labels": dict(sorted(self.labels.items())),
            "calls_per_success_mean": _finite(mean),
            "calls_per_success_sd": _finite(sd),
            "tokens_mean": _finite(statistics.fmean(self.tokens)) if self.tokens else None,
            "latency_s_mean": (
                _finite(statistics.fmean(self.latencies_s)) if self.latencies_s else None
            ),
        }


def _finite(value: float) -> float | None:
    return None if math.isnan(value) else round(value, 4)


def summarise(trials: list[TrialRecord]) -> list[SubsetSummary]:
    """One summary per (mode, subset), modes in the order they first appear."""
    summaries: dict[tuple[str, str], SubsetSummary] = {}
    for trial in trials:
        subset: Literal["solvable", "unsolvable"] = "solvable" if trial.solvable else "unsolvable"
        summary = summaries.setdefault((trial.mode, subset), SubsetSummary(trial.mode, subset))
        s = score(trial)
        summary.trials += 1
        summary.successes += s.success
        summary.reasoning_ok += s.reasoning_ok
        if s.failure == "reasoning":
            summary.reasoning_failures += 1
        elif s.failure == "execution":
            summary.execution_failures += 1
        if s.label:
            summary.labels[s.label] += 1
        if s.success:
            summary.calls_per_success.append(trial.planner_calls)
        summary.tokens.append(trial.tokens_in + trial.tokens_out)
        if trial.latency_s is not None:
            summary.latencies_s.append(trial.latency_s)
    order = {"solvable": 0, "unsolvable": 1}
    modes: list[str] = list(dict.fromkeys(t.mode for t in trials))
    return sorted(summaries.values(), key=lambda s: (modes.index(s.mode), order[s.subset]))
