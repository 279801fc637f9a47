"""``assistd eval`` on a small suite: closed-loop trials on the simulator, scored and reported."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner, Result

from assistd.cli import app
from assistd.eval import runner
from assistd.eval.runner import ALWAYS_ON_MAX_QUERIES, is_confident, one_decision_point
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenarios import get_scenario
from assistd.types import Decision, DecisionStatus, PickAction, WaitAction

REPO = Path(__file__).resolve().parents[1]


def test_a_scenario_keeps_only_its_last_human_action() -> None:
    scenario = get_scenario("demo")  # the person moves "3", then "="
    assert len(scenario.actions) == 2
    point = one_decision_point(scenario)
    assert len(point.actions) == 1 and point.actions[0] == scenario.actions[-1]
    # The first action is already done in the trial's starting world.
    assert point.initial_world().read("work_area") == "2+3"
    assert point.final_world().read("work_area") == scenario.final_world().read("work_area")


def eval_demo(out: Path, *argv: str) -> tuple[Result, dict[str, Any]]:
    """``assistd eval`` on the demo suite with the rules planner: the run and its results."""
    config = str(REPO / "configs" / "sim.toml")
    argv = ("--suite", "demo", "--planner", "rules", "--config", config, *argv)
    result = CliRunner().invoke(app, ["eval", *argv, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return result, json.loads((out / "results.json").read_text())


def test_eval_on_the_demo_suite_completes_and_waits(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    # Two trials at once: each in a worker process of its own (the results as one run's).
    _, results = eval_demo(out, "--modes", "proposed", "--concurrency", "2")
    assert [t["record"]["scenario_id"] for t in results["trials"]] == ["demo", "demo-wait"]
    sessions = [json.loads(p.read_text()) for p in sorted(out.glob("trials/*/session.json"))]
    assert len(sessions) == 2
    starts, ends = ([s[k] for s in sessions] for k in ("started_at", "ended_at"))
    assert max(starts) < min(ends), "the two trials did not run at the same time"
    by_id = {t["record"]["scenario_id"]: t for t in results["trials"]}
    solved, waited = by_id["demo"], by_id["demo-wait"]
    assert solved["record"]["status"] == "executed" and solved["score"]["success"]
    assert solved["record"]["final_expression"] == "2+3=5"
    assert waited["record"]["status"] == "waited" and waited["score"]["success"]
    assert waited["record"]["final_expression"] == "4-6="
    summaries = {(s["mode"], s["subset"]): s for s in results["summaries"]}
    assert summaries["proposed", "solvable"]["esr"] == 1.0
    assert summaries["proposed", "unsolvable"]["rsr"] == 1.0
    # One planner query per trial in proposed mode.
    assert summaries["proposed", "solvable"]["calls_per_success_mean"] == 1.0
    report = (out / "report.md").read_text()
    assert "| Proposed | 1.00 \\| 0.95 | 1.00 \\| 1.00 | 1.00 \\| 0.60 | 1.00 \\| 0.60 |" in report
    assert (out / "outcomes.png").stat().st_size > 1000
    assert (out / "trials" / "demo_proposed" / "decisions.jsonl").is_file()


def test_a_confident_decision_acts_or_waits_coded_no_valid_completion() -> None:
    def decision(status: DecisionStatus, *actions: PickAction | WaitAction) -> Decision:
        return Decision(
            event_id="e", mode="always_on", planner="p", planner_calls=1, status=status,
            actions=list(actions),
        )  # fmt: skip

    def waiting(code: str) -> Decision:
        wait = WaitAction.model_validate({"type": "wait", "code": code, "reason": "r"})
        return decision(DecisionStatus.WAITED, wait)

    assert is_confident(decision(DecisionStatus.EXECUTED, PickAction(type="pick", target_id=1)))
    assert is_confident(waiting("no_valid_completion"))
    for code in ("not_finished", "unreadable", "ambiguous", "unsafe", "other"):
        assert not is_confident(waiting(code)), code
    assert not is_confident(decision(DecisionStatus.REJECTED))


def test_always_on_queries_until_its_first_confident_decision(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    started: list[RenderProcess] = []

    class Counted(RenderProcess):
        def _start(self) -> None:
            started.append(self)
            super()._start()

    monkeypatch.setattr(runner, "RenderProcess", Counted)
    out = tmp_path / "eval"
    _, results = eval_demo(out, "--modes", "always_on")
    # The two trials rendered in one process, ended with the evaluation.
    assert len(started) == 1 and not started[0].alive
    by_id = {t["record"]["scenario_id"]: t for t in results["trials"]}
    for scenario_id, trial in by_id.items():
        lines = (out / "trials" / f"{scenario_id}_always_on" / "decisions.jsonl").read_text()
        decisions = [Decision.model_validate_json(line) for line in lines.splitlines()]
        decisions = [d for d in decisions if d.status is not DecisionStatus.EXECUTING]
        confident = [i for i, d in enumerate(decisions) if is_confident(d)]
        # Each query is one decision; the trial stops at the first confident one, or at three.
        expected = confident[0] + 1 if confident else ALWAYS_ON_MAX_QUERIES
        assert len(decisions) == expected, (scenario_id, decisions)
        assert trial["record"]["planner_calls"] == expected
    waited = by_id["demo-wait"]
    assert waited["score"]["success"], waited
    (last,) = waited["record"]["actions"]
    assert last["code"] == "no_valid_completion"
    assert by_id["demo"]["score"]["success"]


def test_eval_without_matplotlib_writes_its_results_and_warns_about_the_figures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A None entry in sys.modules makes `import matplotlib` raise ImportError, exactly as on a
    # machine without the plot extra, although matplotlib is installed here.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    out = tmp_path / "eval"
    result, results = eval_demo(out, "--limit", "1")
    assert [t["record"]["scenario_id"] for t in results["trials"]] == ["demo"]
    assert results["trials"][0]["score"]["success"]
    assert [(s["mode"], s["subset"]) for s in results["summaries"]] == [("proposed", "solvable")]
    assert results["meta"]["suite"] == "demo" and results["meta"]["modes"] == "proposed"
    report = (out / "report.md").read_text()
    assert "| Proposed | 1.00 \\| 0.95 | 1.00 \\| 1.00 | – \\| 0.60 | – \\| 0.60 |" in report
    assert "## Planner calls per successful trial" in report
    assert not list(out.glob("*.png"))
    # The structlog warning (stderr) and the CLI's own line both name the extra to install.
    assert "eval_figures_skipped" in result.stderr
    assert "warning: figures not drawn" in result.stderr
    assert result.stderr.count("pip install 'assistd[plot]'") == 2, result.stderr
    assert f"wrote {out / 'results.json'}, {out / 'report.md'}\n" in result.stdout


def test_eval_refuses_to_mix_its_results_with_an_earlier_run(tmp_path: Path) -> None:
    (tmp_path / "trials" / "old_trial").mkdir(parents=True)
    result = CliRunner().invoke(
        app, ["eval", "--suite", "demo", "--planner", "rules", "--out", str(tmp_path)]
    )
    assert result.exit_code == 2
    assert "already holds the trials of an earlier run" in result.output


@pytest.mark.parametrize("concurrency", [1, 2])
def test_sigterm_stops_the_whole_eval_and_leaves_no_process_behind(
    tmp_path: Path, concurrency: int
) -> None:
    """A real SIGTERM to a real `assistd eval` (in its own session, so that every process it
    starts can be counted afterwards): it stops the trials in progress, starts no other,
    writes no results, says so in one line and exits 143; no worker or renderer is left."""
    out = tmp_path / "eval"
    argv = [sys.executable, "-m", "assistd", "eval", "--suite", "sim40", "--limit", "6"]
    argv += ["--config", str(REPO / "configs" / "sim.toml"), "--out", str(out)]
    argv += ["--concurrency", str(concurrency)]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("trials/*/events.jsonl"))) < concurrency:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr
            time.sleep(0.2)
        time.sleep(3.0)  # the trials are under way (their supervisors take the signal)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "stopped by SIGTERM" in errors[0], stderr
    assert not (out / "results.json").exists()
    assert len(list(out.glob("trials/*"))) == concurrency, "a trial started after the signal"
    deadline = time.monotonic() + 10
    while _group_alive(proc.pid):
        assert time.monotonic() < deadline, "a process of the eval outlived it"
        time.sleep(0.2)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True
