"""Verification and the retry/recovery step.

First without an arm: outcomes are staged by moving blocks of a simulated world by hand, and
the object maps come from the simulator's ground truth (renumbered in reading order, so IDs
change between observations as a parser's would). Then closed loop, through the real
``pymycobot.MyCobot280`` on the emulator: injected placement noise, slips and pushed
neighbours are caught and labelled, and retries recover the recoverable ones.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from assistd.arms.sim import WorldHooks
from assistd.bench.execution import (
    SimRig,
    completion_plan,
    sim_config,
    world_truth,
)
from assistd.config import ArmConfig, Config
from assistd.execution.executor import ActionRecord, ExecutionReport
from assistd.execution.grounded_plan import GroundedPlan
from assistd.execution.grounding import Grounder
from assistd.execution.verify import Verdict, Verifier, VerifySettings
from assistd.geometry.calibration import load_default
from assistd.loop.controller_step import ControllerStep, retry_plan
from assistd.sim.firmware import Pose as FirmwarePose
from assistd.sim.scenarios import suite
from assistd.sim.true_object_map import ObservedMap, observe_world
from assistd.sim.world import Physics, Pose2D, World
from assistd.types import Action, ObjectMap, PickAction, PlaceAction, Plan

CAL = load_default()
CONFIG = sim_config()
GROUNDER = Grounder.from_config(CONFIG, calibration=CAL)
VERIFIER = Verifier(GROUNDER.geometry, VerifySettings.from_config(CONFIG.arm))
UPRIGHT = -math.pi / 2  # blocks squared to the table; reading along base -y


def desk(physics: Physics | None = None, seed: int = 0) -> World:
    """'=' in the work area with '2' left of it, '5' and '7' in the tray."""
    world = World.from_calibration(CAL, physics or Physics(), seed=seed)
    for symbol, (x, y) in (
        ("2", (0.155, 0.015)),
        ("=", (0.155, -0.02)),
        ("5", (0.21, 0.05)),
        ("7", (0.21, -0.03)),
    ):
        world.add_block(symbol, Pose2D(x, y, UPRIGHT))
    return world


def block(world: World, symbol: str) -> int:
    return next(b.id for b in world if b.symbol == symbol)


def five_right_of_equals(world: World, seen: ObservedMap) -> list[Action]:
    """Pick the "5" and place it right of the "=", by their IDs in ``seen`` (a look at
    ``world``): the plan of these tests, and what a retry re-issues."""
    return [
        PickAction(type="pick", target_id=seen.id_of(block(world, "5"))),
        PlaceAction(
            type="place",
            reference_id=seen.id_of(block(world, "=")),
            relative_pos="right",
            offset_scale=1.0,
        ),
    ]


def place_five(world: World) -> tuple[ObservedMap, GroundedPlan]:
    seen = observe_world(world, CAL)
    plan = Plan(reasoning="", goal="", actions=five_right_of_equals(world, seen))
    return seen, GROUNDER.ground(plan, seen.map)


def put(world: World, symbol: str, x_mm: float, y_mm: float) -> None:
    world.move_block(block(world, symbol), Pose2D(x_mm / 1000, y_mm / 1000, UPRIGHT))


def verify(world: World, grounded: GroundedPlan, report: ExecutionReport | None = None) -> Verdict:
    return VERIFIER.verify(grounded, observe_world(world, CAL).map, report)


# --- verification, staged by hand ----------------------------------------------------------


def test_a_placement_where_the_plan_put_it_passes_although_every_id_changed() -> None:
    world = desk()
    seen, grounded = place_five(world)
    ((_, place),) = grounded.pairs()
    put(world, "5", place.x_mm + 1.5, place.y_mm - 1.0)  # within the world's placement noise
    after = observe_world(world, CAL)
    assert after.id_of(block(world, "5")) != seen.id_of(block(world, "5"))  # renumbered
    verdict = VERIFIER.verify(grounded, after.map)
    assert verdict.verified and verdict.failure is None and not verdict.failed_pairs, verdict.detail
    assert verdict.matches[seen.id_of(block(world, "5"))] == after.id_of(block(world, "5"))
    outcome = verdict.outcome(attempts=1)
    assert outcome.verified and outcome.attempts == 1 and "right of" not in (outcome.failure or "")


@pytest.mark.parametrize(
    ("shift_mm", "turn_deg", "why"),
    [(15.0, 0.0, "too far"), (-12.0, 0.0, "too close"), (0.0, 40.0, "wrong direction")],
)
def test_a_placement_off_the_stated_relation_is_a_place_failure(
    shift_mm: float, turn_deg: float, why: str
) -> None:
    world = desk()
    _, grounded = place_five(world)
    ((_, place),) = grounded.pairs()
    ref = world.block(block(world, "="))
    u = np.array(place.direction)
    t = math.radians(turn_deg)
    u = np.array([math.cos(t) * u[0] - math.sin(t) * u[1], math.sin(t) * u[0] + math.cos(t) * u[1]])
    at = np.array([ref.x, ref.y]) * 1000 + (place.distance_mm + shift_mm) * u
    # Clear of the reference (no knocking in this test), wherever it lands.
    put(world, "5", float(at[0]), float(at[1]))
    verdict = verify(world, grounded)
    assert verdict.failure == "Place" and verdict.recoverable, why
    assert verdict.failed_pairs == [0] and verdict.redo(grounded) == [0]
    assert "outside the tolerance 25° / ±10 mm" in verdict.detail


def test_a_knocked_neighbour_is_a_pick_failure_and_cannot_be_retried() -> None:
    world = desk()
    _, grounded = place_five(world)
    ((_, place),) = grounded.pairs()
    put(world, "5", place.x_mm, place.y_mm)
    two = world.block(block(world, "2"))
    put(world, "2", two.x * 1000 + 4.0, two.y * 1000)  # nudged within the tolerance: fine
    assert verify(world, grounded).verified
    put(world, "7", 218.0, -30.0)  # 8 mm: knocked
    verdict = verify(world, grounded)
    assert verdict.failure == "Pick" and not verdict.recoverable
    assert "should have stayed and moved 8.0 mm (tolerance 6 mm)" in verdict.detail
    del world.blocks[block(world, "7")]  # gone altogether
    assert "no longer found" in verify(world, grounded).detail


def test_objects_that_are_not_found_again_are_lost() -> None:
    world = desk()
    _, grounded = place_five(world)
    del world.blocks[block(world, "5")]
    verdict = verify(world, grounded)
    assert verdict.failure == "Lost" and not verdict.recoverable
    assert "placed object" in verdict.detail and "not found again" in verdict.detail


def test_an_execution_error_comes_first_and_a_missed_grasp_is_retried() -> None:
    world = desk()
    _, grounded = place_five(world)
    pick, _ = grounded.targets
    report = ExecutionReport(
        records=[ActionRecord(pick, None, 0.1, "closed on nothing")],
        error="closed on nothing",
        kind="grasp",
        failed_action=0,
        stop="stopped",
    )
    put(world, "5", 223.0, 50.0)  # the fingers nudged it; it is still in the tray
    verdict = verify(world, grounded, report)
    assert verdict.failure == "Grasp" and verdict.recoverable and verdict.failed_pairs == [0]
    assert verdict.detail.startswith("execution: closed on nothing")
    retry = retry_plan(grounded, verdict)
    assert retry.actions == five_right_of_equals(world, observe_world(world, CAL))
    arm_failure = replace(report, kind="arm", error="serial error")
    assert verify(world, grounded, arm_failure).failure == "Arm"
    assert not verify(world, grounded, arm_failure).recoverable


def test_a_retry_repeats_the_pairs_that_depend_on_a_repeated_one() -> None:
    world = desk()
    seen = observe_world(world, CAL)
    ids = {s: seen.id_of(block(world, s)) for s in "=57"}
    plan = Plan(
        reasoning="",
        goal="",
        actions=[
            PickAction(type="pick", target_id=ids["5"]),
            PlaceAction(type="place", reference_id=ids["="], relative_pos="right", offset_scale=1),
            PickAction(type="pick", target_id=ids["7"]),
            PlaceAction(type="place", reference_id=ids["5"], relative_pos="right", offset_scale=1),
        ],
    )
    grounded = GROUNDER.ground(plan, seen.map)
    (_, first), (_, second) = grounded.pairs()
    put(world, "5", first.x_mm + 14.0, first.y_mm)  # the first is off …
    put(world, "7", second.x_mm, second.y_mm)  # … the second where planned
    verdict = verify(world, grounded)
    assert verdict.failed_pairs == [0] and verdict.redo(grounded) == [0, 1]
    assert len(retry_plan(grounded, verdict).actions) == 4


# --- closed loop on the emulated arm -----------------------------------------------------


class Slipping(WorldHooks):
    """The first release lands ``shift_mm`` off the tool point (a block slipping out)."""

    def __init__(self, world: World, shift_mm: tuple[float, float]) -> None:
        super().__init__(world)
        self.shift_mm = shift_mm
        self.slips = 1

    def on_gripper_open(self, tcp: FirmwarePose) -> None:
        if self.slips and self.world.held_block is not None:
            self.slips -= 1
            tcp = replace(tcp, x=tcp.x + self.shift_mm[0], y=tcp.y + self.shift_mm[1])
        super().on_gripper_open(tcp)


@pytest.fixture
async def rig(shared_rig: SimRig) -> SimRig:
    await shared_rig.reset(World.from_calibration(CAL), rate=50.0)
    return shared_rig


def bind(rig: SimRig, hooks: WorldHooks) -> None:
    """Route the emulator's gripper through ``hooks`` (for this test only)."""
    rig.arm.emulator.set_hooks(hooks)
    rig.hooks = hooks


@pytest.fixture
def restore_hooks(shared_rig: SimRig) -> Iterator[None]:
    hooks = shared_rig.hooks
    yield
    shared_rig.arm.emulator.set_hooks(hooks)
    shared_rig.hooks = hooks


async def run_step(
    rig: SimRig, world: World, plan_map: ObjectMap, plan: Plan, retries: int
) -> tuple[ControllerStep, object]:
    step = rig.controller(world, max_retries=retries)
    return step, await step.run(plan, plan_map)


async def test_a_clean_run_verifies_at_the_first_attempt(rig: SimRig) -> None:
    world = desk(Physics(placement_noise_m=0.0))
    rig.hooks.world = world
    seen, grounded = place_five(world)
    result = await rig.controller(world).run(grounded.plan, seen.map)
    assert result.outcome.verified and result.outcome.attempts == 1, result.outcome.detail
    assert result.recovery is None and result.rejection is None
    assert result.to_json()["attempts"][0]["execution"]["ok"]


@pytest.mark.usefixtures("restore_hooks")
async def test_a_slipped_placement_is_caught_and_a_retry_recovers_it(rig: SimRig) -> None:
    for retries in (0, 2):
        world = desk(Physics(placement_noise_m=0.0))
        seen, grounded = place_five(world)
        ((_, place),) = grounded.pairs()
        away = np.array(place.direction) * 16.0  # further from the reference: nothing knocked
        bind(rig, Slipping(world, (float(away[0]), float(away[1]))))
        await rig.reset(world)
        result = await rig.controller(world, max_retries=retries).run(grounded.plan, seen.map)
        first = result.attempts[0].verdict
        assert first is not None and first.failure == "Place" and first.recoverable
        if retries == 0:
            assert not result.outcome.verified and result.outcome.failure == "Place"
            assert result.recovery == "gripper opened, arm at the observation pose"
        else:
            assert result.outcome.verified and result.outcome.attempts == 2
            five = world.block(block(world, "5"))
            assert math.dist((five.x * 1000, five.y * 1000), (place.x_mm, place.y_mm)) < 1.0


async def test_a_missed_grasp_is_retried_from_the_refreshed_map(rig: SimRig) -> None:
    world = desk(Physics(placement_noise_m=0.0))
    rig.hooks.world = world
    stale, grounded = place_five(world)
    five = world.block(block(world, "5"))
    put(world, "5", five.x * 1000, five.y * 1000 + 13.0)  # bumped after the observation
    result = await rig.controller(world, max_retries=2).run(grounded.plan, stale.map)
    first = result.attempts[0]
    assert first.report.kind == "grasp" and first.verdict is not None
    assert first.verdict.failure == "Grasp"
    assert result.outcome.verified and result.outcome.attempts == 2, result.outcome.detail
    assert world.held_block is None


@pytest.mark.usefixtures("restore_hooks")
async def test_a_pushed_neighbour_is_a_pick_failure_and_ends_in_recovery(rig: SimRig) -> None:
    world = desk(Physics(placement_noise_m=0.0, push_neighbours=True))
    seen, grounded = place_five(world)
    ((_, place),) = grounded.pairs()
    towards = -np.array(place.direction) * 13.0  # onto the reference, which gets pushed
    bind(rig, Slipping(world, (float(towards[0]), float(towards[1]))))
    await rig.reset(world)
    equals = replace(world.block(block(world, "=")))
    result = await rig.controller(world, max_retries=2).run(grounded.plan, seen.map)
    assert not result.outcome.verified and result.outcome.failure == "Pick"
    assert result.outcome.attempts == 1  # nothing a retry could undo
    assert "recovery: gripper opened" in result.outcome.detail
    pushed = world.block(equals.id)
    assert math.dist((pushed.x, pushed.y), (equals.x, equals.y)) > 0.006  # it really moved


async def test_with_placement_noise_every_verdict_matches_the_worlds_truth(rig: SimRig) -> None:
    """σ 8 mm / 10° releases, seeded: judged from the world itself — the placed block's
    distance and direction from the reference block, and how far the others moved — each
    trial must get the verifier's verdict, and the noise must produce both failure kinds."""
    physics = Physics(placement_noise_m=0.008, placement_yaw_noise_rad=math.radians(10.0))
    right = CAL.image_axes_on_table((0.155, -0.02))[0]
    labels: list[str | None] = []
    for seed in range(8):
        world = desk(physics, seed)
        before = world.copy()
        seen, grounded = place_five(world)
        ((_, place),) = grounded.pairs()
        await rig.reset(world)
        result = await rig.controller(world, max_retries=0).run(grounded.plan, seen.map)
        five, ref = world.block(block(world, "5")), world.block(block(world, "="))
        v = np.array([five.x - ref.x, five.y - ref.y]) * 1000
        angle = math.degrees(math.acos(float(v @ right) / float(np.linalg.norm(v))))
        knocked = [
            b.id
            for b in before
            if b.symbol != "5"
            and math.dist((b.x, b.y), (world.block(b.id).x, world.block(b.id).y)) > 0.006
        ]
        placed_ok = abs(float(np.linalg.norm(v)) - place.distance_mm) <= 10.0 and angle <= 25.0
        truth = "Pick" if knocked else None if placed_ok else "Place"
        assert result.outcome.failure == truth, (seed, result.outcome, knocked, angle)
        labels.append(truth)
    assert {"Place", "Pick", None} <= set(labels), labels


def test_the_trial_plan_and_truth_of_a_scenario() -> None:
    scenario = next(s for s in suite("sim40", CAL) if s.solvable and len(s.expected_result) > 1)
    world = scenario.final_world(0)
    seen = observe_world(world, CAL)
    plan = completion_plan(scenario, world, seen)
    assert len(plan.actions) == 2 * len(scenario.expected_result)
    # Before anything moved: the row lacks its result, each result block is still in the tray.
    placed = [seen.block_of[a.target_id] for a in plan.actions if isinstance(a, PickAction)]
    truth = world_truth(scenario, world, world, placed, CAL, CONFIG.arm)
    assert truth.reads == scenario.expression and not truth.success(10.0, 25.0)
    assert all(abs(d) > 10.0 for d, _ in truth.relations) and not truth.knocked
    done = world.copy()
    for block_id, slot in zip(placed, scenario.result_slots, strict=True):
        done.move_block(block_id, slot)
    truth = world_truth(scenario, world, done, placed, CAL, CONFIG.arm)
    assert truth.reads == scenario.expression + scenario.expected_result
    assert truth.success(10.0, 25.0), truth
    assert isinstance(Config(arm=ArmConfig(max_retries=0)).arm.max_retries, int)


@pytest.mark.parametrize(("missing", "failure"), [("=", "Lost"), ("2", "Pick")])
@pytest.mark.parametrize("bad_looks", [1, 2])
async def test_a_block_missed_on_one_look_is_looked_for_again(
    rig: SimRig, missing: str, failure: str, bad_looks: int
) -> None:
    """The first observation after a clean place misses a block (as a noisy frame can merge
    two touching ones): the reference "=" (Lost) or the "2" that should have stayed (Pick).
    A second look decides; missed on both looks, the failure stands."""
    world = desk(Physics(placement_noise_m=0.0))
    rig.hooks.world = world
    seen, grounded = place_five(world)
    step = rig.controller(world)
    looks = 0

    async def observe() -> ObjectMap:
        nonlocal looks
        looks += 1
        truth = rig.observe(world).map
        if looks > bad_looks:
            return truth
        gone = next(i for i, o in truth.objects.items() if o.symbol == missing)
        return ObjectMap({i: o for i, o in truth.objects.items() if i != gone})

    step.observe = observe
    result = await step.run(grounded.plan, seen.map)
    first = result.attempts[0]
    assert looks == 2 and first.second_look and result.to_json()["attempts"][0]["second_look"]
    if bad_looks == 1:
        assert result.outcome.verified, result.outcome.detail
    else:
        assert result.outcome.failure == failure and "found" in result.outcome.detail
