"""``arm.kind = "none"``: a dry-run arm that logs what it would do and moves nothing.

It keeps a nominal state (the last commanded pose, angles and gripper value), so a dry-run
session's logs and ``assistd arm status`` read like a real run's, and every motion "arrives"
at once. A close "holds" unless ``grasp_succeeds`` is False, so the controller's happy path
and its grasp-failure path can both be exercised without hardware.
"""

from __future__ import annotations

from collections.abc import Sequence

from assistd.arms.base import OBSERVATION_ANGLES, Angles, ArmStatus, Grip, Pose, gripper_value
from assistd.errors import ArmError
from assistd.logs import get_logger

log = get_logger("assistd.arm")

# The TCP at OBSERVATION_ANGLES with the 100 mm gripper (forward kinematics of the 280;
# tests/test_mycobot_arm.py checks it against the emulator), so status() after home() is real.
OBSERVATION_POSE = Pose(-13.75, -150.62, 249.47, -50.0, 0.0, -30.0)


class DryRunArm:
    def __init__(
        self, *, grasp_succeeds: bool = True, held_value: int = 50, max_width_mm: float = 60.0
    ) -> None:
        self.grasp_succeeds = grasp_succeeds
        self.held_value = held_value
        self.max_width_mm = max_width_mm
        self.connected = False
        self.commands: list[str] = []
        """Every command, as logged: for tests and for the dry-run session record."""
        self.described: list[str] = []
        """Each command with its arguments, for the summary of ``assistd arm`` (dry run)."""
        self._angles: Angles = OBSERVATION_ANGLES
        self._pose = OBSERVATION_POSE
        self._gripper = 100

    def __str__(self) -> str:
        return "DryRunArm"

    def _did(self, command: str, **fields: object) -> None:
        self.commands.append(command)
        self.described.append(
            " ".join([command, *(f"{k}={v}" for k, v in fields.items() if v is not None)])
        )
        log.info(f"dry-run arm: would {command}", arm=str(self), **fields)

    def _speed(self, speed: int) -> int:
        if isinstance(speed, bool) or not isinstance(speed, int) or not 1 <= speed <= 100:
            raise ArmError(f"{self}: speed {speed!r} must be an integer 1–100")
        return speed

    async def connect(self) -> None:
        self.connected = True
        log.info("dry-run arm: nothing will move", arm=str(self))

    async def status(self) -> ArmStatus:
        return ArmStatus(self._angles, self._pose, self._gripper, True, False)

    async def move_to(self, pose: Pose, speed: int, *, linear: bool = False) -> Pose:
        self._did("move_to", pose=pose.as_list(), speed=self._speed(speed), linear=linear)
        self._pose = pose
        return pose

    async def move_joints(self, angles: Sequence[float], speed: int) -> Angles:
        if len(angles) != 6:
            raise ArmError(f"{self}: joint angles {list(angles)} must be six values")
        a = [float(v) for v in angles]
        self._did("move_joints", angles=a, speed=self._speed(speed))
        self._angles = (a[0], a[1], a[2], a[3], a[4], a[5])
        return self._angles

    async def home(self, speed: int) -> Angles:
        angles = await self.move_joints(OBSERVATION_ANGLES, speed)
        self._pose = OBSERVATION_POSE
        return angles

    async def open_gripper(self, speed: int, width_mm: float | None = None) -> Grip:
        self._did("open_gripper", speed=self._speed(speed), width_mm=width_mm)
        value = 100 if width_mm is None else gripper_value(width_mm, self.max_width_mm)
        self._gripper = value
        return Grip(value, holding=False)

    async def close_gripper(self, speed: int) -> Grip:
        self._did("close_gripper", speed=self._speed(speed))
        self._gripper = self.held_value if self.grasp_succeeds else 0
        return Grip(self._gripper, holding=self.grasp_succeeds)

    async def stop(self) -> None:
        self._did("stop")

    async def close(self) -> None:
        self.connected = False
