"""Safety limits: where the TCP may be commanded and how fast, checked before anything is sent.

Every step of a primitive is checked by :class:`SafetyLimits` (envelope box or polygon,
minimum height above the table, speed limit) before the first command is sent, and again right
before each is sent: a violation raises :class:`SafetyViolation` naming the pose and the limit,
and the arm has not moved. The observation pose is a fixed, joint-space pose outside the
envelope by design (out of the camera's view); only its speed is checked.
"""

from __future__ import annotations

from dataclasses import dataclass

from assistd.arms.base import Pose
from assistd.config import SafetyConfig
from assistd.errors import ArmError
from assistd.execution.motion_plan import Step
from assistd.geometry.calibration_schema import BoxEnvelope, PolygonEnvelope, WorkspaceFile


class SafetyViolation(ArmError):
    """A commanded pose or speed breaks a safety limit; nothing was sent."""

    def __init__(self, message: str, *, step: str, pose: Pose | None, limit: str) -> None:
        super().__init__(message)
        self.step = step
        self.pose = pose
        self.limit = limit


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
