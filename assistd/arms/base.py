"""The Arm protocol the controller commands, and the small value types it speaks.

Implementations, one per file: :mod:`assistd.arms.mycobot` (pymycobot, used by both
``arm.kind = "mycobot"`` and ``"sim"``) and :mod:`assistd.arms.dry_run` (``"none"``).

Conventions
-----------
*Poses* are the tool centre point (TCP: the point midway between the gripper's fingertips) in
the robot base frame: x, y, z in millimetres, orientation as the myCobot's fixed-axis XYZ Euler
angles in degrees, ``R = Rz(rz)·Ry(ry)·Rx(rx)``. The gripper points straight down at
``rx = ±180, ry = 0``; ``rz`` is then its yaw. The implementation converts to whatever its
firmware reports (the myCobot reports the flange), so callers never see the tool offset.

*Motion calls return on arrival.* ``move_to``/``move_joints``/``home`` return only once the arm
is confirmed at the target within the implementation's tolerance, or raise :class:`ArmError`
(timeout, refused target, no answer, serial failure). The gripper calls return once the jaws
have stopped.

*Safety* (envelope, minimum height, speed limit, pausing for people) is not the arm's job: it
sits one layer up in :mod:`assistd.execution.primitives`, so it is the same for every arm.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from assistd.errors import ArmError
from assistd.geometry.kinematics import (
    euler_xyz_matrix,
    matrix_to_pose,
    pose_to_matrix,
    rotation_between_deg,
)

Matrix = npt.NDArray[np.float64]
Angles = tuple[float, float, float, float, float, float]

OBSERVATION_ANGLES: Angles = (60.0, 90.0, 20.0, -70.0, 0.0, 0.0)
"""The home / observation pose (joint degrees): the arm folded up beside the base on the −y
side (image right), the gripper about 250 mm above the table at about (−14, −151) mm.

Chosen with the repository's nominal camera calibration (``calibration/``): every point of
the arm from the elbow on, and the open gripper, projects at least ~145 px away from the image
of the work area and the candidate tray (blocks up to 30 mm tall), stays 80 mm or more above
the table, and keeps clear of the camera stand behind the base; joint-space moves between it
and poses 60–100 mm above the work area never dip below their start height. On the real robot
re-check it against the real camera placement (``MyCobotSettings.home_angles``)."""

FLANGE_MIN: tuple[float, float, float, float, float, float] = (
    -281.45,
    -281.45,
    -70.0,
    -180.0,
    -180.0,
    -180.0,
)
FLANGE_MAX: tuple[float, float, float, float, float, float] = (
    281.45,
    281.45,
    412.67,
    180.0,
    180.0,
    180.0,
)
"""The flange coordinates (mm, degrees) a 280 can have: the same table's ``coords_min`` /
``coords_max``."""
GRIPPER_MIN, GRIPPER_MAX = 0, 100
"""The gripper's value range (pymycobot 4.0.7 ``pymycobot/error.py``, the MyCobot280 check of
``gripper_value``: "The range of gripper_value is 0 ~ 100")."""


def wrap_deg(angle: float) -> float:
    """An angle in (−180, 180]; 180 stays 180 (both ends are the same orientation)."""
    wrapped = math.fmod(angle + 180.0, 360.0)
    if wrapped < 0:
        wrapped += 360.0
    return 180.0 if wrapped == 0.0 else wrapped - 180.0


def gripper_value(width_mm: float, max_width_mm: float) -> int:
    """The gripper value (1 … 100) that opens the jaws ``width_mm`` across, taking the value as
    proportional to the opening (``max_width_mm`` at 100), rounded up so the jaws clear it."""
    if not (math.isfinite(width_mm) and width_mm > 0):
        raise ArmError(f"gripper opening {width_mm!r} mm must be a positive number")
    if width_mm > max_width_mm + 1e-9:
        raise ArmError(f"gripper opening {width_mm:.1f} mm exceeds its stroke {max_width_mm} mm")
    return max(1, min(100, math.ceil(100.0 * width_mm / max_width_mm - 1e-9)))


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose in the base frame: millimetres and fixed-axis XYZ Euler degrees (see module doc)."""

    x: float
    y: float
    z: float
    rx: float
    ry: float
    rz: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.as_list()):
            raise ArmError(f"pose {self.as_list()} is not finite")

    @classmethod
    def down(cls, x: float, y: float, z: float, yaw_deg: float) -> Pose:
        """The gripper pointing straight down at (x, y, z), turned ``yaw_deg`` about z."""
        return cls(x, y, z, -180.0, 0.0, wrap_deg(yaw_deg))

    @classmethod
    def from_list(cls, values: Sequence[float]) -> Pose:
        if len(values) != 6:
            raise ArmError(f"a pose needs 6 values [x, y, z, rx, ry, rz], got {list(values)}")
        return cls(*(float(v) for v in values))

    @classmethod
    def from_matrix(cls, t: Matrix) -> Pose:
        """Inverse of :meth:`matrix`; at gimbal lock (ry = ±90°) rz is set to 0."""
        return cls(*matrix_to_pose(t))

    def matrix(self) -> Matrix:
        return pose_to_matrix(self.as_list())

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z, self.rx, self.ry, self.rz]

    def with_z(self, z: float) -> Pose:
        return Pose(self.x, self.y, z, self.rx, self.ry, self.rz)

    def distance_mm(self, other: Pose) -> float:
        return math.dist((self.x, self.y, self.z), (other.x, other.y, other.z))

    def turn_deg(self, other: Pose) -> float:
        """The angle of the rotation between the two orientations (wrap-safe)."""
        return rotation_between_deg(
            euler_xyz_matrix(self.rx, self.ry, self.rz),
            euler_xyz_matrix(other.rx, other.ry, other.rz),
        )

    def __str__(self) -> str:
        return (
            f"({self.x:.1f}, {self.y:.1f}, {self.z:.1f}) mm "
            f"rx/ry/rz ({self.rx:.1f}, {self.ry:.1f}, {self.rz:.1f})°"
        )


@dataclass(frozen=True, slots=True)
class Grip:
    """The gripper after an open or close: its value (0 closed … 100 open) and what it means."""

    value: int
    holding: bool
    """The jaws stopped on something (neither fully closed nor open)."""

    def __str__(self) -> str:
        return f"gripper {self.value} ({'holding' if self.holding else 'empty'})"


@dataclass(frozen=True, slots=True)
class ArmStatus:
    """One reading of the arm."""

    angles: Angles
    pose: Pose
    """The TCP (see module doc)."""
    gripper: int
    powered: bool
    moving: bool

    def __str__(self) -> str:
        angles = ", ".join(f"{a:.1f}" for a in self.angles)
        return (
            f"power   {'on' if self.powered else 'OFF'}{'  (moving)' if self.moving else ''}\n"
            f"angles  [{angles}]°\n"
            f"tcp     {self.pose}\n"
            f"gripper {self.gripper} (0 closed, 100 open)"
        )


class Arm(Protocol):
    """A robot arm the controller commands. ``str(arm)`` is its identity in logs and errors.

    Every method raises :class:`ArmError` (and nothing else) when the arm does not do what it
    was told; the message names the arm and the command.
    """

    async def connect(self) -> None:
        """Open the port and check the firmware answers; ArmError naming the port otherwise."""

    async def status(self) -> ArmStatus:
        """Read angles, TCP pose, gripper value, power and motion."""
        ...

    async def move_to(self, pose: Pose, speed: int, *, linear: bool = False) -> Pose:
        """Move the TCP to ``pose`` (joint-interpolated, or on a straight line when
        ``linear``); return the pose reached, once within tolerance of the target."""
        ...

    async def move_joints(self, angles: Sequence[float], speed: int) -> Angles:
        """Move to six joint angles (degrees); return the angles reached."""
        ...

    async def open_gripper(self, speed: int, width_mm: float | None = None) -> Grip:
        """Open the jaws fully, or only to ``width_mm`` across (so that open fingers fit
        between neighbouring objects); return once they stopped."""
        ...

    async def close_gripper(self, speed: int) -> Grip:
        """Close the jaws; ``holding`` tells an object between them from closing on nothing."""
        ...

    async def home(self, speed: int) -> Angles:
        """Go to the observation pose (:data:`OBSERVATION_ANGLES` unless configured)."""
        ...

    async def stop(self) -> None:
        """Halt any motion now. Called first on shutdown and on any serial error; a no-op
        when not connected."""

    async def close(self) -> None:
        """Release the port; safe to call twice or after a failed connect."""
