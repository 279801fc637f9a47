"""The assist memory: what the robot did, what the person undid, and not serving it again.

Unit tests drive :class:`~assistd.session.assist_memory.AssistMemory` and the loop's
:class:`~assistd.loop.assist_recall.AssistRecall` on the simulator's ground truth (the demo's
"2+3=" with the "5" in the tray, placed where the grounded plan puts it, then carried back).
Two closed-loop runs on the simulator have a scripted person undo the robot's "5"
(:func:`~assistd.sim.human_undo.undo_robot_placements`, injected after the robot phase):
the rules planner, and a model behind the real HTTP test server that is told the history and
proposes the same move anyway; both end in a wait coded ``undone``.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import weakref
from pathlib import Path
from typing import Any

import pytest
from structlog.testing import capture_logs

from assistd.config import Config, load_config
from assistd.config.sections import MemoryConfig
from assistd.events.monitor import Phase
from assistd.execution.grounding import Grounder
from assistd.geometry.calibration import Calibration, load_default
from assistd.loop.assist_recall import AssistRecall
from assistd.loop.pipeline import Pipeline
from assistd.plan_event import plan_recorded
from assistd.planning.base import PlannerPayload, PlanRequest
from assistd.planning.history import AssistEntry, AssistHistory
from assistd.planning.prompts import PromptSet
from assistd.planning.rules import RulesPlanner
from assistd.session.assist_memory import AssistMemory, DecisionRecord, Placement, Seen
from assistd.session.event_dir import read_event_dir, write_event_dir
from assistd.session.reader import SessionReader
from assistd.sim.human import HumanStyle
from assistd.sim.human_undo import undo_moves, undo_robot_placements
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.world import Pose2D, World
from assistd.sources.sim import SimSource
from assistd.types import (
    Decision,
    DecisionStatus,
    ObjectMap,
    Outcome,
    PickAction,
    Plan,
    WaitAction,
)
from tests.fake_vlm import (
    API_KEY,
    FakeVLM,
    Reply,
    completion,
    make_request,
    pick_place,
    plan_json,
    plan_once,
)
from tests.loop_helpers import openai_planner, run_loop, until, write_loop_config
from tests.test_planning_rules import object_map_of

REPO = Path(__file__).resolve().parents[1]


def assist(event_id: str = "ev0002", expression: str = "2+3=", *symbols: str) -> DecisionRecord:
    placed = tuple(
        Placement(10 + i, s, (150.0 + 40 * i, -68.0), "right", "=")
        for i, s in enumerate(symbols or ("5",))
    )
    return DecisionRecord(event_id, "executed", True, expression, "complete", None, None, placed)


def wait(event_id: str, expression: str = "2+3=") -> DecisionRecord:
    return DecisionRecord(event_id, "waited", expression=expression, wait_code="not_finished")


# --- the memory itself ----------------------------------------------------------------------


def test_an_undo_is_recognised_blocks_the_same_symbol_and_the_change_releases_it(
    tmp_path: Path,
) -> None:
    memory = AssistMemory(MemoryConfig(), tmp_path / "memory.jsonl")
    memory.record_decision(assist())
    # The "5" stands where it was put: the assist stands.
    assert memory.observe("ev0003", "2+3=5", [Seen("5", 151.0, -66.0)]) == []
    # The row reads as before the robot, and no "5" lies near its target: undone.
    with capture_logs() as logs:
        (undone,) = memory.observe("ev0004", "2+3=", [Seen("5", 60.0, 120.0)])
    assert undone["kind"] == "undone" and undone["event_id"] == "ev0004"
    assert undone["assist_event_id"] == "ev0002" and undone["symbols"] == ["5"]
    assert any(
        e["event"] == "assist undone by the person" and e["event_id"] == "ev0004" for e in logs
    )
    history = memory.history("2+3=")
    (blocked,) = history.blocked
    assert blocked.symbols == ("5",) and blocked.expression == "2+3="
    text = history.text()
    assert "took the robot's '5' away again" in text and "Do not place '5'" in text
    # Another expression: no block for it, and the change releases the one in force.
    (released,) = memory.observe("ev0005", "4-6=", [])
    assert released["kind"] == "released" and not memory.blocked
    assert memory.history("2+3=").blocked == ()
    kinds = [
        json.loads(line)["kind"] for line in (tmp_path / "memory.jsonl").read_text().splitlines()
    ]
    assert kinds == ["decision", "undone", "released"]


def test_a_work_area_that_moved_on_closes_the_watch(tmp_path: Path) -> None:
    memory = AssistMemory(MemoryConfig())
    memory.record_decision(assist())
    (closed,) = memory.observe("ev0003", "", [])  # the person cleared the table
    assert closed["kind"] == "closed" and memory.watched == []
    # The same expression later (the next round of the task) is not an undo.
    assert memory.observe("ev0009", "2+3=", []) == []
    # A block still at its target, while the row reads otherwise, is a misread, not an undo.
    memory.record_decision(assist("ev0010"))
    assert memory.observe("ev0011", "2+3=", [Seen(None, 149.0, -69.0)]) == []
    assert memory.watched == ["ev0010"]


def test_a_partial_undo_of_a_two_digit_result_blocks_the_digit_taken_back() -> None:
    memory = AssistMemory(MemoryConfig())
    memory.record_decision(assist("ev0002", "9+1=", "1", "0"))
    (undone,) = memory.observe("ev0003", "9+1=1", [Seen("1", 150.0, -68.0)])
    assert undone["symbols"] == ["0"] and undone["expression"] == "9+1=1"
    assert [b.symbols for b in memory.history("9+1=1").blocked] == [("0",)]


def test_allow_records_the_undo_but_blocks_nothing() -> None:
    memory = AssistMemory(MemoryConfig(after_undo="allow"))
    memory.record_decision(assist())
    (undone,) = memory.observe("ev0003", "2+3=", [])
    assert undone["blocks"] is False
    history = memory.history("2+3=")
    assert history.blocked == () and "took the robot's '5' away" in history.text()


def test_the_memory_is_bounded_to_max_entries_on_disk_too(tmp_path: Path) -> None:
    path = tmp_path / "memory.jsonl"
    memory = AssistMemory(MemoryConfig(max_entries=5), path)
    for n in range(23):
        memory.record_decision(wait(f"ev{n:04d}"))
    assert [r["event_id"] for r in memory.records] == [f"ev{n:04d}" for n in range(18, 23)]
    assert len(path.read_text().splitlines()) <= 10  # compacted past twice max_entries
    again = AssistMemory(MemoryConfig(max_entries=5), path)
    assert [r["event_id"] for r in again.records] == [f"ev{n:04d}" for n in range(18, 23)]
    assert len(path.read_text().splitlines()) == 5


def test_the_memory_is_restored_from_the_session_directory(tmp_path: Path) -> None:
    memory = AssistMemory.for_session(MemoryConfig(), tmp_path)
    memory.record_decision(assist())
    memory.observe("ev0003", "2+3=", [])
    # The daemon starts again on the same session directory: the block is still in force.
    restored = AssistMemory.for_session(MemoryConfig(), tmp_path)
    assert restored.records == memory.records
    (blocked,) = restored.history("2+3=").blocked
    assert blocked.event_id == "ev0003" and blocked.assist_event_id == "ev0002"
    restored.observe("ev0004", "2+4=", [])  # the expression changed: released, and on disk
    assert AssistMemory.for_session(MemoryConfig(), tmp_path).blocked == []
    # A watch survives a restart too.
    memory = AssistMemory.for_session(MemoryConfig(), tmp_path / "other")
    (tmp_path / "other").mkdir()
    memory.record_decision(assist("ev0007"))
    assert AssistMemory.for_session(MemoryConfig(), tmp_path / "other").watched == ["ev0007"]


def test_a_garbled_line_is_skipped_with_one_warning(tmp_path: Path) -> None:
    path = tmp_path / "memory.jsonl"
    memory = AssistMemory(MemoryConfig(), path)
    memory.record_decision(assist())
    memory.observe("ev0003", "2+3=", [])
    lines = path.read_text().splitlines()
    path.write_text(
        lines[0] + "\n" + '{"kind": "undone", "event_id": 3, "sym' + "\n" + lines[1] + "\n"
    )
    with capture_logs() as logs:
        restored = AssistMemory(MemoryConfig(), path)
    warnings = [e for e in logs if e["log_level"] == "warning"]
    assert len(warnings) == 1, warnings
    assert warnings[0]["line"] == 2 and warnings[0]["path"] == str(path)
    assert restored.skipped == 1 and len(restored.records) == 2
    assert restored.history("2+3=").blocked  # the lines around it were read
    # A line torn by a crash (no newline): the next record starts a line of its own.
    path.write_text(path.read_text() + '{"kind": "decis')
    torn = AssistMemory(MemoryConfig(), path)
    torn.record_decision(wait("ev0004"))
    assert json.loads(path.read_text().splitlines()[-1])["event_id"] == "ev0004"


def test_the_history_text_is_bounded() -> None:
    entries = tuple(
        AssistEntry("assist", f"ev{n:04d}", "12*34+56*78=" * 3, ("9", "9"), True, "executed")
        for n in range(40)
    )
    blocked = (AssistEntry("undone", "ev0041", "2+3=", ("5",), assist_event_id="ev0040"),)
    history = AssistHistory(entries, "2+3=", blocked, max_chars=400)
    text = history.text()
    assert len(text) <= 400
    assert "Do not place '5'" in text and "ev0039" in text  # the rule and the newest line
    assert "ev0000" not in text
    assert AssistHistory().text() == ""
    assert AssistHistory.from_json(history.as_json()) == history


def test_the_memory_section_of_the_config() -> None:
    config = Config.model_validate({"memory": {"after_undo": "allow", "max_entries": 10}})
    assert config.memory.after_undo == "allow" and config.memory.history_in_request
    for bad in ({"after_undo": "never"}, {"max_entries": 0}, {"remember": True}):
        with pytest.raises(ValueError):
            Config.model_validate({"memory": bad})
    off = Config.model_validate({"memory": {"enabled": False}})
    assert AssistRecall.from_config(off, load_default(), None) is None


# --- planners and the policy ------------------------------------------------------------


def blocked_history(expression: str = "2+3=") -> AssistHistory:
    undone = AssistEntry("undone", "ev0003", expression, ("5",), assist_event_id="ev0002")
    return AssistHistory((undone,), expression, (undone,))


async def test_the_rules_planner_waits_instead_of_repeating_an_undone_assist(
    cal: Calibration,
) -> None:
    world = get_scenario("demo").final_world()
    objects = object_map_of(world, cal)
    planner = RulesPlanner(cal)
    request = make_request(object_map=objects)
    acted = await planner.plan(request)
    assert acted.outcome == "act"
    with_history = PlanRequest(
        request.event,
        request.mode,
        PlannerPayload(request.payload.images, request.payload.objects, history=blocked_history()),
    )
    result = await planner.plan(with_history)
    assert result.plan is not None
    (action,) = result.plan.actions
    assert isinstance(action, WaitAction) and action.code == "undone"
    assert "undid placing '5' for '2+3='" in action.reason
    # Another expression than the one the person undid it for: the block does not hold.
    elsewhere = blocked_history("2+4=").blocked
    other = PlannerPayload((), (), history=AssistHistory(elsewhere, "2+3=", elsewhere))
    assert (await planner.plan(PlanRequest(request.event, "proposed", other))).outcome == "act"


async def test_a_model_is_told_the_history_and_cannot_repeat_the_undone_assist(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    request = make_request()  # number_scene: "5" is ID 5, "=" ID 3
    payload = PlannerPayload(
        request.payload.images, request.payload.objects, history=blocked_history()
    )
    request = PlanRequest(request.event, request.mode, payload)
    with FakeVLM([completion(plan_json(pick_place(5, 3)))]) as vlm:
        result = await plan_once(vlm.planner_config(max_retries=0), request, key=None)
        (received,) = vlm.received
    text = json.dumps(received.body)
    assert "took the robot's '5' away again" in text and "Do not place '5'" in text
    assert result.plan is not None and result.outcome == "wait"
    (action,) = result.plan.actions
    assert isinstance(action, WaitAction) and action.code == "undone"
    refused = result.response_record["undo_policy"]["refused_plan"]
    assert refused["actions"][0] == {"type": "pick", "target_id": 5}
    assert result.raw_answer is not None and "target_id" in result.raw_answer
    # history_in_request = false: not told, still held to the policy.
    quiet = AssistHistory(blocked_history().entries, "2+3=", blocked_history().blocked, False)
    messages = PromptSet.load().messages(
        "proposed", [], [], history=quiet.text() if quiet.tell_model else ""
    )
    assert "Memory of this session" not in json.dumps(messages)


def test_the_event_folder_records_the_history_and_old_folders_read(tmp_path: Path) -> None:
    request = make_request()
    payload = PlannerPayload(
        request.payload.images, request.payload.objects, history=blocked_history()
    )
    folder = write_event_dir(tmp_path / "ev0004", request.event, payload)
    assert read_event_dir(folder).payload.history == blocked_history()
    meta = json.loads((folder / "event.json").read_text())
    del meta["assist_history"]  # a folder written before the memory
    (folder / "event.json").write_text(json.dumps(meta))
    assert read_event_dir(folder).payload.history is None


# --- the loop's recall, on the simulator's truth ------------------------------------------


def decision_for(event_id: str, plan: Plan, status: DecisionStatus) -> Decision:
    return Decision(
        event_id=event_id,
        mode="proposed",
        planner="rules",
        planner_calls=0,
        status=status,
        goal=plan.goal,
        actions=list(plan.actions),
        verification=Outcome(verified=True, attempts=1),
    )


def snapshot_for(event_id: str, objects: ObjectMap) -> PlanRequest:
    return make_request(object_map=objects, event_id=event_id)


def test_recall_places_the_assist_in_the_base_frame_and_sees_it_undone(
    tmp_path: Path, cal: Calibration
) -> None:
    """ev0002 "2+3=" → the rules plan moves the "5" (where grounding puts it) → ev0003 it
    stands → ev0004 the person carried it back to the tray: undone, the rules planner waits."""
    config = Config()
    grounder = Grounder.from_config(config, calibration=cal, intrinsics=cal.resolve_intrinsics())
    recall = AssistRecall(
        AssistMemory.for_session(config.memory, tmp_path),
        cal,
        ground=lambda plan, objects, k: grounder.ground(plan, objects),
    )
    scenario = get_scenario("demo")
    world: World = scenario.final_world()
    rules = RulesPlanner(cal)
    ev2 = snapshot_for("ev0002", object_map_of(world, cal))
    assert recall.history(ev2.event.snapshot, ev2.event.object_map) == AssistHistory(
        expression="2+3="
    )
    plan = rules.decide(ev2.event.object_map)
    recall.decided(decision_for("ev0002", plan, DecisionStatus.EXECUTED))  # no loop: now
    (record,) = recall.memory.records
    (placed,) = record["placed"]
    assert placed["symbol"] == "5" and placed["relation"] == "right" and placed["reference"] == "="
    x_mm, y_mm = placed["target_mm"]
    pick = plan.actions[0]
    assert isinstance(pick, PickAction)
    block = world.block(pick.target_id)
    world.move_block(block.id, Pose2D(x_mm / 1000.0, y_mm / 1000.0, block.yaw))
    assert world.read() == "2+3=5"
    ev3 = snapshot_for("ev0003", object_map_of(world, cal))
    history = recall.history(ev3.event.snapshot, ev3.event.object_map)
    assert history is not None and history.blocked == () and history.expression == "2+3=5"
    assert "the robot placed '5' right of '=' to complete '2+3='" in history.text()
    # The person carries it back.
    (move,) = undo_moves(scenario, world)
    world.move_block(move.block_id, move.target)
    ev4 = snapshot_for("ev0004", object_map_of(world, cal))
    history = recall.history(ev4.event.snapshot, ev4.event.object_map)
    assert history is not None and [b.symbols for b in history.blocked] == [("5",)]
    decided = rules._decide_checked(
        PlanRequest(ev4.event, "proposed", PlannerPayload((), (), history=history))
    )[0]
    (action,) = decided.actions
    assert isinstance(action, WaitAction) and action.code == "undone"
    recall.decided(decision_for("ev0004", decided, DecisionStatus.WAITED))
    kinds = [
        json.loads(line)["kind"] for line in (tmp_path / "memory.jsonl").read_text().splitlines()
    ]
    assert kinds == ["decision", "undone", "decision"]


def test_the_recall_keeps_an_events_masks_only_until_its_decision_is_recorded(
    tmp_path: Path, cal: Calibration
) -> None:
    """Each event's map holds every object's full-size mask (~3 MB): a soak of the daemon grew
    by tens of MB while the recall kept 16 of them after their decisions."""
    recall = AssistRecall(AssistMemory.for_session(Config().memory, tmp_path), cal)
    world = get_scenario("demo").final_world()
    nothing = WaitAction(type="wait", code="no_valid_completion", reason="no valid completion")
    wait = Plan(reasoning="", goal="", actions=[nothing])

    def event_masks(event_id: str, *, decide: bool) -> list[weakref.ref[Any]]:
        request = snapshot_for(event_id, object_map_of(world, cal))
        recall.history(request.event.snapshot, request.event.object_map)
        masks = [weakref.ref(o.mask) for o in request.event.object_map.objects.values()]
        if decide:
            recall.decided(decision_for(event_id, wait, DecisionStatus.WAITED))  # no loop: now
        return masks

    decided = event_masks("ev0001", decide=True)
    undecided = [event_masks(f"ev{n:04d}", decide=False) for n in range(2, 12)]
    gc.collect()
    assert decided and all(ref() is None for ref in decided)
    alive = [any(ref() is not None for ref in masks) for masks in undecided]
    assert alive == [False] * 6 + [True] * 4  # the newest few, whose decisions may yet come
    assert [r["event_id"] for r in recall.memory.records] == ["ev0001"]


def test_the_scripted_person_carries_the_robots_block_back(cal: Calibration) -> None:
    scenario = get_scenario("demo")
    style = dataclasses.replace(HumanStyle(), tail_s=6.0)
    scene = SimScene(scenario, fps=10, scale=0.25, style=style, calibration=cal)
    last_move = scene.actions()[-1]
    k = 0
    while scene.time(k) < last_move.end_t + 0.5:
        scene.render(k)
        k += 1
    assert undo_robot_placements(scene) == []  # the robot placed nothing: nothing to undo
    five = next(b for b in scenario.blocks if b.symbol == "5")
    with scene.lock:  # the arm's placement, as the firmware's world hooks would leave it
        scene.world.move_block(five.id, scenario.result_slots[0])
    assert scene.world.read() == "2+3=5"
    assert undo_robot_placements(scene) == [five.id]
    (reaction,) = [a for a in scene.actions() if a.start_t > last_move.end_t]
    with pytest.raises(ValueError, match="busy"):
        while scene.time(k) < reaction.grasp_t + 0.1:  # type: ignore[operator]
            scene.render(k)
            k += 1
        scene.perform(undo_moves(scenario, scene.world))
    hand = 0
    while scene.time(k) < reaction.end_t + 0.2:
        scene.render(k)
        hand += scene.truth(k).hand_visible
        k += 1
    assert scene.world.read() == "2+3=" and hand > 0 and scene.missed == []
    back = scene.world.block(five.id)
    assert abs(back.x - five.pose.x) < 0.01 and abs(back.y - five.pose.y) < 0.01  # its tray place


# --- closed loop on the simulator --------------------------------------------------------

PERSON_WAIT_S = 90.0
"""The person's pause after ev0002 covers the robot phase, the undo and the next decision."""


def undo_after_the_robot(decided: str = "ev0002") -> Any:
    """An injector: once ``decided`` is executed and the monitor watches again, the person
    takes the robot's blocks back to the tray."""

    async def inject(pipeline: Pipeline) -> None:
        source = pipeline.source
        assert isinstance(source, SimSource)

        def executed() -> bool:
            return any(
                d.event_id == decided and d.status is DecisionStatus.EXECUTED
                for d in pipeline.decisions
            )

        await until(executed, f"{decided} executed", timeout_s=80.0)
        await until(
            lambda: getattr(pipeline.trigger, "phase", None) is Phase.PRE_EVENT,
            "the monitor watching again",
        )
        with source.scene.lock:
            assert source.scene.world.read() == "2+3=5"
        assert undo_robot_placements(source.scene)

    return inject


def check_undone_wait(session: Path, event_id: str = "ev0003") -> Decision:
    decisions = {d.event_id: d for d in SessionReader(session).decisions()}
    assert decisions["ev0002"].status is DecisionStatus.EXECUTED
    undone = decisions[event_id]
    assert undone.status is DecisionStatus.WAITED, undone
    (action,) = undone.actions
    assert isinstance(action, WaitAction) and action.code == "undone", action
    assert "undid placing '5' for '2+3='" in action.reason
    records = [json.loads(line) for line in (session / "memory.jsonl").read_text().splitlines()]
    (record,) = [r for r in records if r["kind"] == "undone"]
    assert record["event_id"] == event_id and record["assist_event_id"] == "ev0002"
    assert record["symbols"] == ["5"] and record["expression"] == "2+3="
    return undone


@pytest.mark.slow
async def test_rules_a_person_who_undoes_the_5_is_not_served_it_again(tmp_path: Path) -> None:
    config = write_loop_config(tmp_path, planner='kind = "rules"', person_wait_s=PERSON_WAIT_S)
    pipeline, code = await run_loop(
        config, tmp_path / "s", max_events=3, inject=undo_after_the_robot(), timeout_s=150.0
    )
    assert code == 0
    check_undone_wait(tmp_path / "s")
    with pipeline.source.scene.lock:  # type: ignore[attr-defined]
        assert pipeline.source.scene.world.read() == "2+3="  # type: ignore[attr-defined]
    # The event folder holds what the planner was told: `assistd plan` asks the same question.
    folder = tmp_path / "s" / "events" / "ev0003"
    history = read_event_dir(folder).payload.history
    assert history is not None and [b.symbols for b in history.blocked] == [("5",)]
    _, _, again = await plan_recorded(folder, "rules", None, load_config(config))
    assert again.plan is not None
    (action,) = again.plan.actions
    assert isinstance(action, WaitAction) and action.code == "undone"


@pytest.mark.slow
async def test_a_model_told_the_history_that_repeats_the_move_is_made_to_wait(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    holder: dict[str, Pipeline] = {}

    def the_same_move_again(body: Any) -> Reply:
        """ev0003: the model ignores the history and places the "5" right of "=" again
        (the IDs of the event's own map, which the controller has just parsed)."""
        controller = holder["pipeline"].controller
        assert controller is not None and controller.previous_map is not None
        objects = controller.previous_map.objects
        five = next(i for i, o in objects.items() if o.symbol == "5")
        equals = next(i for i, o in objects.items() if o.symbol == "=")
        return completion(plan_json(pick_place(five, equals)))

    waiting = {"type": "wait", "code": "not_finished", "reason": "the person is still building"}
    # The demo's map: "4" is the candidate 5, "5" is "=" (as in tests/test_replan.py).
    replies = [completion(plan_json([waiting])), completion(plan_json(pick_place(4, 5)))]
    with FakeVLM(replies, responder=the_same_move_again) as vlm:
        planner = openai_planner(vlm.base_url, read_timeout_s=5.0)
        config = write_loop_config(tmp_path, planner=planner, person_wait_s=PERSON_WAIT_S)
        undo = undo_after_the_robot()

        async def inject(pipeline: Pipeline) -> None:
            holder["pipeline"] = pipeline
            await undo(pipeline)

        _, code = await run_loop(
            config, tmp_path / "s", max_events=3, inject=inject, timeout_s=150.0
        )
        received = [json.dumps(r.body) for r in vlm.received]
    assert code == 0
    assert len(received) == 3
    assert "Memory of this session" not in received[1]  # nothing happened before ev0002
    told = received[2]
    assert "the robot placed '5' right of '=' to complete '2+3=' (verified)" in told
    assert "took the robot's '5' away again" in told and "Do not place '5'" in told
    check_undone_wait(tmp_path / "s")
    response = json.loads((tmp_path / "s" / "events" / "ev0003" / "response.json").read_text())
    assert response["undo_policy"]["refused_plan"]["actions"][0]["type"] == "pick"
