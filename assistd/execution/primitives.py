"""Motion primitives: pick and place as planned, safety-checked, people-aware step sequences.

``pick(x, y)``
    open → above (approach height, joint move) → descend (grasp height, straight line) →
    close → confirm the grasp → lift (straight line). Closing on nothing opens again, lifts
    back out and raises :class:`GraspFailed`, so recovery never starts from down among the
    blocks.
``place(x, y)``
    above → descend (release height, straight line) → open → lift (straight line) → retreat to
    the observation pose (:meth:`Arm.home`, outside the camera's view of the work area).
``recover()``
    open → retreat to the observation pose: after a failure, leave nothing in the gripper and
    the camera's view clear.

The opens of pick and place take an optional ``opening_mm``: the jaws then open only that far
(the object's width plus a clearance, from grounding), so open fingers fit between
neighbouring blocks instead of sweeping into them.

Heights are above the table (``table_z`` from the calibration); the gripper points straight
down with the configured yaw. A whole primitive is planned first and every step checked by
:class:`SafetyLimits` (envelope box, minimum height above the table, speed limit) before the
first command is sent: a violation raises :class:`SafetyViolation` naming the pose and the
limit, and the arm has not moved. The observation pose is a fixed, joint-space pose outside the
envelope by design (out of the camera's view); only its speed is checked.

People. Each step runs under a :class:`ClearanceGuard` watching an ``is_clear()`` coroutine
(the monitor's activity signal). A person moving in the workspace **stops** the arm — a stop,
not a firmware pause: stop is the one command every firmware honours, it clears the motion
queue, and nothing half-planned is left behind — then the guard waits for the workspace to
clear and re-sends the interrupted step from where the arm stands (a straight-line step stays
on its line), or gives up after ``clear_timeout_s`` with :class:`WorkspaceOccupied`.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

from assistd.arms.base import Angles, Arm, Grip, Pose
from assistd.config import ArmConfig, SafetyConfig
from assistd.errors import ArmError
from assistd.geometry.calibration import BoxEnvelope, PolygonEnvelope, WorkspaceFile
from assistd.logs import get_logger

log = get_logger("assistd.primitives")

T = TypeVar("T")
IsClear = Callable[[], Awaitable[bool]]
"""True while no person is moving in the workspace."""


class MotionConfig(BaseModel):
    """Heights (mm above the table), speeds (pymycobot 1–100) and the gripper's yaw.

    Defaults suit the paper's 30 mm number blocks and the 280's adaptive gripper: the tool
    point closes 15 mm above the table (half-way up a block) and releases 2 mm higher, so a
    carried block is let go just above the table instead of being pressed into it."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    approach_height_mm: float = Field(default=80.0, gt=0)
    """Travel height above a target: clears 30 mm blocks with a carried block below the jaws."""
    grasp_height_mm: float = Field(default=15.0, gt=0)
    lift_height_mm: float = Field(default=80.0, gt=0)
    place_height_mm: float = Field(default=17.0, gt=0)
    travel_speed: int = Field(default=40, ge=1, le=100)
    """Joint moves between targets and to the observation pose."""
    descend_speed: int = Field(default=20, ge=1, le=100)
    """Straight-line moves down to and up from the table (also with a block held)."""
    gripper_speed: int = Field(default=50, ge=1, le=100)
    gripper_yaw_deg: float = 0.0
    """rz of the downward gripper. 0 closes the jaws along base x, across the expression row
    (which reads along base −y in the nominal calibration), so fingers never reach into the
    gaps between neighbouring blocks. Assumes the jaws close along the flange x axis."""
    clear_poll_s: float = Field(default=0.1, gt=0)
    """How often ``is_clear()`` is asked while a step runs and while waiting for people."""

    @classmethod
    def from_config(cls, arm: ArmConfig, **overrides: Any) -> MotionConfig:
        """The ``[arm]`` section's heights and speeds (``arm.speed`` is the travel speed)."""
        values: dict[str, Any] = {
            "approach_height_mm": arm.approach_height_mm,
            "grasp_height_mm": arm.grasp_height_mm,
            "lift_height_mm": arm.lift_height_mm,
            "place_height_mm": arm.place_height_mm,
            "travel_speed": arm.speed,
            "descend_speed": arm.descend_speed,
            "gripper_speed": arm.gripper_speed,
            "gripper_yaw_deg": arm.gripper_yaw_deg,
        }
        return cls(**(values | overrides))

    @model_validator(mode="after")
    def _heights(self) -> MotionConfig:
        low = max(self.grasp_height_mm, self.place_height_mm)
        if self.approach_height_mm < low or self.lift_height_mm < low:
            raise ValueError(
                "approach_height_mm and lift_height_mm must be at least the grasp and place "
                f"heights ({low} mm)"
            )
        return self


# --- errors -----------------------------------------------------------------------------


class SafetyViolation(ArmError):
    """A commanded pose or speed breaks a safety limit; nothing was sent."""

    def __init__(self, message: str, *, step: str, pose: Pose | None, limit: str) -> None:
        super().__init__(message)
        self.step = step
        self.pose = pose
        self.limit = limit


class GraspFailed(ArmError):
    """The gripper closed on nothing: the Pick failure of the paper's taxonomy at its source."""


class WorkspaceOccupied(ArmError):
    """A person stayed in the workspace past the timeout; the arm was stopped."""


# --- plans ------------------------------------------------------------------------------

StepKind = Literal["move", "open", "close", "home"]


@dataclass(frozen=True, slots=True)
class Step:
    kind: StepKind
    label: str
    speed: int
    pose: Pose | None = None
    linear: bool = False
    width_mm: float | None = None
    """An ``open`` step's opening; None opens fully."""

    def __str__(self) -> str:
        where = f" to {self.pose}" if self.pose is not None else ""
        how = " linear" if self.linear else ""
        wide = f" to {self.width_mm:.1f} mm" if self.width_mm is not None else ""
        return f"{self.label}: {self.kind}{wide}{where} at speed {self.speed}{how}"


def plan_pick(
    x_mm: float,
    y_mm: float,
    motion: MotionConfig,
    table_z_mm: float,
    yaw_deg: float,
    opening_mm: float | None = None,
) -> list[Step]:
    def at(height: float) -> Pose:
        return Pose.down(x_mm, y_mm, table_z_mm + height, yaw_deg)

    m = motion
    return [
        Step("open", "open", m.gripper_speed, width_mm=opening_mm),
        Step("move", "above", m.travel_speed, at(m.approach_height_mm)),
        Step("move", "descend", m.descend_speed, at(m.grasp_height_mm), linear=True),
        Step("close", "grasp", m.gripper_speed),
        Step("move", "lift", m.descend_speed, at(m.lift_height_mm), linear=True),
    ]


def plan_place(
    x_mm: float,
    y_mm: float,
    motion: MotionConfig,
    table_z_mm: float,
    yaw_deg: float,
    opening_mm: float | None = None,
) -> list[Step]:
    def at(height: float) -> Pose:
        return Pose.down(x_mm, y_mm, table_z_mm + height, yaw_deg)

    m = motion
    return [
        Step("move", "above", m.travel_speed, at(m.approach_height_mm)),
        Step("move", "descend", m.descend_speed, at(m.place_height_mm), linear=True),
        Step("open", "release", m.gripper_speed, width_mm=opening_mm),
        Step("move", "lift", m.descend_speed, at(m.lift_height_mm), linear=True),
        Step("home", "retreat", m.travel_speed),
    ]


def plan_recover(motion: MotionConfig) -> list[Step]:
    return [
        Step("open", "open", motion.gripper_speed),
        Step("home", "retreat", motion.travel_speed),
    ]


# --- safety limits ----------------------------------------------------------------------


@dataclass(frozen=True)
class SafetyLimits:
    """Where the TCP may be commanded, and how fast. Checked before anything is sent."""

    envelope: BoxEnvelope | PolygonEnvelope
    """Base frame, metres (the calibration's ``workspace.json``)."""
    table_z_mm: float
    min_height_mm: float
    """Lowest TCP height above the table."""
    max_speed: int

    @classmethod
    def from_workspace(cls, workspace: WorkspaceFile, safety: SafetyConfig) -> SafetyLimits:
        return cls(
            workspace.envelope,
            workspace.table_z * 1000.0,
            safety.min_height_above_table_mm,
            safety.max_speed,
        )

    @classmethod
    def box(
        cls,
        lo_mm: tuple[float, float, float],
        hi_mm: tuple[float, float, float],
        *,
        table_z_mm: float = 0.0,
        min_height_mm: float = 15.0,
        max_speed: int = 60,
    ) -> SafetyLimits:
        envelope = BoxEnvelope(
            kind="box",
            min=(lo_mm[0] / 1000, lo_mm[1] / 1000, lo_mm[2] / 1000),
            max=(hi_mm[0] / 1000, hi_mm[1] / 1000, hi_mm[2] / 1000),
        )
        return cls(envelope, table_z_mm, min_height_mm, max_speed)

    def check(self, step: Step) -> None:
        """Raise :class:`SafetyViolation` if ``step`` breaks a limit."""
        if step.kind in ("move", "home") and step.speed > self.max_speed:
            raise SafetyViolation(
                f"{step.label}: speed {step.speed} exceeds the safety limit {self.max_speed} "
                "(safety.max_speed)",
                step=step.label,
                pose=step.pose,
                limit="max_speed",
            )
        if step.pose is not None:
            self.check_pose(step.pose, step.label)

    def check_pose(self, pose: Pose, label: str = "pose") -> None:
        floor = self.table_z_mm + self.min_height_mm
        if pose.z < floor:
            raise SafetyViolation(
                f"{label}: {pose} is {floor - pose.z:.1f} mm below the minimum height "
                f"z ≥ {floor:.1f} mm (table {self.table_z_mm:.1f} mm + "
                f"safety.min_height_above_table_mm {self.min_height_mm:.1f})",
                step=label,
                pose=pose,
                limit="min_height",
            )
        x, y, z = pose.x / 1000, pose.y / 1000, pose.z / 1000
        z_lo, z_hi = self.envelope.z_range
        inside_z = z_lo <= z <= z_hi
        if inside_z and self.envelope.contains_xy(x, y):
            return
        if isinstance(self.envelope, BoxEnvelope):
            lo, hi = self.envelope.min, self.envelope.max
            for axis, value, a, b in zip("xyz", (x, y, z), lo, hi, strict=True):
                if not a <= value <= b:
                    limit = f"{axis} {a * 1000:.1f}…{b * 1000:.1f} mm"
                    break
            else:  # pragma: no cover - contains_xy and z_range agree with min/max
                limit = "the envelope box"
        else:
            limit = (
                f"z {z_lo * 1000:.1f}…{z_hi * 1000:.1f} mm"
                if not inside_z
                else "the envelope polygon (x, y)"
            )
        raise SafetyViolation(
            f"{label}: {pose} is outside the workspace envelope: {limit} (workspace.json)",
            step=label,
            pose=pose,
            limit="envelope",
        )


# --- people -----------------------------------------------------------------------------


class ClearanceGuard:
    """Runs one step at a time while watching ``is_clear()``; see the module docstring."""

    def __init__(self, arm: Arm, is_clear: IsClear, *, timeout_s: float, poll_s: float) -> None:
        self.arm = arm
        self.is_clear = is_clear
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self.pauses = 0
        """How often a person stopped the arm (for the execution record)."""

    async def run(self, label: str, action: Callable[[], Awaitable[T]]) -> T:
        while True:
            await self._wait_until_clear(label)
            step = asyncio.ensure_future(action())
            watch = asyncio.ensure_future(self._until_blocked())
            try:
                await asyncio.wait({step, watch}, return_when=asyncio.FIRST_COMPLETED)
            except BaseException:
                await _cancel(step, watch)
                raise
            if step.done():
                await _cancel(watch)
                return step.result()  # the step's own ArmError propagates from here
            # A person (or is_clear failed): halt first, questions later.
            failed = await _cancel(step)
            self.pauses += 1
            log.warning("person in the workspace: stopping the arm", step=label)
            await self.arm.stop()
            if failed is not None:
                raise failed
            watch.result()  # re-raises if is_clear() itself failed
            await self._wait_until_clear(label)
            log.info("workspace clear: resuming", step=label)

    async def _until_blocked(self) -> None:
        # is_clear() is a query, not an event: polling it is the contract.
        while await self.is_clear():  # noqa: ASYNC110
            await asyncio.sleep(self.poll_s)

    async def _wait_until_clear(self, label: str) -> None:
        if await self.is_clear():
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        while True:
            await asyncio.sleep(self.poll_s)
            if await self.is_clear():
                return
            if loop.time() >= deadline:
                raise WorkspaceOccupied(
                    f"{label}: a person stayed in the workspace for {self.timeout_s:.1f} s "
                    f"(safety.human_clear_timeout_s); aborted with the arm stopped"
                )


async def _cancel(*tasks: asyncio.Future[Any]) -> BaseException | None:
    """Cancel and await ``tasks``; the first real exception one of them ended with.

    ``asyncio.wait`` raises CancelledError only when the *caller* is cancelled meanwhile (a
    shutdown), never for the tasks' own ends; suppressing CancelledError around ``await task``
    would swallow the caller's cancellation too, and the arm would carry on with the plan."""
    for task in tasks:
        task.cancel()
    try:
        await asyncio.wait(tasks)
    except asyncio.CancelledError:
        await asyncio.wait(tasks)  # they are ending: let them, then pass the cancellation on
        raise
    found: BaseException | None = None
    for task in tasks:
        if not task.cancelled() and task.exception() is not None:
            found = found or task.exception()
    return found


async def _always_clear() -> bool:
    return True


# --- execution --------------------------------------------------------------------------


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

    def plan_pick(
        self,
        x_mm: float,
        y_mm: float,
        yaw_deg: float | None = None,
        opening_mm: float | None = None,
    ) -> list[Step]:
        yaw = self.motion.gripper_yaw_deg if yaw_deg is None else yaw_deg
        return self._checked(
            plan_pick(x_mm, y_mm, self.motion, self.limits.table_z_mm, yaw, opening_mm)
        )

    def plan_place(
        self,
        x_mm: float,
        y_mm: float,
        yaw_deg: float | None = None,
        opening_mm: float | None = None,
    ) -> list[Step]:
        yaw = self.motion.gripper_yaw_deg if yaw_deg is None else yaw_deg
        return self._checked(
            plan_place(x_mm, y_mm, self.motion, self.limits.table_z_mm, yaw, opening_mm)
        )

    def _checked(self, steps: list[Step]) -> list[Step]:
        for step in steps:
            self.limits.check(step)
        return steps

    async def pick(
        self,
        x_mm: float,
        y_mm: float,
        *,
        yaw_deg: float | None = None,
        opening_mm: float | None = None,
        is_clear: IsClear | None = None,
    ) -> PrimitiveResult:
        """Pick the object at (x, y); :class:`GraspFailed` if the gripper closed on nothing."""
        # SafetyViolation before anything moves.
        steps = self.plan_pick(x_mm, y_mm, yaw_deg, opening_mm)
        return await self._execute("pick", (x_mm, y_mm), steps, is_clear)

    async def place(
        self,
        x_mm: float,
        y_mm: float,
        *,
        yaw_deg: float | None = None,
        opening_mm: float | None = None,
        is_clear: IsClear | None = None,
    ) -> PrimitiveResult:
        """Put what the gripper holds down at (x, y) and retreat to the observation pose."""
        steps = self.plan_place(x_mm, y_mm, yaw_deg, opening_mm)
        return await self._execute("place", (x_mm, y_mm), steps, is_clear)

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
