"""Firmware sanity (issue 19): readings no myCobot 280 can give, and the [arm] timeouts.

As in ``test_mycobot_arm.py``: the real ``pymycobot.MyCobot280`` on the firmware emulator's
pty. The emulator's :class:`~assistd.sim.firmware.FirmwareFaults` send out-of-range readings
(a joint at 327.67°, int16 0x7FFF; a gripper at 208; a flange 3 m away) or go silent.

* A bad reading is asked for again (three tries in all), then it is an ArmError that names
  the value, with the arm told to stop; one bad reply among good ones is survived.
* ``arm.reply_timeout_s`` is pymycobot's wait for each reply (it used to be its fixed 0.5 s
  whatever the config said), and the errors name it, as the motion timeout's names
  ``arm.motion_timeout_s``.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator

import pytest

from assistd.arms.base import OBSERVATION_ANGLES
from assistd.arms.mycobot import MyCobotSettings
from assistd.arms.sim import SimArm, open_sim_arm
from assistd.config import ArmConfig
from assistd.errors import ArmError
from assistd.sim.firmware import Cmd, FirmwareFaults, Silence
from tests.loop_helpers import record_stops

FAST = MyCobotSettings(poll_interval_s=0.01, gripper_settle_s=0.05, stall_s=0.2)
GARBLED = (327.67, 90.0, 20.0, -70.0, 0.0, 0.0)  # joint 1: int16 0x7FFF / 100


@pytest.fixture(scope="module")
def shared() -> Iterator[SimArm]:
    arm = open_sim_arm(ArmConfig(kind="sim", motion_timeout_s=5.0), settings=FAST)
    asyncio.run(arm.connect())
    yield arm
    asyncio.run(arm.close())


@pytest.fixture
async def arm(shared: SimArm) -> SimArm:
    shared.emulator.faults = FirmwareFaults()
    await shared.stop()
    return shared


def sent(arm: SimArm, cmd: int, mark: int) -> int:
    return sum(1 for f in arm.emulator.received()[mark:] if f.cmd == cmd)


async def status_error(arm: SimArm, faults: FirmwareFaults) -> tuple[str, int]:
    """Ask for the status under ``faults``, which must fail: the ArmError's message, and the
    firmware's frame count before the asking (for :func:`sent`)."""
    arm.emulator.faults = faults
    mark = len(arm.emulator.received())
    with pytest.raises(ArmError) as excinfo:
        await arm.status()
    return str(excinfo.value), mark


async def test_a_joint_reading_past_the_limits_is_asked_again_then_named(arm: SimArm) -> None:
    message, mark = await status_error(arm, FirmwareFaults(angles_reading=GARBLED))
    assert "get_angles: a bad reply 3 times in a row" in message, message
    assert "joint 1 reads 327.67°, outside the myCobot 280's -168…168°" in message, message
    assert sent(arm, Cmd.GET_ANGLES, mark) == 3  # retried as a bad reply
    assert sent(arm, Cmd.STOP, mark) >= 1  # where the arm is is unknown: it was stopped


async def test_one_bad_joint_reading_is_survived(arm: SimArm) -> None:
    arm.emulator.faults = FirmwareFaults(angles_reading=GARBLED, bad_readings=1)
    mark = len(arm.emulator.received())
    status = await arm.status()
    assert status.angles == pytest.approx(OBSERVATION_ANGLES, abs=0.02)
    assert sent(arm, Cmd.GET_ANGLES, mark) == 2


async def test_a_gripper_reading_past_100_is_asked_again_then_named(arm: SimArm) -> None:
    message, mark = await status_error(arm, FirmwareFaults(gripper_reading=208))
    assert "get_gripper_value: a bad reply 3 times in a row" in message, message
    assert "the gripper reads 208, outside its 0…100" in message, message
    assert sent(arm, Cmd.GET_GRIPPER_VALUE, mark) == 3


async def test_a_flange_out_of_reach_is_a_bad_reply(arm: SimArm) -> None:
    arm.emulator.faults = FirmwareFaults(coords_reading=(3276.7, 0.0, 200.0, -180.0, 0.0, 0.0))
    mark = len(arm.emulator.received())
    with pytest.raises(ArmError, match=r"get_coords: .*x reads 3276\.7 mm, outside .*281\.45"):
        await arm.status()
    assert sent(arm, Cmd.GET_COORDS, mark) == 3


async def test_a_bad_reading_mid_motion_fails_the_motion_with_the_arm_stopped(
    arm: SimArm,
) -> None:
    arm.emulator.faults = FirmwareFaults(angles_reading=GARBLED)
    mark = len(arm.emulator.received())
    with pytest.raises(ArmError, match=r"joint 1 reads 327\.67°"):
        await arm.move_joints([50.0, 80.0, 20.0, -70.0, 0.0, 0.0], 50)
    assert sent(arm, Cmd.STOP, mark) >= 1
    arm.emulator.faults = FirmwareFaults()
    await arm.home(100)


async def test_the_motion_timeout_is_honoured_and_named(arm: SimArm) -> None:
    arm.motion_timeout_s = 0.3
    start = time.monotonic()
    try:
        with pytest.raises(ArmError, match=r"not reached within arm\.motion_timeout_s = 0\.3 s"):
            await arm.move_joints([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1)  # 1.6 °/s: far too slow
        assert time.monotonic() - start < 0.3 + 0.5
    finally:
        arm.motion_timeout_s = 5.0
        await arm.home(100)


# --- arm.reply_timeout_s --------------------------------------------------------------------


async def test_silent_firmware_fails_within_three_reply_timeouts_and_names_them() -> None:
    arm = open_sim_arm(ArmConfig(kind="sim", reply_timeout_s=0.3), settings=FAST)
    try:
        await arm.connect()
        stops = record_stops(arm)
        arm.emulator.faults = FirmwareFaults(silence=Silence.ALL)
        mark = len(arm.emulator.received())
        start = time.monotonic()
        with pytest.raises(ArmError) as excinfo:
            await arm.status()
        took = time.monotonic() - start
        message = str(excinfo.value)
        assert "get_angles: no answer from the firmware" in message, message
        assert "three tries of arm.reply_timeout_s = 0.3 s" in message, message
        # The read gave up after its three tries of 0.3 s (pymycobot's own wait was 0.5 s)...
        assert stops, "the arm was not told to stop"
        assert 0.85 <= stops[0] - start < 1.3, stops[0] - start
        assert sent(arm, Cmd.GET_ANGLES, mark) == 3
        # ...then the stop's three tries, no longer than that.
        assert took < 2 * 3 * 0.3 + 0.6, took
    finally:
        await arm.close()


async def test_a_reply_later_than_pymycobots_own_wait_is_waited_for() -> None:
    # 0.6 s late: past pymycobot's fixed 0.5 s, within arm.reply_timeout_s. The old wait sent
    # the command again (and read the first reply as the second one's): no command is sent
    # twice now.
    arm = open_sim_arm(ArmConfig(kind="sim", reply_timeout_s=1.0), settings=FAST)
    try:
        await arm.connect()
        arm.emulator.faults = FirmwareFaults(reply_delay_s=0.6)
        mark = len(arm.emulator.received())
        start = time.monotonic()
        angles = await arm._read_angles()
        took = time.monotonic() - start
        assert angles == pytest.approx(OBSERVATION_ANGLES, abs=0.02)
        assert sent(arm, Cmd.GET_ANGLES, mark) == 1
        assert 0.55 <= took < 1.0, took
    finally:
        await arm.close()
