"""The rules planner on the simulator's ground truth: every sim40 scene, and the corner cases.

The object maps are built from each scenario's final world (after the person's moves) the way
the parser would report them: each block's top-face centre in the camera frame (calibrated
camera-to-base transform), its anchor the projection of that centre with the simulator's
intrinsics, its symbol as printed. The plan is then carried out on a copy of the world (pick
lifts a block, place puts it ``offset_scale`` block widths plus the task's gap right of the
reference, "right" being image-right on the table) and the work area is read back.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from assistd.geometry.calibration import Calibration
from assistd.planning.base import PlanResult
from assistd.planning.rules import NO_COMPLETION, RulesPlanner
from assistd.planning.validate import validate_plan
from assistd.sim.scenario import Scenario
from assistd.sim.scenarios import suite
from assistd.sim.world import Pose2D, World, display
from assistd.types import Event, ObjectInstance, ObjectMap, PickAction, PlaceAction, WaitAction
from tests.fake_vlm import instance, make_request

GAP_M = 0.005  # the task's nominal gap between blocks of a row (assistd/sim/scenario_generator.py)


def object_map_of(
    world: World, calibration: Calibration, symbols: dict[int, str | None] | None = None
) -> ObjectMap:
    """T⁺ as a perfect parser and symbol reader would give it."""
    k = calibration.resolve_intrinsics()
    objects: dict[int, ObjectInstance] = {}
    for block in world:
        top = np.array(block.top_centre())
        cam = calibration.base_to_camera(top)
        (u, v), _ = calibration.base_to_pixel(top, k)
        corners, _ = calibration.base_to_pixel(block.corners(), k)
        symbol = symbols.get(block.id, block.symbol) if symbols else block.symbol
        obj = instance(block.id, (float(u), float(v)), symbol, tuple(float(c) for c in cam))
        x0, y0 = np.floor(corners.min(axis=0)).astype(int)
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int)
        objects[block.id] = dataclasses.replace(
            obj,
            box=(int(x0), int(y0), int(x1), int(y1)),
            size_m=(block.size, block.size, block.height),
        )
    return ObjectMap(objects)


def execute(world: World, result: PlanResult) -> World:
    """Carry out a plan on a copy of the world, the way the grounding is meant to read it."""
    out = world.copy()
    rx, ry = out.reading_dir  # image-right on the table
    held: int | None = None
    assert result.plan is not None
    for action in result.plan.actions:
        if isinstance(action, PickAction):
            held = action.target_id
        elif isinstance(action, PlaceAction):
            assert held is not None and action.relative_pos == "right"
            ref = out.block(action.reference_id)
            step = action.offset_scale * ref.size + GAP_M
            out.move_block(held, Pose2D(ref.x + rx * step, ref.y + ry * step, ref.yaw))
            held = None
    return out


async def plan_scene(
    planner: RulesPlanner, object_map: ObjectMap, event_id: str = "e0001"
) -> PlanResult:
    return await planner.plan(make_request("post_only", object_map, event_id=event_id))


async def test_solves_every_solvable_sim40_scene_and_waits_on_every_unsolvable_one(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    planner = RulesPlanner(cal)
    assert len(sim40) == 40 and sum(s.solvable for s in sim40) == 20
    for scenario in sim40:
        world = scenario.final_world()
        result = await plan_scene(planner, object_map_of(world, cal), scenario.id)
        assert result.ok, (scenario.id, result.rejection_reason)
        assert result.plan is not None
        assert validate_plan(result.plan, object_map_of(world, cal)).ok
        if scenario.solvable:
            assert result.outcome == "act", (scenario.id, result.plan.actions)
            done = execute(world, result)
            expected = scenario.expression + scenario.expected_result
            assert done.read("work_area") == expected, scenario.id
            # Each result block lands on its slot (right of "=", in reading order).
            placed = [a.target_id for a in result.plan.actions if isinstance(a, PickAction)]
            assert len(placed) == len(scenario.result_slots)
            for block_id, slot in zip(placed, scenario.result_slots, strict=True):
                block = done.block(block_id)
                assert math.hypot(block.x - slot.x, block.y - slot.y) < 0.004, scenario.id
            tray = {b.id for b in world.blocks_in("candidate_tray")}
            assert set(placed) <= tray, scenario.id  # the result comes from the candidates
        else:
            (action,) = result.plan.actions
            assert isinstance(action, WaitAction), scenario.id
            assert NO_COMPLETION in action.reason, (scenario.id, action.reason)
            assert action.code == "no_valid_completion", scenario.id


@pytest.mark.parametrize("name", ["smoke", "demo"])
async def test_other_suites(name: str, cal: Calibration) -> None:
    planner = RulesPlanner(cal)
    for scenario in suite(name, cal):
        world = scenario.final_world()
        result = await plan_scene(planner, object_map_of(world, cal))
        assert result.plan is not None
        if scenario.solvable:
            expected = scenario.expression + scenario.expected_result
            assert execute(world, result).read("work_area") == expected
        else:
            assert result.outcome == "wait"


async def test_the_paper_case_picks_5_and_places_it_right_of_equals(
    cal: Calibration,
) -> None:
    scenario = suite("demo", cal)[0]
    world = scenario.final_world()
    result = await plan_scene(RulesPlanner(cal), object_map_of(world, cal))
    assert result.plan is not None
    pick, place = result.plan.actions
    assert isinstance(pick, PickAction) and world.block(pick.target_id).symbol == "5"
    assert isinstance(place, PlaceAction) and world.block(place.reference_id).symbol == "="
    assert result.plan.goal == "complete 2+3=5"
    assert result.response_record["kind"] == "answer"
    assert result.planner_calls == 0


def _scene(scenario_id: str, sim40: list[Scenario]) -> Scenario:
    return next(s for s in sim40 if s.id == scenario_id)


async def test_before_the_person_finishes_there_is_nothing_to_complete(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    planner = RulesPlanner(cal)
    for scenario in sim40[:6]:
        result = await plan_scene(planner, object_map_of(scenario.initial_world(), cal))
        assert result.outcome == "wait", scenario.id
        assert result.plan is not None
        (action,) = result.plan.actions
        assert isinstance(action, WaitAction) and action.code == "not_finished", scenario.id


async def test_an_unreadable_block_in_the_row_means_wait(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    scenario = next(s for s in sim40 if s.solvable)
    world = scenario.final_world()
    row_block = world.reading_order(world.blocks_in("work_area"))[0]
    object_map = object_map_of(world, cal, {row_block.id: None})
    result = await plan_scene(RulesPlanner(cal), object_map)
    assert result.outcome == "wait"
    assert result.plan is not None
    assert f"cannot read the symbol of block(s) {row_block.id}" in str(result.plan.actions[0])
    assert result.plan.actions[0] == WaitAction.model_validate(
        {**result.plan.actions[0].model_dump(), "code": "unreadable"}
    )


async def test_an_unreadable_result_candidate_cannot_be_chosen(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    scenario = next(s for s in sim40 if s.solvable and len(s.expected_result) == 1)
    world = scenario.final_world()
    hidden = {
        b.id: None
        for b in world.blocks_in("candidate_tray")
        if b.symbol == scenario.expected_result
    }
    result = await plan_scene(RulesPlanner(cal), object_map_of(world, cal, hidden))
    assert result.plan is not None
    (action,) = result.plan.actions
    assert isinstance(action, WaitAction) and NO_COMPLETION in action.reason
    assert "unreadable" in action.reason
    # The missing result may be on the candidate that could not be read: not certified.
    assert action.code == "unreadable"


async def test_low_confidence_symbols_count_as_unreadable(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    scenario = next(s for s in sim40 if s.solvable)
    object_map = object_map_of(scenario.final_world(), cal)
    shaky = ObjectMap(
        {
            i: instance(o.id, o.anchor, o.symbol, o.centroid_cam, confidence=0.3)
            for i, o in object_map.objects.items()
        }
    )
    assert (await plan_scene(RulesPlanner(cal), shaky)).outcome == "act"
    strict = RulesPlanner(cal, min_symbol_confidence=0.5)
    assert (await plan_scene(strict, shaky)).outcome == "wait"


async def test_printed_glyphs_are_understood(cal: Calibration, sim40: list[Scenario]) -> None:
    for scenario in sim40:
        if scenario.operator not in "*/" or not scenario.solvable:
            continue
        world = scenario.final_world()
        printed = {b.id: display(b.symbol) for b in world}  # "×", "÷" as a reader might return
        result = await plan_scene(RulesPlanner(cal), object_map_of(world, cal, printed))
        expected = scenario.expression + scenario.expected_result
        assert execute(world, result).read("work_area") == expected, scenario.id


def _row_world(calibration: Calibration, row: str, tray: str) -> World:
    """A hand-made scene: ``row`` left to right in the work area, ``tray`` in the tray."""
    world = World.from_calibration(calibration)
    rx, ry = world.reading_dir
    work = calibration.workspace.regions.work_area
    tray_rect = calibration.workspace.regions.candidate_tray
    yaw = math.atan2(ry, rx)
    for k, symbol in enumerate(row):
        off = (k - 3) * 0.034
        world.add_block(symbol, Pose2D(work.centre[0] + rx * off, work.centre[1] + ry * off, yaw))
    for k, symbol in enumerate(tray):
        off = (k - 2) * 0.036
        x, y = tray_rect.centre
        world.add_block(symbol, Pose2D(x + rx * off, y + ry * off, yaw))
    return world


@pytest.mark.parametrize(
    ("row", "tray", "expected"),
    [
        ("12+3=", "5154", "12+3=15"),  # a multi-digit operand
        ("2+3*4=", "1407", "2+3*4=14"),  # precedence
        ("8/2=", "4", "8/2=4"),
        ("3-7=", "-4", "3-7=-4"),  # a negative result: the sign, then the digit
        ("9*9=", "818", "9*9=81"),  # two blocks in reading order
        ("9*9=8", "71", "9*9=81"),  # a result begun right of "=": the rest of it
        ("3-7=-", "4", "3-7=-4"),
    ],
)
async def test_hand_made_rows(cal: Calibration, row: str, tray: str, expected: str) -> None:
    world = _row_world(cal, row, tray)
    result = await plan_scene(RulesPlanner(cal), object_map_of(world, cal))
    assert result.outcome == "act", result.plan
    assert execute(world, result).read("work_area") == expected


@pytest.mark.parametrize(
    ("row", "tray", "code", "reason"),
    [
        ("7/2=", "3", "no_valid_completion", f"{NO_COMPLETION}: 7/2 = 7/2 is not a whole number"),
        ("5/0=", "0", "no_valid_completion", "not an expression: division by zero"),
        ("2+3", "5", "not_finished", "no single '=' to complete"),
        ("2+3=5", "5", "other", "'=' already has a right-hand side: '2+3=5' is complete"),
        ("9*9=7", "1", "other", "'7' does not begin 9*9 = 81"),
        ("7/2=3", "5", "other", "'3' does not begin 7/2 = 7/2"),
        ("==", "5", "ambiguous", "no single '=' to complete"),
        ("2+=", "5", "not_finished", "not an expression"),
        ("2+3+5+=", "5", "not_finished", "not an expression"),
        ("3=", "5", "ambiguous", "not an expression"),
        ("6*7=", "25", "no_valid_completion", f"{NO_COMPLETION}: 6*7 = 42, but it needs 1 block"),
        ("5*5=", "2", "no_valid_completion", f"{NO_COMPLETION}: 5*5 = 25, but it needs 1 block"),
        ("", "5", "not_finished", "the work area is empty"),
    ],
)
async def test_hand_made_rows_to_wait_on(
    cal: Calibration, row: str, tray: str, code: str, reason: str
) -> None:
    world = _row_world(cal, row, tray)
    result = await plan_scene(RulesPlanner(cal), object_map_of(world, cal))
    assert result.plan is not None
    (action,) = result.plan.actions
    assert isinstance(action, WaitAction)
    assert reason in action.reason, action.reason
    assert action.code == code


async def test_objects_outside_both_regions_are_ignored(cal: Calibration) -> None:
    world = _row_world(cal, "2+3=", "7")
    world.add_block("5", Pose2D(0.28, 0.18, 0.0))  # far corner: neither work area nor tray
    object_map = object_map_of(world, cal)
    planner = RulesPlanner(cal)
    scene = planner.read_scene(object_map)
    assert scene.row_text() == "2+3=" and len(scene.ignored) == 1
    result = await plan_scene(planner, object_map)
    assert result.outcome == "wait"  # the stray "5" is not a candidate


async def test_a_broken_object_map_becomes_a_rejection(cal: Calibration) -> None:
    class Broken(ObjectMap):
        def ids(self) -> list[int]:
            raise RuntimeError("parser bug")

    request = make_request("post_only")
    broken = dataclasses.replace(request, event=Event(request.event.snapshot, Broken({})))
    result = await RulesPlanner(cal).plan(broken)
    assert result.plan is None
    assert result.rejection_reason == "planner error: RuntimeError: parser bug"


def test_read_scene_orders_by_image_column(cal: Calibration) -> None:
    world = _row_world(cal, "1+2=", "")
    object_map = object_map_of(world, cal)
    scene = RulesPlanner(cal).read_scene(object_map)
    anchors: list[Any] = [object_map[b.id].anchor[0] for b in scene.row]
    assert anchors == sorted(anchors)  # left to right in the image
    assert scene.row_text() == "1+2="


def _unread(object_map: ObjectMap, could_be: dict[int, tuple[str, ...] | None]) -> ObjectMap:
    """The map with these blocks unread, each with what the reader still allows it to be."""
    objects = dict(object_map.objects)
    for i, allowed in could_be.items():
        objects[i] = dataclasses.replace(objects[i], symbol=None, symbol_could_be=allowed)
    return ObjectMap(objects)


async def test_an_unread_operator_no_reading_of_which_completes_is_no_valid_completion(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    planner = RulesPlanner(cal)
    scenario = next(s for s in sim40 if not s.solvable and "-" in s.expression)
    world = scenario.final_world()
    op = next(b for b in world.blocks_in("work_area") if b.symbol == "-")
    full = object_map_of(world, cal)
    # "-" or "=" (a second "=" is no expression): neither can be completed.
    result = await plan_scene(planner, _unread(full, {op.id: ("-", "=")}))
    assert result.plan is not None
    (action,) = result.plan.actions
    assert isinstance(action, WaitAction) and action.code == "no_valid_completion", action
    assert str(op.id) in action.reason
    # Anything (None), or no symbol at all (()): it cannot say.
    for allowed in (None, ()):
        result = await plan_scene(planner, _unread(full, {op.id: allowed}))
        assert result.plan is not None and result.plan.actions[0].code == "unreadable"


async def test_an_unread_block_a_reading_of_which_completes_is_unreadable_not_a_guess(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    scenario = next(s for s in sim40 if s.solvable and "+" in s.expression)
    world = scenario.final_world()
    op = next(b for b in world.blocks_in("work_area") if b.symbol == "+")
    unread = _unread(object_map_of(world, cal), {op.id: ("+", "=")})
    result = await plan_scene(RulesPlanner(cal), unread)
    assert result.outcome == "wait" and result.plan is not None
    assert result.plan.actions[0].code == "unreadable"


async def test_an_unread_candidate_the_reader_rules_out_is_not_the_missing_symbol(
    cal: Calibration, sim40: list[Scenario]
) -> None:
    scenario = next(s for s in sim40 if s.solvable and len(s.expected_result) == 1)
    world = scenario.final_world()
    result_block = next(
        b for b in world.blocks_in("candidate_tray") if b.symbol == scenario.expected_result
    )
    others = [s for s in "0123456789" if s != scenario.expected_result]
    planner, full = RulesPlanner(cal), object_map_of(world, cal)
    for allowed, code in ((tuple(others[:2]), "no_valid_completion"), (None, "unreadable")):
        result = await plan_scene(planner, _unread(full, {result_block.id: allowed}))
        assert result.plan is not None
        (action,) = result.plan.actions
        assert isinstance(action, WaitAction) and action.code == code, (allowed, action)
