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

from pydantic import BaseModel, ConfigDict, Field, model_validator

from assistd.arms.base import Pose
from assistd.config import ArmConfig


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
