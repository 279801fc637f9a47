"""Re-planning after a failed execution (the paper's "failures trigger re-planning", §III-B).

In the simulator the "5" slips out of the gripper on the first grasp
(:attr:`assistd.sim.world.World.slips`, a scripted fault of the simulated world): the gripper
closes on nothing, the pick fails and the arm recovers; the planner is then asked again on a
fresh I⁺ (after the recovery) with what was tried and what verification saw, and its second
answer is validated, executed, verified and recorded beside the first. The model is a real
HTTP server on 127.0.0.1 (tests.fake_vlm).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from assistd.config import PlannerConfig, load_config
from assistd.eval.metrics import score
from assistd.eval.runner import EvalSettings, run_eval
from assistd.loop.pipeline import Pipeline
from assistd.session.event_dir import read_event_dir
from assistd.session.reader import SessionReader
from assistd.sources.sim import SimSource
from assistd.types import DecisionStatus, Trigger
from tests.fake_vlm import API_KEY, FakeVLM, completion, pick_place, plan_json
from tests.loop_helpers import openai_planner, run_loop, until, write_loop_config

REPO = Path(__file__).resolve().parents[1]
PERSON_WAIT_S = 90.0
"""The person's pause after ev0002 covers both robot phases (then the scene cuts)."""


async def slip_the_first_grasp(pipeline: Pipeline) -> None:
    source = pipeline.source
    assert isinstance(source, SimSource)
    await until(lambda: source._scene is not None, "the simulated scene")
    with source.scene.lock:
        source.scene.world.slips = 1


async def test_a_block_that_slips_is_planned_again_and_the_re_plan_completes_the_task(
    tmp_path: Path,
) -> None:
    config = write_loop_config(
        tmp_path, planner='kind = "rules"\nreplan_on_failure = 1', person_wait_s=PERSON_WAIT_S
    )
    pipeline, code = await run_loop(
        config, tmp_path / "s", max_events=2, inject=slip_the_first_grasp
    )
    assert code == 0
    decisions = {d.event_id: d for d in SessionReader(tmp_path / "s").decisions()}
    first, again = decisions["ev0002"], decisions["ev0002-r1"]
    assert first.status is DecisionStatus.FAILED and first.replan_of is None
    assert first.verification is not None and first.verification.failure == "Grasp"
    assert again.replan_of == "ev0002" and again.status is DecisionStatus.EXECUTED
    assert again.verification is not None and again.verification.verified
    with pipeline.source.scene.lock:  # type: ignore[attr-defined]
        assert pipeline.source.scene.world.read("work_area") == "2+3=5"  # type: ignore[attr-defined]
    # The re-plan has its own event folder: I⁺ after the failure, its own object map and plan.
    folder = tmp_path / "s" / "events" / "ev0002-r1"
    event = json.loads((folder / "event.json").read_text())
    assert event["trigger"] == Trigger.REPLAN.value
    assert (folder / "plan.json").is_file()
    # What it was told is in the folder too: `assistd plan` on it asks the same question.
    failed = read_event_dir(folder).payload.failed
    assert failed is not None and failed.event_id == "ev0002"
    assert failed.outcome.failure == "Grasp" and failed.plan.actions == first.actions


async def test_a_model_is_told_what_failed_and_its_re_plan_is_executed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    wait = {"type": "wait", "code": "not_finished", "reason": "the person is still building"}
    # The demo's map: "4" is the candidate 5, "5" is "=" (the IDs of the rules planner's plan).
    replies = [
        completion(plan_json([wait])),
        completion(plan_json(pick_place(4, 5))),
        completion(plan_json(pick_place(4, 5))),
    ]
    with FakeVLM(replies) as vlm:
        planner = openai_planner(vlm.base_url, read_timeout_s=5.0) + "\nreplan_on_failure = 1"
        config = write_loop_config(tmp_path, planner=planner, person_wait_s=PERSON_WAIT_S)
        _, code = await run_loop(config, tmp_path / "s", max_events=2, inject=slip_the_first_grasp)
        received = [r.body for r in vlm.received]
    assert code == 0
    assert len(received) == 3
    first_text = json.dumps(received[1])
    replan_text = json.dumps(received[2])
    assert "second attempt" not in first_text
    assert "second attempt" in replan_text and "Grasp" in replan_text
    assert '\\"target_id\\": 4' in replan_text  # the executed actions are quoted back
    decisions = {d.event_id: d for d in SessionReader(tmp_path / "s").decisions()}
    assert decisions["ev0002"].status is DecisionStatus.FAILED
    again = decisions["ev0002-r1"]
    assert again.replan_of == "ev0002" and again.planner_calls == 1
    assert again.status is DecisionStatus.EXECUTED, again


async def test_eval_counts_the_re_plan_s_query_and_scores_its_outcome(tmp_path: Path) -> None:
    base = load_config(REPO / "configs" / "sim.toml")
    rules = PlannerConfig.model_validate({**base.planner.model_dump(), "kind": "rules"})
    config = base.model_copy(update={"planner": rules})
    settings = EvalSettings(suite="demo", modes=("proposed",), limit=1, slips=1)
    (trial,) = await run_eval(config, settings, tmp_path / "eval", progress=lambda line: None)
    assert trial.scenario_id == "demo"
    # The first plan failed (the "5" slipped); the re-plan's query is counted, and its
    # executed, verified completion is what is scored.
    assert trial.planner_calls == 2
    assert trial.status is DecisionStatus.EXECUTED and trial.verified
    assert score(trial).success
