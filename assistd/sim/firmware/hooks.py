"""How the emulated arm meets the simulated world: its poses, its snapshots, the world's hooks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from assistd.arms.base import Pose


@dataclass(frozen=True, slots=True)
class ArmSnapshot:
    """The arm at one instant, as the world and a renderer need it."""

    time: float  # the emulator's clock
    angles: tuple[float, float, float, float, float, float]  # degrees
    flange: Pose
    tcp: Pose  # the point between the gripper's fingertips
    joint_points: tuple[tuple[float, float, float], ...]  # base + six DH frame origins, mm
    gripper_value: float  # 0 closed … 100 open
    holding: bool  # the jaws are stopped on an object
    moving: bool  # joints or jaws in motion
    powered: bool


class ArmWorldHooks(Protocol):
    """How the emulator tells the simulated world what the arm does.

    All three run on the emulator's thread, without any emulator lock held; they must be quick
    and thread-safe with respect to the world's other users. An exception is logged and
    otherwise ignored, so a broken world cannot kill the firmware.
    """

    def on_gripper_close(self, tcp: Pose) -> float | None:
        """The jaws start closing at ``tcp``. Return the width (mm, across the jaws) of the
        object now grasped, and attach it to the gripper; None when the jaws close on nothing."""
        ...

    def on_gripper_open(self, tcp: Pose) -> None:
        """The jaws open (or go limp) at ``tcp``: release whatever ``on_gripper_close``
        attached, if anything."""
        ...

    def on_tick(self, snapshot: ArmSnapshot) -> None:
        """Called on every tick in which the arm or the jaws moved, and once when they stop:
        move a held object with ``snapshot.tcp``, redraw the arm."""
        ...


class NullWorldHooks:
    """An empty world: nothing is ever grasped."""

    def on_gripper_close(self, tcp: Pose) -> float | None:
        return None

    def on_gripper_open(self, tcp: Pose) -> None:
        return None

    def on_tick(self, snapshot: ArmSnapshot) -> None:
        return None
