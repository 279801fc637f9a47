"""``arm.kind = "sim"``: the firmware emulator on a pty, driven through :class:`MyCobotArm`.

Nothing here talks to the arm: :func:`open_sim_arm` starts a
:class:`~assistd.sim.firmware.MyCobot280Emulator` and returns a :class:`SimArm`, which *is* a
``MyCobotArm`` on the emulator's pty slave (the real ``pymycobot.MyCobot280``, the same worker
thread, the same polling) and only adds ownership of the emulator: closing the arm closes it.

:class:`WorldHooks` connects the emulator's gripper to a simulated :class:`~assistd.sim.world.World`
(millimetres and degrees on the arm's side, metres and radians on the world's), so a close over
a block grasps it and the block travels with the tool.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import replace
from typing import TYPE_CHECKING, Any, TypedDict

from assistd.arms.mycobot import MyCobotArm, MyCobotSettings
from assistd.config import ArmConfig
from assistd.sim.firmware import (
    ArmSnapshot,
    ArmWorldHooks,
    EmulatorConfig,
    FirmwareFaults,
    MyCobot280Emulator,
)
from assistd.sim.firmware import Pose as FirmwarePose
from assistd.sim.world import World

if TYPE_CHECKING:
    from typing_extensions import Unpack  # typing's from Python 3.11


class SimArmOptions(TypedDict, total=False):
    """The :class:`MyCobotArm` keywords a :class:`SimArm` passes on as given (its port and jaw
    width are the emulator's); their defaults are ``MyCobotArm``'s."""

    motion_timeout_s: float
    reply_timeout_s: float
    settings: MyCobotSettings | None


class SimArm(MyCobotArm):
    """A :class:`MyCobotArm` that owns the emulator behind its port."""

    def __init__(
        self, emulator: MyCobot280Emulator, baud: int = 1_000_000, **options: Unpack[SimArmOptions]
    ) -> None:
        super().__init__(
            emulator.port,
            baud,
            gripper_max_width_mm=emulator.config.gripper_max_width_mm,
            **options,
        )
        self.emulator = emulator

    async def close(self) -> None:
        try:
            await super().close()
        finally:
            self.emulator.close()


def open_sim_arm(
    config: ArmConfig | None = None,
    *,
    settings: MyCobotSettings | None = None,
    hooks: ArmWorldHooks | None = None,
    faults: FirmwareFaults | None = None,
    clock: Callable[[], float] = time.monotonic,
    emulator_config: EmulatorConfig | None = None,
) -> SimArm:
    """Start an emulator and return a (not yet connected) arm on it.

    The emulator's gripper TCP is set to the driver's tool offset, so the poses the arm reports
    are where the simulated fingertips are; unless ``emulator_config`` says otherwise the arm
    starts at the observation pose, as the real one does after ``assistd arm home``.
    """
    config = config or ArmConfig(kind="sim")
    settings = settings or MyCobotSettings()
    base = emulator_config or EmulatorConfig(
        initial_angles=settings.home_angles, gripper_max_width_mm=config.gripper_max_width_mm
    )
    emulator = MyCobot280Emulator(
        replace(base, gripper_tcp_offset_mm=settings.tool_offset_mm),
        hooks=hooks,
        faults=faults,
        clock=clock,
    )
    return SimArm(
        emulator,
        config.baud,
        motion_timeout_s=config.motion_timeout_s,
        reply_timeout_s=config.reply_timeout_s,
        settings=settings,
    )


class WorldHooks:
    """:class:`~assistd.sim.firmware.ArmWorldHooks` onto a :class:`World`.

    The jaws close along the TCP's x axis; its direction on the table is the world's gripper
    yaw. The hooks run on the emulator's thread: pass the ``lock`` the world's other users
    (renderer, scenario) hold while they read it: a ``threading.Lock`` or the scene's
    ``RLock`` (:attr:`~assistd.sim.scene.SimScene.lock`).
    """

    def __init__(
        self,
        world: World,
        *,
        max_width_mm: float = EmulatorConfig().gripper_max_width_mm,
        lock: AbstractContextManager[Any] | None = None,
    ) -> None:
        self.world = world
        """Replace it to rebind (a scene cutting to its next scenario), under ``lock``."""
        self.max_width_mm = max_width_mm
        self._lock = lock

    def _locked(self) -> AbstractContextManager[Any]:
        return self._lock if self._lock is not None else contextlib.nullcontext()

    @staticmethod
    def _tool(tcp: FirmwarePose) -> tuple[tuple[float, float, float], float]:
        r = tcp.matrix()
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
        return (tcp.x / 1000.0, tcp.y / 1000.0, tcp.z / 1000.0), yaw

    def on_gripper_close(self, tcp: FirmwarePose) -> float | None:
        tool, yaw = self._tool(tcp)
        with self._locked():
            block_id = self.world.gripper_close(tool, yaw)
            if block_id is None:
                return None
            return self.world.block(block_id).size * 1000.0

    def on_gripper_open(self, tcp: FirmwarePose) -> None:
        tool, yaw = self._tool(tcp)
        with self._locked():
            self.world.gripper_open(tool, yaw)

    def on_tick(self, snapshot: ArmSnapshot) -> None:
        tool, yaw = self._tool(snapshot.tcp)
        opening_m = snapshot.gripper_value / 100.0 * self.max_width_mm / 1000.0
        with self._locked():
            self.world.gripper_moved(tool, yaw, opening_m)
