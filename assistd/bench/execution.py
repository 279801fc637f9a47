"""``assistd bench execution``: the robot phase in the simulator, trial by trial.

Every trial is one solvable decision point of a scenario suite: the world after the person's
actions, the plan a correct planner would send (pick each result block from the tray, place
it right of ``=``, then right of the previous digit), and one :class:`ControllerStep` run on
the emulated arm — the real ``pymycobot.MyCobot280`` on the emulator's pty, the world bound to
its gripper, the arm on an accelerated clock — observed by the simulator's ground-truth parser
(:func:`~assistd.sim.true_object_map.observe_world`). Each trial runs twice from the same
seed, without and with retries, so the two differ only in the retries.

Besides the verifier's verdict, each trial is scored on the world's own truth
(:func:`world_truth`): the work area reads as the completed expression, each result block is
adjacent right of the block before it within the verification tolerances, and no block the
plan did not move moved beyond the moved tolerance — the same criteria, on the true poses,
without the parser and the matching.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from assistd.arms.mycobot import MyCobotSettings
from assistd.arms.sim import SimArm, WorldHooks, open_sim_arm
from assistd.config import ArmConfig, CalibrationConfig, Config
from assistd.execution.clearance_guard import IsClear
from assistd.execution.executor import Executor
from assistd.execution.grounding import Grounder
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import Primitives
from assistd.execution.safety_limits import SafetyLimits
from assistd.execution.verify import Verifier, VerifySettings
from assistd.geometry.calibration import DEFAULT_DIR, Calibration, load_default
from assistd.loop.controller_step import ControllerStep, StepResult
from assistd.sim.clock import RateClock
from assistd.sim.firmware import FirmwareFaults
from assistd.sim.scenario import Scenario
from assistd.sim.scenarios import suite
from assistd.sim.true_object_map import ObservedMap, observe_world
from assistd.sim.world import Physics, World
from assistd.types import Action, ObjectMap, PickAction, PlaceAction, Plan

FAST_SETTINGS = MyCobotSettings(poll_interval_s=0.01, gripper_settle_s=0.05, stall_s=0.2)
"""Driver polling fast enough for an accelerated emulator."""


def sim_config() -> Config:
    return Config(arm=ArmConfig(kind="sim"), calibration=CalibrationConfig(dir=DEFAULT_DIR))


@dataclass
class SimRig:
    """A connected sim arm on an accelerated clock, its gripper bound to a world."""

    arm: SimArm
    clock: RateClock
    hooks: WorldHooks
    config: Config
    calibration: Calibration

    @classmethod
    async def open(
        cls,
        config: Config | None = None,
        *,
        rate: float = 20.0,
        settings: MyCobotSettings = FAST_SETTINGS,
        calibration: Calibration | None = None,
    ) -> SimRig:
        config = config or sim_config()
        cal = calibration or load_default()
        clock = RateClock(rate)
        hooks = WorldHooks(World.from_calibration(cal))
        arm = open_sim_arm(config.arm, settings=settings, hooks=hooks, clock=clock)
        await arm.connect()
        return cls(arm, clock, hooks, config, cal)

    async def reset(self, world: World, *, rate: float | None = None) -> None:
        """Faults off, arm stopped, gripper open, at the observation pose; then bind ``world``."""
        self.arm.emulator.faults = FirmwareFaults()
        if rate is not None:
            self.clock.set_rate(rate)
        await self.arm.stop()
        await self.arm.open_gripper(100)
        await self.arm.home(100)
        self.hooks.world = world

    def observe(
        self, world: World, noise_mm: float = 0.0, rng: np.random.Generator | None = None
    ) -> ObservedMap:
        return observe_world(world, self.calibration, noise_mm=noise_mm, rng=rng)

    def controller(
        self,
        world: World,
        *,
        max_retries: int | None = None,
        is_clear: IsClear | None = None,
        motion: MotionConfig | None = None,
    ) -> ControllerStep:
        """Grounding, execution and verification on this rig, observing ``world``."""
        config = self.config
        grounder = Grounder.from_config(config, calibration=self.calibration)
        limits = SafetyLimits.from_workspace(self.calibration.workspace, config.safety)
        primitives = Primitives.from_config(
            self.arm, limits, config.safety, motion or MotionConfig.from_config(config.arm)
        )
        executor = Executor(self.arm, primitives, is_clear=is_clear)
        verifier = Verifier(grounder.geometry, VerifySettings.from_config(config.arm))

        async def observe() -> ObjectMap:
            return self.observe(world).map

        retries = config.arm.max_retries if max_retries is None else max_retries
        return ControllerStep(grounder, executor, verifier, observe, max_retries=retries)

    async def close(self) -> None:
        await self.arm.close()


def completion_plan(scenario: Scenario, world: World, observed: ObservedMap) -> Plan:
    """What a correct planner sends for a solvable scenario: its result, right of ``=``."""
    row = world.reading_order(world.blocks_in("work_area"))
    reference = observed.id_of(row[-1].id)
    tray = world.reading_order(world.blocks_in("candidate_tray"))
    used: set[int] = set()
    actions: list[Action] = []
    for symbol in scenario.expected_result:
        block = next(b for b in tray if b.symbol == symbol and b.id not in used)
        used.add(block.id)
        target = observed.id_of(block.id)
        actions.append(PickAction(type="pick", target_id=target))
        actions.append(
            PlaceAction(
                type="place", reference_id=reference, relative_pos="right", offset_scale=1.0
            )
        )
        reference = target
    return Plan(
        reasoning="complete the expression", goal=f"= {scenario.expected_result}", actions=actions
    )


@dataclass
class Truth:
    """How the world really ended up."""

    reads: str
    expected: str
    relations: list[tuple[float, float]]
    """Per result block: (distance error mm, angle °) from the block before it in the row
    (``=``, then the previous digit), against adjacent at the configured gap, image-right."""
    knocked: list[int]
    """World IDs of blocks the plan did not move that moved beyond the tolerance."""

    def success(self, distance_tolerance_mm: float, angle_tolerance_deg: float) -> bool:
        return (
            self.reads == self.expected
            and not self.knocked
            and all(
                abs(d) <= distance_tolerance_mm and a <= angle_tolerance_deg
                for d, a in self.relations
            )
        )


def world_truth(
    scenario: Scenario,
    before: World,
    after: World,
    placed: list[int],
    calibration: Calibration,
    config: ArmConfig,
) -> Truth:
    """Score ``after`` on the world's own poses (world IDs; ``placed`` in plan order): the
    row reads right, each result block is adjacent (``place_gap_mm``) right of the block
    before it within the verification tolerances, and nothing else moved beyond
    ``verify_moved_tolerance_mm`` — the verifier's criteria, without its parser or matching."""
    row = [b.id for b in before.reading_order(before.blocks_in("work_area"))]
    relations = []
    for previous, current in zip([row[-1], *placed], placed, strict=False):
        a, b = after.block(previous), after.block(current)
        v = np.array([b.x - a.x, b.y - a.y]) * 1000.0
        right, _ = calibration.image_axes_on_table((a.x, a.y))
        distance = float(np.linalg.norm(v))
        cos = float(v @ right) / max(distance, 1e-9)
        angle = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
        nominal = (a.size + b.size) * 500.0 + config.place_gap_mm
        relations.append((distance - nominal, angle))
    moved = set(placed)
    knocked = [
        b.id
        for b in before
        if b.id not in moved
        and math.dist((b.x, b.y), (after.block(b.id).x, after.block(b.id).y)) * 1000.0
        > config.verify_moved_tolerance_mm
    ]
    return Truth(
        after.read("work_area"), scenario.expression + scenario.expected_result, relations, knocked
    )


def perturb_grasps(
    observed: ObservedMap,
    ids: set[int],
    sigma_mm: float,
    rng: np.random.Generator,
    cal: Calibration,
) -> ObjectMap:
    """``observed.map`` with the grasp points of ``ids`` moved by N(0, σ) on the table: a
    parser's grasp-proposal error, the layout (centroids) untouched."""
    objects = dict(observed.map.objects)
    for i in ids:
        obj = objects[i]
        base = cal.camera_to_base(np.asarray(obj.grasp.point_cam))
        base[:2] += rng.normal(0.0, sigma_mm / 1000.0, 2)
        cam = cal.base_to_camera(base)
        point = (float(cam[0]), float(cam[1]), float(cam[2]))
        objects[i] = replace(obj, grasp=replace(obj.grasp, point_cam=point))
    return ObjectMap(objects)


@dataclass
class TrialResult:
    scenario: str
    seed: int
    retries: int
    step: StepResult
    truth: Truth
    seconds: float

    @property
    def grounded(self) -> bool:
        return self.step.rejection is None


async def run_trial(
    rig: SimRig,
    scenario: Scenario,
    *,
    seed: int,
    physics: Physics,
    max_retries: int,
    grasp_error_mm: float = 0.0,
) -> TrialResult:
    """One trial; ``grasp_error_mm`` perturbs the grasp proposals of the blocks to pick in the
    map the plan is grounded on (verification observes exactly)."""
    world = scenario.final_world(seed)
    world.physics = physics
    before = world.copy()
    await rig.reset(world)
    observed = rig.observe(world)
    plan = completion_plan(scenario, world, observed)
    picks = [a.target_id for a in plan.actions if isinstance(a, PickAction)]
    plan_map = observed.map
    if grasp_error_mm > 0:
        rng = np.random.default_rng([seed, 7])
        plan_map = perturb_grasps(observed, set(picks), grasp_error_mm, rng, rig.calibration)
    start = time.monotonic()
    step = await rig.controller(world, max_retries=max_retries).run(plan, plan_map)
    seconds = time.monotonic() - start
    placed = [observed.block_of[i] for i in picks]
    truth = world_truth(scenario, before, world, placed, rig.calibration, rig.config.arm)
    return TrialResult(scenario.id, seed, max_retries, step, truth, seconds)


@dataclass
class Condition:
    name: str
    physics: Physics
    grasp_error_mm: float = 0.0
    results: dict[int, list[TrialResult]] = field(default_factory=dict)
    """By max_retries."""


def _summary(condition: Condition, arm: ArmConfig) -> dict[str, Any]:
    tolerances = (arm.verify_distance_tolerance_mm, arm.verify_angle_tolerance_deg)
    out: dict[str, Any] = {"physics": condition.name}
    for retries, results in sorted(condition.results.items()):
        executed = [r for r in results if r.grounded]
        verified = [r for r in executed if r.step.outcome.verified]
        true_ok = [r for r in executed if r.truth.success(*tolerances)]
        agree = sum(r.step.outcome.verified == r.truth.success(*tolerances) for r in executed)
        failures = Counter(r.step.outcome.failure for r in executed if not r.step.outcome.verified)
        rejected = Counter(_refusal(r.step.rejection or "") for r in results if not r.grounded)
        attempts = [r.step.outcome.attempts for r in verified]
        out[f"retries_{retries}"] = {
            "trials": len(results),
            "refused_by_grounding": dict(rejected),
            "executed": len(executed),
            "verified": len(verified),
            "success_rate": round(len(verified) / len(executed), 3) if executed else None,
            "true_success": len(true_ok),
            "verifier_agrees_with_truth": f"{agree}/{len(executed)}",
            "failures": {str(k): v for k, v in failures.items()},
            "mean_attempts_when_verified": round(sum(attempts) / len(attempts), 2)
            if attempts
            else None,
            "mean_seconds": round(sum(r.seconds for r in executed) / len(executed), 2)
            if executed
            else None,
        }
    return out


def _refusal(reason: str) -> str:
    if "arm's reach" in reason:
        return "reach"
    if "finger" in reason or "not clear" in reason:
        return "clearance"
    return "other"


DEFAULT_CONDITIONS: tuple[Condition, ...] = (
    Condition("default physics (σ 1.5 mm placement noise)", Physics()),
    Condition("grasp proposals off by σ 12 mm", Physics(), grasp_error_mm=12.0),
    Condition(
        "loose release (σ 4 mm, 5° placement noise)",
        Physics(placement_noise_m=0.004, placement_yaw_noise_rad=math.radians(5.0)),
    ),
    Condition(
        "slippery release (σ 8 mm, 10° placement noise)",
        Physics(placement_noise_m=0.008, placement_yaw_noise_rad=math.radians(10.0)),
    ),
)


async def bench_execution(
    *,
    suite_name: str = "sim40",
    seeds: Sequence[int] = (0,),
    retries: Sequence[int] = (0, 2),
    conditions: Sequence[Condition] = DEFAULT_CONDITIONS,
    rate: float = 20.0,
    limit: int | None = None,
) -> dict[str, Any]:
    """Success rate of the robot phase with and without retries (see the module docstring)."""
    cal = load_default()
    scenarios = [s for s in suite(suite_name, cal) if s.solvable][:limit]
    rig = await SimRig.open(rate=rate, calibration=cal)
    start = time.monotonic()
    try:
        summaries = []
        for spec in conditions:
            condition = Condition(spec.name, spec.physics, spec.grasp_error_mm)
            for n in retries:
                condition.results[n] = [
                    await run_trial(
                        rig,
                        sc,
                        seed=seed,
                        physics=replace(spec.physics),
                        max_retries=n,
                        grasp_error_mm=spec.grasp_error_mm,
                    )
                    for sc in scenarios
                    for seed in seeds
                ]
            summaries.append(_summary(condition, rig.config.arm))
    finally:
        await rig.close()
    return {
        "suite": suite_name,
        "scenarios": len(scenarios),
        "seeds": list(seeds),
        "clock_rate": rate,
        "wall_seconds": round(time.monotonic() - start, 1),
        "conditions": summaries,
    }
