"""Motion primitives on an arm: pick, place and recover, safety-checked and people-aware.

Each primitive is planned whole (:mod:`assistd.execution.motion_plan`), every step checked by
:class:`~assistd.execution.safety_limits.SafetyLimits` before the first command is sent and
again right before each, and run step by step under a
:class:`~assistd.execution.clearance_guard.ClearanceGuard`. A pick whose gripper closed on
nothing opens again, lifts back out and raises :class:`GraspFailed`, so recovery never starts
from down among the blocks. What each step did and how long it took is the
:class:`PrimitiveResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypedDict

from assistd.arms.base import Angles, Arm, Grip, Pose
from assistd.config import SafetyConfig
from assistd.errors import ArmError
from assistd.execution.clearance_guard import ClearanceGuard, IsClear
from assistd.execution.motion_plan import (
    MotionConfig,
    Spot,
    Step,
    plan_pick,
    plan_place,
    plan_recover,
)
from assistd.execution.safety_limits import SafetyLimits
from assistd.logs import get_logger

if TYPE_CHECKING:
    from typing_extensions import Unpack  # typing's from Python 3.11

log = get_logger("assistd.primitives")


class GraspFailed(ArmError):
    """The gripper closed on nothing: the Pick failure of the paper's taxonomy at its source."""


async def _always_clear() -> bool:
    return True


PlanAt = Callable[[Spot, MotionConfig, float | None], list[Step]]
""":func:`~assistd.execution.motion_plan.plan_pick` or ``plan_place``."""


class SpotOptions(TypedDict, total=False):
    """The keyword options of :meth:`Primitives.plan_pick` and :meth:`Primitives.plan_place`."""

    yaw_deg: float | None
    """The downward gripper's yaw (rz); None: the motion settings' ``gripper_yaw_deg``."""
    opening_mm: float | None
    """How far the jaws open (before a pick, to release a place); None opens fully."""


class PrimitiveOptions(SpotOptions, total=False):
    """The keyword options of :meth:`Primitives.pick` and :meth:`Primitives.place`."""

    is_clear: IsClear | None
    """Watched during every step: while it says False the arm stops and waits (see
    :class:`ClearanceGuard`); None, or ``pause_on_people`` off: never."""


@dataclass(frozen=True, slots=True)
class StepRecord:
    step: Step
    seconds: float
    result: str


@dataclass
class PrimitiveResult:
    """What a primitive did, step by step (the execution log of the session record)."""

    name: str
    target: tuple[float, float]
    steps: list[StepRecord] = field(default_factory=list)
    grip: Grip | None = None
    seconds: float = 0.0
    pauses: int = 0

    def __str__(self) -> str:
        x, y = self.target
        where = "" if math.isnan(x) else f" at ({x:.1f}, {y:.1f}) mm"
        head = f"{self.name}{where}: {self.seconds:.2f} s, {len(self.steps)} steps" + (
            f", paused {self.pauses}×" if self.pauses else ""
        )
        lines = [f"  {r.step.label:<8} {r.seconds:6.2f} s  {r.result}" for r in self.steps]
        return "\n".join([head, *lines])


class Primitives:
    """Pick and place on one arm, under one set of safety limits and motion settings."""

    def __init__(
        self,
        arm: Arm,
        limits: SafetyLimits,
        motion: MotionConfig | None = None,
        *,
        clear_timeout_s: float = 20.0,
        pause_on_people: bool = True,
    ) -> None:
        self.arm = arm
        self.limits = limits
        self.motion = motion or MotionConfig()
        self.clear_timeout_s = clear_timeout_s
        self.pause_on_people = pause_on_people

    @classmethod
    def from_config(
        cls,
        arm: Arm,
        limits: SafetyLimits,
        safety: SafetyConfig,
        motion: MotionConfig | None = None,
    ) -> Primitives:
        return cls(
            arm,
            limits,
            motion,
            clear_timeout_s=safety.human_clear_timeout_s,
            pause_on_people=safety.pause_on_human_motion,
        )

    def plan_pick(self, x_mm: float, y_mm: float, **spot: Unpack[SpotOptions]) -> list[Step]:
        return self._plan(plan_pick, x_mm, y_mm, **spot)

    def plan_place(self, x_mm: float, y_mm: float, **spot: Unpack[SpotOptions]) -> list[Step]:
        return self._plan(plan_place, x_mm, y_mm, **spot)

    def _plan(
        self,
        plan: PlanAt,
        x_mm: float,
        y_mm: float,
        *,
        yaw_deg: float | None = None,
        opening_mm: float | None = None,
    ) -> list[Step]:
        return self._checked(plan(self._spot(x_mm, y_mm, yaw_deg), self.motion, opening_mm))

    def _spot(self, x_mm: float, y_mm: float, yaw_deg: float | None) -> Spot:
        yaw = self.motion.gripper_yaw_deg if yaw_deg is None else yaw_deg
        return Spot(x_mm, y_mm, self.limits.table_z_mm, yaw)

    def _checked(self, steps: list[Step]) -> list[Step]:
        for step in steps:
            self.limits.check(step)
        return steps

    async def pick(
        self, x_mm: float, y_mm: float, **options: Unpack[PrimitiveOptions]
    ) -> PrimitiveResult:
        """Pick the object at (x, y); :class:`GraspFailed` if the gripper closed on nothing."""
        return await self._primitive("pick", plan_pick, x_mm, y_mm, **options)

    async def place(
        self, x_mm: float, y_mm: float, **options: Unpack[PrimitiveOptions]
    ) -> PrimitiveResult:
        """Put what the gripper holds down at (x, y) and retreat to the observation pose."""
        return await self._primitive("place", plan_place, x_mm, y_mm, **options)

    async def _primitive(
        self,
        name: str,
        plan: PlanAt,
        x_mm: float,
        y_mm: float,
        *,
        is_clear: IsClear | None = None,
        **spot: Unpack[SpotOptions],
    ) -> PrimitiveResult:
        steps = self._plan(plan, x_mm, y_mm, **spot)  # SafetyViolation before anything moves
        return await self._execute(name, (x_mm, y_mm), steps, is_clear)

    async def run(
        self,
        name: str,
        target: tuple[float, float],
        steps: Sequence[Step],
        *,
        is_clear: IsClear | None = None,
    ) -> PrimitiveResult:
        """Run steps planned elsewhere (grounding plans whole primitives ahead), checked
        against these limits again first; a ``close`` that grasps nothing fails as in
        :meth:`pick`."""
        return await self._execute(name, target, self._checked(list(steps)), is_clear)

    async def recover(self, *, is_clear: IsClear | None = None) -> PrimitiveResult:
        """Open the gripper fully and retreat to the observation pose (after a failure)."""
        steps = self._checked(plan_recover(self.motion))
        return await self._execute("recover", (float("nan"), float("nan")), steps, is_clear)

    async def _execute(
        self,
        name: str,
        target: tuple[float, float],
        steps: Sequence[Step],
        is_clear: IsClear | None,
    ) -> PrimitiveResult:
        watch = is_clear if (is_clear is not None and self.pause_on_people) else _always_clear
        guard = ClearanceGuard(
            self.arm, watch, timeout_s=self.clear_timeout_s, poll_s=self.motion.clear_poll_s
        )
        result = PrimitiveResult(name, target)
        start = time.monotonic()
        log.info("primitive start", primitive=name, target=list(target), arm=str(self.arm))
        try:
            for step in steps:
                outcome = await self._run_step(guard, step, result)
                if step.kind == "close" and isinstance(outcome, Grip) and not outcome.holding:
                    await self._missed(guard, steps, result, outcome)
        finally:
            result.seconds = time.monotonic() - start
            result.pauses = guard.pauses
        log.info("primitive done", primitive=name, seconds=round(result.seconds, 2))
        return result

    async def _missed(
        self, guard: ClearanceGuard, steps: Sequence[Step], result: PrimitiveResult, grip: Grip
    ) -> None:
        """Closed on nothing: open, lift back to the (already checked) lift pose, fail."""
        lift = next(s for s in steps if s.label == "lift")
        opened = next(s for s in steps if s.kind == "open")
        reopen = Step("open", "reopen", self.motion.gripper_speed, width_mm=opened.width_mm)
        await self._run_step(guard, reopen, result)
        await self._run_step(guard, lift, result)
        x, y = result.target
        raise GraspFailed(
            f"{self.arm}: pick at ({x:.1f}, {y:.1f}) mm: the gripper closed on nothing "
            f"({grip}); lifted back to {lift.pose}"
        )

    async def _run_step(
        self, guard: ClearanceGuard, step: Step, result: PrimitiveResult
    ) -> Pose | Angles | Grip:
        self.limits.check(step)  # again, right before sending: cheap, and plans can be edited
        start = time.monotonic()
        outcome = await guard.run(step.label, lambda: self._send(step))
        seconds = time.monotonic() - start
        result.steps.append(StepRecord(step, seconds, _describe(outcome)))
        if step.kind == "close" and isinstance(outcome, Grip):
            result.grip = outcome
        log.debug("step done", step=step.label, seconds=round(seconds, 3), result=str(outcome))
        return outcome

    async def _send(self, step: Step) -> Pose | Angles | Grip:
        if step.kind == "move":
            assert step.pose is not None
            return await self.arm.move_to(step.pose, step.speed, linear=step.linear)
        if step.kind == "open":
            return await self.arm.open_gripper(step.speed, step.width_mm)
        if step.kind == "close":
            return await self.arm.close_gripper(step.speed)
        return await self.arm.home(step.speed)


def _describe(outcome: Pose | Angles | Grip) -> str:
    if isinstance(outcome, tuple):
        return "angles [" + ", ".join(f"{a:.1f}" for a in outcome) + "]"
    return str(outcome)
