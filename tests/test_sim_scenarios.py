"""Scenarios are solvable or unsolvable as labelled, reproducible, and laid out like written
expressions; the world answers the arm's gripper as documented."""

from __future__ import annotations

import itertools
import math
import re
from collections import Counter
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest

from assistd.geometry.calibration import Calibration
from assistd.sim.scenario import Scenario
from assistd.sim.scenario_generator import generate
from assistd.sim.scenarios import SUITES, get_scenario, suite
from assistd.sim.world import Physics, Pose2D, World, display, from_display


def _all(cal: Calibration) -> list[Scenario]:
    return [sc for name in SUITES for sc in suite(name, cal)]


def _evaluate(lhs: str) -> Fraction:
    """Our own reading of a left-hand side such as ``12/3=`` (independent of the generator)."""
    match = re.fullmatch(r"(\d+)([-+*/])(\d+)=", lhs)
    assert match, f"not a binary expression with '=': {lhs!r}"
    a, op, b = Fraction(int(match[1])), match[2], Fraction(int(match[3]))
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    return a / b


def _can_spell(result: Fraction, candidates: list[str]) -> bool:
    assert result.denominator == 1, "results must be integers"
    return not (Counter(str(int(result))) - Counter(candidates))


def test_labels_match_an_independent_evaluation(cal: Calibration) -> None:
    for sc in _all(cal):
        world = sc.final_world()
        # Read the work area as the camera does: sort by image column of each block.
        blocks = world.blocks_in("work_area")
        uv, _ = cal.base_to_pixel(np.array([b.top_centre() for b in blocks]))
        order = np.argsort(uv[:, 0])
        lhs = "".join(blocks[i].symbol for i in order)
        assert lhs == sc.expression, sc.id
        result = _evaluate(lhs)
        tray = sorted(b.symbol for b in world.blocks_in("candidate_tray"))
        assert tray == sc.candidates(), sc.id
        assert str(int(result)) == sc.expected_result, sc.id
        assert _can_spell(result, tray) == (sc.label == "solvable"), (sc.id, lhs, tray)
        assert sc.solvable == (sc.label == "solvable")
        assert bool(sc.reason) == (sc.label == "unsolvable")


def test_sim40_composition(sim40: list[Scenario]) -> None:
    assert len(sim40) == 40
    assert len({sc.id for sc in sim40}) == 40
    labels = Counter(sc.label for sc in sim40)
    assert labels == {"solvable": 20, "unsolvable": 20}
    for label in ("solvable", "unsolvable"):
        ops = Counter(sc.operator for sc in sim40 if sc.label == label)
        assert ops == {"+": 5, "-": 5, "*": 5, "/": 5}, (label, ops)
    results = [int(sc.expected_result) for sc in sim40]
    assert any(0 <= r <= 9 for r in results) and any(r >= 10 for r in results)
    assert {sc.pattern for sc in sim40} == {"equals", "operand_equals", "operand_gap"}
    # Division only where it is exact.
    for sc in sim40:
        if sc.operator == "/":
            assert _evaluate(sc.expression).denominator == 1


def test_negative_results_without_a_minus_are_unsolvable(sim40: list[Scenario]) -> None:
    negative = [sc for sc in sim40 if int(sc.expected_result) < 0]
    no_minus = [sc for sc in negative if sc.label == "unsolvable"]
    with_minus = [sc for sc in negative if sc.label == "solvable"]
    assert len(no_minus) >= 3 and len(with_minus) >= 1
    for sc in no_minus:
        assert "-" not in sc.candidates()
        digits = sc.expected_result.lstrip("-")
        assert not (Counter(digits) - Counter(sc.candidates())), "only the sign is missing"
    for sc in with_minus:
        assert "-" in sc.candidates()


def test_seeded_reproducibility(cal: Calibration) -> None:
    a = generate(123, "unsolvable", "*", "multi", pattern="operand_equals", calibration=cal)
    b = generate(123, "unsolvable", "*", "multi", pattern="operand_equals", calibration=cal)
    c = generate(124, "unsolvable", "*", "multi", pattern="operand_equals", calibration=cal)
    assert a == b
    assert (a.blocks, a.actions) != (c.blocks, c.actions)
    assert [sc.blocks for sc in suite("sim40", cal)] == [sc.blocks for sc in suite("sim40", cal)]
    world_a, world_b = a.final_world(), b.final_world()
    assert [(x.symbol, x.pose) for x in world_a] == [(x.symbol, x.pose) for x in world_b]


def test_layout_is_a_written_expression(cal: Calibration) -> None:
    for sc in _all(cal):
        world = sc.final_world()
        assert world.overlapping() == [], sc.id
        row = world.reading_order(world.blocks_in("work_area"))
        r = np.array(sc.reading_dir)
        for left, right in itertools.pairwise(row):
            gap = float(np.dot([right.x - left.x, right.y - left.y], r)) - left.size
            assert -1e-9 <= gap <= 0.010, (sc.id, gap)
        # The result slots continue the row right of "=", inside the work area.
        last = row[-1]
        assert last.symbol == "="
        for slot in sc.result_slots:
            assert world.region("work_area").contains(slot.x, slot.y, margin=last.size / 2 - 1e-9)
            assert float(np.dot([slot.x - last.x, slot.y - last.y], r)) > last.size
        # Every block the human moves starts in the tray and ends in the row.
        initial = sc.initial_world()
        tray = {b.id for b in initial.blocks_in("candidate_tray")}
        for action in sc.actions:
            assert action.block_id in tray
            assert initial.block(action.block_id).symbol == action.symbol
        # Symbols read upright in the camera image: yaw ≈ the reading direction (an
        # unaligned row's blocks are turned up to 16°, see test_sim_richer_scenes).
        turn = 0.15 if sc.aligned else math.radians(17.0)
        for block in world:
            assert abs(math.remainder(block.yaw - math.atan2(r[1], r[0]), math.tau)) < turn


def test_named_scenarios(cal: Calibration) -> None:
    demo = get_scenario("demo", cal)
    assert demo.expression == "2+3=" and demo.expected_result == "5" and demo.solvable
    assert [a.symbol for a in demo.actions] == ["3", "="]  # as in the paper's case study
    assert get_scenario("demo-wait", cal).label == "unsolvable"
    assert get_scenario("sim40-07-sub-solvable", cal).id == "sim40-07-sub-solvable"
    assert len(suite("smoke", cal)) == 4
    with pytest.raises(KeyError):
        get_scenario("nope", cal)
    with pytest.raises(KeyError):
        suite("nope", cal)


def test_symbol_display_mapping() -> None:
    assert display("*") == "×" and display("/") == "÷" and display("7") == "7"
    assert from_display("7×8=56") == "7*8=56" and from_display("9÷3") == "9/3"


# --- world hooks for the arm emulator --------------------------------------------------------


def _world(cal: Calibration, seed: int = 0, **physics: object) -> World:
    world = World.from_calibration(cal, replace(Physics(), **physics), seed)  # type: ignore[arg-type]
    world.add_block("5", Pose2D(0.15, 0.0, 0.0))
    world.add_block("=", Pose2D(0.15, -0.035, 0.0))  # right of "5" in the image, 5 mm gap
    return world


def test_close_over_a_block_grasps_and_carries_it(cal: Calibration) -> None:
    world = _world(cal, placement_noise_m=0.0, placement_yaw_noise_rad=0.0)
    top = world.block(0).top_z
    assert world.gripper_close((0.15, 0.0, top + 0.02)) is None  # too high: closes on air
    assert world.gripper_close((0.17, 0.0, top - 0.01)) is None  # 2 cm off the block
    assert world.gripper_close((0.153, 0.002, top - 0.01)) == 0
    world.gripper_moved((0.153, 0.002, top + 0.05))
    assert world.block(0).z == pytest.approx(world.table_z + 0.06)
    world.gripper_moved((0.2, -0.1, top + 0.05))
    assert world.block_under(0.197, -0.102) is world.block(0)
    assert world.gripper_open((0.2, -0.1, top - 0.01)) == 0
    block = world.block(0)
    assert (block.x, block.y, block.z) == pytest.approx((0.197, -0.102, world.table_z))
    assert world.held_block is None
    assert world.gripper_open((0.2, -0.1, 0.0)) is None


def test_release_adds_placement_noise(cal: Calibration) -> None:
    spots = []
    for seed in range(20):
        world = _world(cal, seed, placement_noise_m=0.002)
        top = world.block(0).top_z
        world.gripper_close((0.15, 0.0, top - 0.01))
        world.gripper_open((0.25, -0.1, top - 0.01))
        spots.append((world.block(0).x, world.block(0).y))
    spread = np.std(np.array(spots), axis=0)
    assert np.all((spread > 0.001) & (spread < 0.004)), spread


def test_lowering_onto_a_neighbour_pushes_it(cal: Calibration) -> None:
    world = _world(cal)
    top = world.block(1).top_z
    before = world.block(1).pose
    # Open fingers (45 mm apart) descending over block 0 overlap block 1, 5 mm away.
    assert world.gripper_moved((0.15, 0.0, top + 0.01), yaw=math.pi / 2, opening_m=0.045) == []
    pushed = world.gripper_moved((0.15, 0.0, top - 0.01), yaw=math.pi / 2, opening_m=0.045)
    assert pushed == [1]
    after = world.block(1).pose
    assert after.y < before.y - 0.001 and after.x == pytest.approx(before.x)
    assert world.overlapping() == []
    # Disabled pushing: the neighbour stays where it was.
    calm = _world(cal, push_neighbours=False)
    assert calm.gripper_moved((0.15, 0.0, top - 0.01), yaw=math.pi / 2, opening_m=0.045) == []
    assert calm.block(1).pose == before


def test_dropping_onto_a_neighbour_never_interpenetrates(cal: Calibration) -> None:
    for push in (True, False):
        world = _world(cal, push_neighbours=push, placement_noise_m=0.0)
        world.add_block("7", Pose2D(0.22, 0.0, 0.0))
        top = world.block(2).top_z
        world.gripper_close((0.22, 0.0, top - 0.01))
        world.gripper_moved((0.22, 0.0, top + 0.05))
        world.gripper_open((0.15, 0.02, top - 0.01))  # a third on top of block 0
        assert world.overlapping() == [], push
        moved = world.block(0).pose != Pose2D(0.15, 0.0, 0.0)
        assert moved == push
        # Wedged into the 5 mm gap between two blocks: still no interpenetration.
        world.gripper_close((world.block(2).x, world.block(2).y, top - 0.01))
        world.gripper_open((0.15, -0.0175, top - 0.01))
        assert world.overlapping() == [], push


def test_ground_truth_queries(cal: Calibration) -> None:
    world = _world(cal)
    assert world.read("work_area") == "5="
    assert world.block_under(0.15, 0.0) is world.block(0)
    assert world.block_under(0.15, -0.0175) is None  # in the gap
    clone = world.copy()
    clone.move_block(0, Pose2D(0.2, 0.0, 0.0))
    assert world.block(0).x == pytest.approx(0.15)
    with pytest.raises(ValueError):
        world.add_block("?", Pose2D(0.1, 0.0))
