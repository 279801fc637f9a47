"""The arm a config names, opened and connected: ``none`` (a dry run), ``mycobot`` (the real
arm on its serial port) or ``sim`` (the real driver on the firmware emulator)."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator

from assistd.arms.base import Arm
from assistd.arms.dry_run import DryRunArm
from assistd.arms.mycobot import MyCobotArm, MyCobotSettings
from assistd.config import Config
from assistd.geometry.calibration import Calibration, load_from_config


def open_arm(
    config: Config,
    *,
    port: str | None = None,
    baud: int | None = None,
    settings: MyCobotSettings | None = None,
    sim_blocks_mm: tuple[tuple[float, float], ...] = (),
    calibration: Calibration | None = None,
) -> Arm:
    """The configured arm, not yet connected (``pipeline.open_arm`` should call this); the
    emulated arm's world lies on ``calibration``'s table (else the config's files)."""
    arm_config = config.arm
    if arm_config.kind == "none":
        return DryRunArm()
    if arm_config.kind == "mycobot":
        return MyCobotArm.from_config(arm_config, settings, port=port, baud=baud)
    # The simulator is imported only when asked for: a robot install need not carry it.
    from assistd.arms.sim import WorldHooks, open_sim_arm
    from assistd.sim.world import Pose2D, World

    workspace = (calibration or load_from_config(config.calibration)).workspace
    regions = {"work_area": workspace.regions.work_area}
    regions["candidate_tray"] = workspace.regions.candidate_tray
    world = World(table_z=workspace.table_z, regions=regions)
    for i, (x, y) in enumerate(sim_blocks_mm):
        world.add_block(str(i % 10), Pose2D(x / 1000.0, y / 1000.0))
    return open_sim_arm(arm_config, settings=settings, hooks=WorldHooks(world))


@contextlib.asynccontextmanager
async def connected_arm(
    config: Config,
    arm: Arm | None = None,
    *,
    port: str | None = None,
    baud: int | None = None,
    sim_blocks_mm: tuple[tuple[float, float], ...] = (),
) -> AsyncIterator[Arm]:
    """Connect the configured arm (or use ``arm``); stop it if interrupted, then close it."""
    if arm is not None:
        yield arm
        return
    owned = open_arm(config, port=port, baud=baud, sim_blocks_mm=sim_blocks_mm)
    try:
        await owned.connect()
        yield owned
    except BaseException:
        # Ctrl-C or a failure mid-motion: the arm must not keep going on its own.
        with contextlib.suppress(Exception):
            await owned.stop()
        raise
    finally:
        await owned.close()
