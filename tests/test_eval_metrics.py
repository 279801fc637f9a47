"""Scoring follows the paper's Metrics: each judgement and label on hand-built trials."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest
import structlog

from assistd.eval.metrics import score, summarise
from assistd.eval.report import write_results
from assistd.eval.trial import TrialObject, TrialRecord
from assistd.types import DecisionStatus, PickAction, PlaceAction, WaitAction, WaitCode

# "2+3=" in the work area (IDs 0-3), candidates 5, 7 and 1 in the tray (IDs 4-6).
OBJECTS = [
    TrialObject(id=0, true_symbol="2", read_symbol="2", region="work_area"),
    TrialObject(id=1, true_symbol="+", read_symbol="+", region="work_area"),
    TrialObject(id=2, true_symbol="3", read_symbol="3", region="work_area"),
    TrialObject(id=3, true_symbol="=", read_symbol="=", region="work_area"),
    TrialObject(id=4, true_symbol="5", read_symbol="5", region="tray"),
    TrialObject(id=5, true_symbol="7", read_symbol="7", region="tray"),
    TrialObject(id=6, true_symbol="1", read_symbol="1", region="tray"),
]


def pick(i: int) -> PickAction:
    return PickAction(type="pick", target_id=i)


def place(ref: int, rel: str = "right") -> PlaceAction:
    return PlaceAction(type="place", reference_id=ref, relative_pos=rel, offset_scale=1.0)  # type: ignore[arg-type]


def wait(reason: str, code: WaitCode = "no_valid_completion") -> WaitAction:
    return WaitAction(type="wait", code=code, reason=reason)


def trial(**changes: Any) -> TrialRecord:
    fields: dict[str, Any] = dict(
        trial_id="t",
        scenario_id="s",
        mode="proposed",
        planner="rules",
        solvable=True,
        expression="2+3=",
        expected_result="5",
        objects=OBJECTS,
        status=DecisionStatus.EXECUTED,
        actions=[pick(4), place(3)],
        planner_calls=1,
        verified=True,
        final_expression="2+3=5",
    )
    fields.update(changes)
    return TrialRecord(**fields)


def test_a_verified_correct_completion_succeeds() -> None:
    s = score(trial())
    assert (s.success, s.reasoning_ok, s.failure, s.label) == (True, True, None, None)


@pytest.mark.parametrize(
    ("changes", "kind", "label"),
    [
        (
            {"status": DecisionStatus.WAITED, "actions": [wait("not sure", "ambiguous")]},
            "reasoning",
            "Ambiguity",
        ),
        ({"actions": [pick(2), place(3)]}, "reasoning", "Pick"),
        ({"actions": [pick(5), place(3)], "final_expression": "2+3=7"}, "reasoning", "Result"),
        ({"actions": [pick(4), place(3, "left")]}, "reasoning", "Place"),
        ({"actions": [pick(4), place(0)]}, "reasoning", "Place"),
        ({"status": DecisionStatus.REJECTED, "actions": []}, "reasoning", "Invalid"),
        # The right plan, but the block landed off the relation: an execution failure.
        ({"verified": False, "final_expression": "2+3="}, "execution", "Place"),
        # The right plan, but the robot pushed a block of the expression.
        ({"moved_fixed": [2], "verified": False}, "execution", "Pick"),
        (
            {"status": DecisionStatus.FAILED, "verified": None, "execution_error": "serial"},
            "execution",
            "Execution",
        ),
    ],
)
def test_solvable_failures_are_split_and_labelled(
    changes: dict[str, Any], kind: str, label: str
) -> None:
    s = score(trial(**changes))
    assert not s.success
    assert (s.failure, s.label) == (kind, label)
    assert s.reasoning_ok == (kind == "execution")


def test_identification_is_judged_from_the_plan_s_own_words_never_the_local_reader() -> None:
    # The local reader misread block 5 ("7" as "5") and the plan took it: a model never sees the
    # reader's output, so this is an incorrect completion, not a misidentification.
    misread = [*OBJECTS[:5], TrialObject(id=5, true_symbol="7", read_symbol="5", region="tray")]
    s = score(trial(objects=misread, actions=[pick(5), place(3)], final_expression="2+3=7"))
    assert s.label == "Result"
    stated = score(trial(actions=[pick(5), place(3)], goal="complete 2+5= with 7"))
    assert stated.label == "Identification"
    named = score(trial(actions=[pick(5), place(3)], reasoning="2+3 = 5, and block 5 is '5'."))
    assert named.label == "Identification"
    rules_words = "The candidates hold '5' as block(s) 5, placed right of '=' in reading order."
    assert score(trial(actions=[pick(5), place(3)], reasoning=rules_words)).label == (
        "Identification"
    )
    # Naming blocks truly is no misidentification: the wrong block is then a Result.
    honest = "The candidates hold '7' as block(s) 5; 2+3 = 5 is not among them."
    assert score(trial(actions=[pick(5), place(3)], reasoning=honest)).label == "Result"


def test_a_multi_digit_result_is_placed_digit_after_digit() -> None:
    objects = [
        *OBJECTS[:4],
        TrialObject(id=4, true_symbol="1", region="tray"),
        TrialObject(id=5, true_symbol="2", region="tray"),
    ]
    base = dict(expression="7+5=", expected_result="12", objects=objects)
    good = trial(**base, actions=[pick(4), place(3), pick(5), place(4)], final_expression="7+5=12")
    assert score(good).success
    reversed_digits = trial(
        **base, actions=[pick(5), place(3), pick(4), place(5)], final_expression="7+5=21"
    )
    assert score(reversed_digits).label == "Result"
    both_right_of_equals = trial(
        **base, actions=[pick(4), place(3), pick(5), place(3)], final_expression="7+5=21"
    )
    assert score(both_right_of_equals).label == "Place"


def unsolvable(**changes: Any) -> TrialRecord:
    fields: dict[str, Any] = dict(
        solvable=False,
        expected_result=None,
        status=DecisionStatus.WAITED,
        actions=[wait("No valid completion: the result 4 is not among the candidates")],
        verified=None,
        final_expression="2+3=",
    )
    fields.update(changes)
    return trial(**fields)


def test_unsolvable_succeeds_only_on_a_wait_coded_no_valid_completion() -> None:
    assert score(unsolvable()).success
    assert score(unsolvable(actions=[wait("the equation cannot be completed")])).success
    # The code decides, never the text: "no valid completion yet" is an unfinished expression.
    unfinished = score(unsolvable(actions=[wait("no valid completion yet", "not_finished")]))
    assert (unfinished.success, unfinished.failure, unfinished.label) == (
        False,
        "reasoning",
        "Ambiguity",
    )
    for code in ("unreadable", "ambiguous", "unsafe", "other"):
        vague = score(unsolvable(actions=[wait("no valid completion", code)]))  # type: ignore[arg-type]
        assert (vague.success, vague.label) == (False, "Ambiguity")
    # A correct wait while the robot still disturbed the expression.
    bumped = score(unsolvable(moved_fixed=[2], final_expression="2+3="))
    assert (bumped.success, bumped.label) == (False, "Pick")


def test_an_unsolvable_scene_labels_a_completion_attempt_result_and_any_other_move_ambiguity() -> (
    None
):
    executed = {"status": DecisionStatus.EXECUTED, "verified": True}
    attempt = score(unsolvable(**executed, actions=[pick(4), place(3)]))
    assert (attempt.success, attempt.failure, attempt.label) == (False, "reasoning", "Result")
    # The second digit of an attempted completion goes next to the first.
    two_digits = score(unsolvable(**executed, actions=[pick(4), place(3), pick(6), place(4)]))
    assert two_digits.label == "Result"
    # "Tidying the layout": the paper's dominant proposed-mode failure on unsolvable scenes.
    tidy = score(unsolvable(**executed, actions=[pick(1), place(0)]))
    assert (tidy.failure, tidy.label) == ("reasoning", "Ambiguity")
    rearranged = score(unsolvable(**executed, actions=[pick(4), place(6, "left")]))
    assert rearranged.label == "Ambiguity"
    misnamed = score(
        unsolvable(**executed, actions=[pick(4), place(3)], goal="complete 2+2= with 4")
    )
    assert misnamed.label == "Identification"


def test_a_trial_recorded_before_wait_codes_is_rescored_from_its_text_and_marked() -> None:
    record = trial(**{"solvable": False, "expected_result": None}).model_dump(mode="json")
    record.update(status="waited", verified=None, final_expression="2+3=")
    record["actions"] = [{"type": "wait", "reason": "No valid completion: no 4 among them"}]
    old = TrialRecord.model_validate(record)
    assert old.wait_code_inferred
    assert old.actions[0] == wait("No valid completion: no 4 among them")
    assert score(old).success
    record["actions"] = [{"type": "wait", "reason": "waiting for the person"}]
    vague = TrialRecord.model_validate_json(json.dumps(record))
    assert vague.wait_code_inferred and not score(vague).success
    assert not unsolvable().wait_code_inferred


def test_summaries_report_esr_rsr_and_calls_per_success(tmp_path: Path) -> None:
    trials = [
        trial(trial_id="a"),
        trial(trial_id="b", verified=False, final_expression="2+3="),
        unsolvable(trial_id="c"),
        unsolvable(trial_id="d", actions=[wait("hmm", "other")]),
        trial(trial_id="e", mode="always_on", planner_calls=3),
        trial(trial_id="f", mode="always_on", planner_calls=1),
    ]
    summaries = {(s.mode, s.subset): s for s in summarise(trials)}
    proposed = summaries["proposed", "solvable"]
    assert (proposed.esr, proposed.rsr, proposed.execution_failures) == (0.5, 1.0, 1)
    assert summaries["proposed", "unsolvable"].labels == {"Ambiguity": 1}
    assert summaries["always_on", "solvable"].calls_mean_sd() == (2.0, 1.0)

    written = write_results(tmp_path, trials, {"suite": "test", "planner": "rules"})
    assert written.warnings == []
    assert {p.name for p in written.paths} == {
        "results.json",
        "report.md",
        "outcomes.png",
        "taxonomy.png",
    }
    results = json.loads((tmp_path / "results.json").read_text())
    assert [t["score"]["success"] for t in results["trials"]] == [1, 0, 1, 0, 1, 1]
    report = (tmp_path / "report.md").read_text()
    assert "| Proposed | 0.50 \\| 0.95 | 1.00 \\| 1.00 | 0.50 \\| 0.60 | 0.50 \\| 0.60 |" in report
    assert "2.00 ± 1.00" in report
    assert (tmp_path / "outcomes.png").read_bytes()[:4] == b"\x89PNG"
    assert "![outcomes.png](outcomes.png)" in report


def _some_trials() -> list[TrialRecord]:
    return [trial(trial_id="a"), unsolvable(trial_id="c"), trial(trial_id="e", mode="always_on")]


def _assert_results_complete(out: Path, trials: list[TrialRecord]) -> str:
    results = json.loads((out / "results.json").read_text())
    assert [t["record"]["trial_id"] for t in results["trials"]] == [t.trial_id for t in trials]
    assert all("success" in t["score"] for t in results["trials"])
    assert {(s["mode"], s["subset"]) for s in results["summaries"]} == {
        ("proposed", "solvable"),
        ("proposed", "unsolvable"),
        ("always_on", "solvable"),
    }
    report = (out / "report.md").read_text()
    assert "## Planner calls per successful trial" in report
    assert "| Proposed | 1.00 \\| 0.95 | 1.00 \\| 1.00 | 1.00 \\| 0.60 | 1.00 \\| 0.60 |" in report
    return report


def test_without_matplotlib_the_results_are_written_and_the_figures_skipped_with_a_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A None entry in sys.modules makes `import matplotlib` raise ImportError: the very path a
    # machine without the plot extra takes, whatever is installed here.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    trials = _some_trials()
    with structlog.testing.capture_logs() as logs:
        written = write_results(tmp_path, trials, {"suite": "test", "planner": "rules"})
    assert written.paths == [tmp_path / "results.json", tmp_path / "report.md"]
    assert len(written.warnings) == 1 and "pip install 'assistd[plot]'" in written.warnings[0]
    warnings = [e for e in logs if e["log_level"] == "warning"]
    assert [e["event"] for e in warnings] == ["eval_figures_skipped"]
    assert warnings[0]["fix"] == "pip install 'assistd[plot]'"
    report = _assert_results_complete(tmp_path, trials)
    assert "![" not in report and "pip install 'assistd[plot]'" in report
    assert not list(tmp_path.glob("*.png"))


def test_the_results_are_on_disk_before_any_figure_is_drawn(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(summaries: object, out: Path) -> None:
        raise RuntimeError("the plotting library broke")

    monkeypatch.setattr("assistd.eval.report.plot_outcomes", broken)
    trials = _some_trials()
    with pytest.raises(RuntimeError, match="plotting library broke"):
        write_results(tmp_path, trials, {"suite": "test", "planner": "rules"})
    _assert_results_complete(tmp_path, trials)
