"""Richer scenes (issue 16, item 5): two blocks moved in one interaction, things on the table
that are not blocks, and expressions set down off their row — in sim40 beside the paper's
composition, drawn by the renderer, and carried through a closed-loop trial."""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from assistd.config import load_config
from assistd.eval.metrics import score
from assistd.eval.runner import EvalSettings, one_decision_point, run_trial
from assistd.geometry.calibration import Calibration
from assistd.perception.non_blocks import tall_patches
from assistd.perception.parser import Parser
from assistd.planning.rules import RulesPlanner
from assistd.sim.primitives import Box
from assistd.sim.props import CLEARANCE_M, Prop
from assistd.sim.render import Renderer
from assistd.sim.scenario import Scenario
from assistd.sim.scenario_generator import generate
from assistd.sim.scene import SimScene
from assistd.sim.world import Pose2D, World
from assistd.types import ObjectMap, PickAction, PlaceAction

REPO = Path(__file__).resolve().parents[1]


def _together(sc: Scenario) -> bool:
    return len(sc.last_interaction()) == 2


def test_sim40_adds_richer_scenes_to_the_papers_composition(sim40: list[Scenario]) -> None:
    for label in ("solvable", "unsolvable"):
        half = [sc for sc in sim40 if sc.label == label]
        assert len(half) == 20
        assert Counter(sc.operator for sc in half) == {"+": 5, "-": 5, "*": 5, "/": 5}
        assert sum(_together(sc) for sc in half) >= 3, label
        assert sum(bool(sc.props) for sc in half) >= 4, label
        assert sum(not sc.aligned for sc in half) >= 3, label
    kinds = Counter(p.kind for sc in sim40 for p in sc.props)
    assert set(kinds) == {"pen", "card", "cup"}, kinds
    # Each feature also occurs alone, so a failure can be told apart from the others, and
    # most scenes stay plain, as the paper's are.
    features = [(_together(sc), bool(sc.props), not sc.aligned) for sc in sim40]
    for k in range(3):
        assert any(f[k] and sum(f) == 1 for f in features), k
    assert sum(not any(f) for f in features) >= 15


def test_a_feature_leaves_the_rest_of_the_layout_as_it_was(cal: Calibration) -> None:
    base = generate(4001, "solvable", "+", "single", pattern="operand_equals", calibration=cal)
    with_props = generate(
        4001, "solvable", "+", "single", pattern="operand_equals", calibration=cal, props=3
    )
    together = generate(
        4001, "solvable", "+", "single", pattern="operand_equals", calibration=cal, together=True
    )
    assert with_props.blocks == base.blocks and with_props.actions == base.actions
    assert len(with_props.props) == 3 and not base.props
    assert together.blocks == base.blocks
    assert [a.chained for a in together.actions] == [False, True]
    assert [replace(a, chained=False) for a in together.actions] == list(base.actions)


def test_the_last_interaction_is_the_trials_decision_point(sim40: list[Scenario]) -> None:
    for sc in sim40:
        point = one_decision_point(sc)
        assert point.actions == sc.last_interaction(), sc.id
        # What the person did before is done in the trial's starting world.
        assert point.final_world().read("work_area") == sc.final_world().read("work_area")
        if _together(sc):
            # "a op" stands; the person brings the last operand and "=" in one go.
            assert point.initial_world().read("work_area") == sc.expression[:-2], sc.id


def test_an_unaligned_row_still_reads_as_its_expression(sim40: list[Scenario]) -> None:
    unaligned = [sc for sc in sim40 if not sc.aligned]
    assert unaligned
    for sc in unaligned:
        world = sc.final_world()
        assert world.overlapping() == [], sc.id
        assert world.read("work_area") == sc.expression, sc.id
        row = world.reading_order(world.blocks_in("work_area"))
        r = np.array(sc.reading_dir)
        row_yaw = math.atan2(r[1], r[0])
        turns = [abs(math.degrees(math.remainder(b.yaw - row_yaw, math.tau))) for b in row]
        assert sum(t > 7.0 for t in turns) >= len(row) - 1, (sc.id, turns)  # all but "="
        assert max(turns) < 17.0, (sc.id, turns)
        for left, right in itertools.pairwise(row):
            gap = float(np.dot([right.x - left.x, right.y - left.y], r)) - left.size
            assert 0.0 < gap <= 0.010, (sc.id, gap)  # the task's 0–10 mm between blocks


def _rect_gap(prop: Prop, rect_min: tuple[float, float], rect_max: tuple[float, float]) -> float:
    """Distance from the prop's footprint corners to a rectangle (0 when one is inside)."""
    gaps = []
    for x, y in prop.footprint():
        dx = max(rect_min[0] - x, 0.0, x - rect_max[0])
        dy = max(rect_min[1] - y, 0.0, y - rect_max[1])
        gaps.append(math.hypot(dx, dy))
    return min(gaps)


def test_props_stay_clear_of_where_the_hands_work(sim40: list[Scenario], cal: Calibration) -> None:
    regions = cal.workspace.regions
    for sc in sim40:
        for prop in sc.props:
            for rect in (regions.work_area, regions.candidate_tray):
                assert _rect_gap(prop, rect.min, rect.max) >= CLEARANCE_M - 1e-9, (sc.id, prop)
                # and no corner of the region reaches into the prop (a pen across a corner)
                corners = [
                    (x, y) for x in (rect.min[0], rect.max[0]) for y in (rect.min[1], rect.max[1])
                ]
                gaps = [_distance_to_footprint(prop, x, y) for x, y in corners]
                assert min(gaps) >= CLEARANCE_M - 1e-9, (sc.id, prop)


def _distance_to_footprint(prop: Prop, x: float, y: float) -> float:
    """How far (x, y) is outside the prop's footprint rectangle (0 inside)."""
    along, across = prop.half_extent()
    c, s = math.cos(prop.yaw), math.sin(prop.yaw)
    dx, dy = x - prop.x, y - prop.y
    u, v = abs(dx * c + dy * s), abs(-dx * s + dy * c)
    return math.hypot(max(u - along, 0.0), max(v - across, 0.0))


def _near(prop: Prop, found: tuple[float, float, str | None]) -> bool:
    return _distance_to_footprint(prop, found[0], found[1]) < 0.02


def _three_props(cal: Calibration) -> Scenario:
    """A solvable scene with a pen, a card and a cup, the person's moves already done."""
    sc = generate(4011, "solvable", "*", "single", props=3, calibration=cal)
    assert {p.kind for p in sc.props} == {"pen", "card", "cup"}
    done = {a.block_id: a.target for a in sc.actions}
    blocks = tuple(replace(b, pose=done[b.id]) if b.id in done else b for b in sc.blocks)
    return replace(sc, blocks=blocks, actions=())


def test_props_are_drawn_and_parsed_as_one_pen_and_no_block(
    cal: Calibration,
) -> None:
    sc = _three_props(cal)
    bare = SimScene(replace(sc, props=()), fps=10).render(0)
    frame = SimScene(sc, fps=10).render(0)
    intr = frame.intrinsics
    # Each prop changes the image where it stands, and nothing else changes where blocks are.
    for prop in sc.props:
        (u, v), _ = cal.base_to_pixel(np.array([prop.x, prop.y, prop.height]), intr)
        window = (slice(int(v) - 3, int(v) + 4), slice(int(u) - 3, int(u) + 4))
        diff = np.abs(frame.color[window].astype(int) - bare.color[window].astype(int))
        assert diff.mean() > 20, prop.kind
        if prop.kind != "card":  # a card is 0.8 mm: below what depth resolves
            assert (frame.depth[window] < bare.depth[window]).mean() > 0.5, prop.kind
    config = load_config(REPO / "configs" / "sim.toml")
    parser = Parser.from_config(config, cal)
    with_props, without = parser.parse(frame), parser.parse(bare)

    def base_xy(object_map: ObjectMap) -> list[tuple[float, float, str | None]]:
        out = []
        for obj in object_map.objects.values():
            x, y, _ = cal.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
            out.append((float(x), float(y), obj.symbol))
        return out

    # The pen is one object without a symbol (an obstacle, never a block to read); the card
    # is flat, not an object; the cup is taller than the gripper takes, and its side, which
    # the segmenter cuts off its rim, is part of it: not objects (perception/non_blocks.py).
    blocks = base_xy(without)
    assert len(blocks) == len(sc.blocks)
    extra = [o for o in base_xy(with_props) if all(math.dist(o[:2], b[:2]) > 0.02 for b in blocks)]
    pen = next(p for p in sc.props if p.kind == "pen")
    assert len(extra) == 1 and extra[0][2] is None, extra
    assert _distance_to_footprint(pen, extra[0][0], extra[0][1]) < 0.005, extra
    (pen_object,) = [o for o in with_props.objects.values() if o.symbol is None]
    assert 0.125 < max(pen_object.size_m[:2]) < 0.16, pen_object.size_m  # 140 mm, whole
    assert len(with_props) == len(without) + 1

    # Without those rules the segmenter's pieces of both would be objects.
    def parsed_with(**perception: float) -> list[tuple[float, float, str | None]]:
        changed = config.perception.model_copy(update=perception)
        parser = Parser.from_config(config.model_copy(update={"perception": changed}), cal)
        return base_xy(parser.parse(frame))

    on_pen = [o for o in parsed_with(low_object_height_mm=5.0) if _near(pen, o)]
    assert len(on_pen) > 1 and all(symbol is None for *_, symbol in on_pen), on_pen
    cup = next(p for p in sc.props if p.kind == "cup")
    assert any(_near(cup, o) for o in parsed_with(max_object_height_mm=200.0))
    # The rules planner reads the same task with or without them (the pen takes an ID, so
    # the blocks' IDs may differ: compare what is picked and where it goes).
    rules = RulesPlanner(cal)

    def picked(object_map: ObjectMap) -> list[tuple[str, str | None]]:
        plan = rules.decide(object_map)
        out: list[tuple[str, str | None]] = [("goal", plan.goal)]
        for action in plan.actions:
            if isinstance(action, PickAction):
                out.append(("pick", object_map[action.target_id].symbol))
            elif isinstance(action, PlaceAction):
                out.append((action.relative_pos, object_map[action.reference_id].symbol))
        return out

    assert picked(with_props) == picked(without)
    assert picked(without)[1][0] == "pick"  # the scene asks for an assist


async def test_a_trial_with_all_three_is_one_event_and_is_completed(
    tmp_path: Path, cal: Calibration
) -> None:
    scenario = generate(
        4001, "solvable", "+", "single", pattern="operand_equals", calibration=cal,
        together=True, props=3, aligned=False, scenario_id="richer",
    )  # fmt: skip
    base = load_config(REPO / "configs" / "sim.toml")
    record = await run_trial(base, scenario, "proposed", EvalSettings(), tmp_path)
    verdict = score(record)
    assert verdict.success, (record, verdict)
    assert one_decision_point(scenario).initial_world().read("work_area") == "6+"
    assert record.expression == scenario.expression == "6+2="
    assert record.final_expression == scenario.expression + scenario.expected_result
    trial = tmp_path / "trials" / "richer_proposed"
    events = [json.loads(line) for line in (trial / "events.jsonl").read_text().splitlines()]
    assert len(events) == 1, events  # both moves are one interaction: one event, one decision


def test_the_hand_stays_in_view_between_two_chained_moves(sim40: list[Scenario]) -> None:
    sc = next(s for s in sim40 if _together(s))
    point = one_decision_point(sc)
    scene = SimScene(point, fps=30)
    first, second = scene.actions()
    assert first.end_t == second.start_t  # no idle gap, no return to rest
    assert first.release_t is not None and second.grasp_t is not None
    for t in np.arange(first.release_t, second.grasp_t, 0.01):
        assert scene.hand_at(float(t)).pose is not None, t
    assert first.last_visible_frame is not None and second.first_visible_frame is not None
    assert second.first_visible_frame <= first.last_visible_frame + 1
    # Apart, the same two moves leave the view in between.
    apart = replace(point, actions=tuple(replace(a, chained=False) for a in point.actions))
    a, b = SimScene(apart, fps=30).actions()
    assert a.last_visible_frame is not None and b.first_visible_frame is not None
    assert b.first_visible_frame > a.last_visible_frame + 1


def test_sim_list_says_what_makes_each_scene_richer(sim40: list[Scenario]) -> None:
    from typer.testing import CliRunner

    from assistd.cli import app

    result = CliRunner().invoke(app, ["sim", "list", "--suite", "sim40"])
    assert result.exit_code == 0, result.output
    lines = {line.split()[0]: line for line in result.output.splitlines() if line.strip()}
    assert len(lines) == 40
    for sc in sim40:
        line = lines[sc.id]
        assert sc.label in line and sc.expression in line
        assert ("two blocks in one go" in line) == _together(sc), line
        assert ("off the row" in line) == (not sc.aligned), line
        for prop in sc.props:
            assert f"a {prop.kind}" in line, line


def test_a_block_beside_something_tall_stays_a_block_and_a_low_one_is_never_read(
    cal: Calibration,
) -> None:
    """What stands connected to something too tall goes with it, but not a block: one 10 mm
    from a 120 mm box (a bottle, a sleeve) shares its patch of standing pixels and is still
    read. (Closer than ~5 mm the depth segmenter does not cut them apart at all, and the block
    goes with the box: docs/simulator.md.) And a 15 mm tile with a "5" on it, lower than any
    block, is an object that is never read as a symbol."""
    world = World.from_calibration(cal)
    block = world.add_block("7", Pose2D(0.24, -0.15, -math.pi / 2))
    tall = Box((0.24, -0.15 - 0.015 - 0.010 - 0.02, 0.06), (0.04, 0.04, 0.12), (60, 60, 190))
    tile_at = np.array(cal.workspace.regions.work_area.centre) + np.array((0.0, 0.12))
    tile = world.add_block(
        "5", Pose2D(float(tile_at[0]), float(tile_at[1]), -math.pi / 2), height=0.015
    )
    frame = Renderer(cal, seed=3).render(world, [tall], frame_number=1)
    parser = Parser.from_config(load_config(REPO / "configs" / "sim.toml"), cal)
    parsed = parser.parse_detailed(frame)
    patches = tall_patches(parsed.geometry, 0.008, 0.08)
    assert patches is not None

    def found_at(x: float, y: float) -> list[tuple[str | None, float]]:
        out = []
        for obj, reading in zip(parsed.objects, parsed.readings, strict=True):
            bx, by, _ = cal.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
            if math.hypot(bx - x, by - y) < 0.012:
                out.append((reading.symbol, float(patches[obj.mask].mean())))
        return out

    ((symbol, on_tall_patch),) = found_at(block.x, block.y)
    assert symbol == "7" and on_tall_patch > 0.5  # the tall rule alone would have dropped it
    assert [s for s, _ in found_at(tile.x, tile.y)] == [None]
    config = load_config(REPO / "configs" / "sim.toml")
    lower = config.perception.model_copy(update={"low_object_height_mm": 10.0})
    parser = Parser.from_config(config.model_copy(update={"perception": lower}), cal)
    parsed = parser.parse_detailed(frame)
    assert [s for s, _ in found_at(tile.x, tile.y)] == ["5"]  # what the rule keeps from it
