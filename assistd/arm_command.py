"""What ``assistd arm …`` runs: plain async functions over config objects.

Each function opens the configured arm (``none`` dry run, ``sim`` emulator, ``mycobot``),
connects, does one thing through the same code the controller uses, and closes it again;
the result prints as a human-readable report (``str()``), and failures are :class:`ArmError`
(or :class:`~assistd.errors.ConfigError` for bad calibration files). An ``arm`` argument runs
on an arm the caller already connected (and still owns).

The ``sim`` arm's world is empty, except that :func:`arm_pick_place` puts one 30 mm block at
the pick point first, so a simulated bring-up exercises a real grasp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from assistd.arms.base import Arm, ArmStatus, Grip
from assistd.arms.dry_run import DryRunArm
from assistd.arms.factory import connected_arm
from assistd.config import Config
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import PrimitiveResult, Primitives
from assistd.execution.safety_limits import SafetyLimits, SafetyViolation
from assistd.geometry.calibration import load_from_config


def parse_xy(text: str) -> tuple[float, float]:
    """``"120,-40"`` → (120.0, -40.0): base-frame millimetres on the table."""
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{text!r}: expected X,Y in millimetres, e.g. 150,-40") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{text!r}: X and Y must be finite")
    return x, y


def safety_limits(config: Config) -> SafetyLimits:
    """The envelope and table height of the calibration, with the ``[safety]`` limits."""
    workspace = load_from_config(config.calibration).workspace
    return SafetyLimits.from_workspace(workspace, config.safety)


async def arm_status(
    config: Config, arm: Arm | None = None, *, port: str | None = None, baud: int | None = None
) -> ArmStatus:
    async with connected_arm(config, arm, port=port, baud=baud) as connected:
        return await connected.status()


async def arm_home(
    config: Config,
    arm: Arm | None = None,
    *,
    motion: MotionConfig | None = None,
    port: str | None = None,
    baud: int | None = None,
) -> ArmStatus:
    """Go to the observation pose at the travel speed (checked against the speed limit)."""
    speed = (motion or _motion(config)).travel_speed
    _check_speed(config, speed)
    async with connected_arm(config, arm, port=port, baud=baud) as connected:
        await connected.home(speed)
        return await connected.status()


async def arm_gripper(
    config: Config,
    action: Literal["open", "close"],
    arm: Arm | None = None,
    *,
    motion: MotionConfig | None = None,
    port: str | None = None,
    baud: int | None = None,
) -> Grip:
    speed = (motion or _motion(config)).gripper_speed
    async with connected_arm(config, arm, port=port, baud=baud) as connected:
        if action == "open":
            return await connected.open_gripper(speed)
        return await connected.close_gripper(speed)


@dataclass(frozen=True)
class PickPlaceReport:
    pick: PrimitiveResult
    place: PrimitiveResult

    @property
    def seconds(self) -> float:
        return self.pick.seconds + self.place.seconds

    def __str__(self) -> str:
        return f"{self.pick}\n{self.place}\ntotal {self.seconds:.2f} s"


async def arm_pick_place(
    config: Config,
    source_mm: tuple[float, float],
    target_mm: tuple[float, float],
    arm: Arm | None = None,
    *,
    motion: MotionConfig | None = None,
    port: str | None = None,
    baud: int | None = None,
) -> PickPlaceReport:
    """Pick at ``source_mm`` and place at ``target_mm`` with the controller's primitives.

    Both primitives are planned and safety-checked before the arm is even connected."""
    primitives_motion = motion or _motion(config)
    limits = safety_limits(config)
    # Plan both now (planning needs no arm): a SafetyViolation must come before anything
    # moves, not after the pick.
    planner = Primitives(DryRunArm(), limits, primitives_motion)
    planner.plan_pick(*source_mm)
    planner.plan_place(*target_mm)
    async with connected_arm(
        config, arm, port=port, baud=baud, sim_blocks_mm=(source_mm,)
    ) as connected:
        primitives = Primitives.from_config(connected, limits, config.safety, primitives_motion)
        picked = await primitives.pick(*source_mm)
        placed = await primitives.place(*target_mm)
    return PickPlaceReport(picked, placed)


def _motion(config: Config) -> MotionConfig:
    return MotionConfig.from_config(config.arm)


def _check_speed(config: Config, speed: int) -> None:
    if speed > config.safety.max_speed:
        raise SafetyViolation(
            f"speed {speed} exceeds the safety limit {config.safety.max_speed} (safety.max_speed)",
            step="home",
            pose=None,
            limit="max_speed",
        )
