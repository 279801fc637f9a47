"""Motion plans: pick, place and recover as step sequences, planned whole before anything moves.

``pick(x, y)``
    open → above (approach height, joint move) → descend (grasp height, straight line) →
    close → confirm the grasp → lift (straight line).
``place(x, y)``
    above → descend (release height, straight line) → open → lift (straight line) → retreat to
    the observation pose (:meth:`Arm.home`, outside the camera's view of the work area).
``recover()``
    open → retreat to the observation pose: after a failure, leave nothing in the gripper and
    the camera's view clear.

The opens of pick and place take an optional ``opening_mm``: the jaws then open only that far
(the object's width plus a clearance, from grounding), so open fingers fit between
neighbouring blocks instead of sweeping into them. Heights are above the table (``table_z``
from the calibration); the gripper points straight down with the configured yaw. Planning is
apart from running (:mod:`assistd.execution.primitives`) because grounding plans and checks
whole primitives without an arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field

from assistd.arms.base import Pose
from assistd.config import ArmConfig, MotionSettings


class MotionConfig(MotionSettings):
    """The ``[arm]`` motion settings, with the travel speed and how often the executor asks
    ``is_clear()``."""

    travel_speed: int = Field(default=40, ge=1, le=100)
    """Joint moves between targets and to the observation pose."""
    clear_poll_s: float = Field(default=0.1, gt=0)
    """How often ``is_clear()`` is asked while a step runs and while waiting for people."""

    @classmethod
    def from_config(cls, arm: ArmConfig, **overrides: Any) -> MotionConfig:
        """The ``[arm]`` section's heights and speeds (``arm.speed`` is the travel speed)."""
        values = arm.model_dump(include=set(MotionSettings.model_fields))
        return cls(**(values | {"travel_speed": arm.speed} | overrides))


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


@dataclass(frozen=True, slots=True)
class Spot:
    """Where a pick or place acts: a point of the table (mm, base frame) and the yaw of the
    downward gripper."""

    x_mm: float
    y_mm: float
    table_z_mm: float
    yaw_deg: float

    def at(self, height_mm: float) -> Pose:
        """The downward gripper ``height_mm`` above the table here."""
        return Pose.down(self.x_mm, self.y_mm, self.table_z_mm + height_mm, self.yaw_deg)


def plan_pick(spot: Spot, motion: MotionConfig, opening_mm: float | None = None) -> list[Step]:
    m, at = motion, spot.at
    return [
        Step("open", "open", m.gripper_speed, width_mm=opening_mm),
        Step("move", "above", m.travel_speed, at(m.approach_height_mm)),
        Step("move", "descend", m.descend_speed, at(m.grasp_height_mm), linear=True),
        Step("close", "grasp", m.gripper_speed),
        Step("move", "lift", m.descend_speed, at(m.lift_height_mm), linear=True),
    ]


def plan_place(spot: Spot, motion: MotionConfig, opening_mm: float | None = None) -> list[Step]:
    m, at = motion, spot.at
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
