"""The arm executor through the real ``pymycobot.MyCobot280`` against the firmware emulator.

One emulator and one connected :class:`SimArm` are shared by the module (``MyCobot280``'s
constructor sleeps 1.5 s). Its clock runs accelerated (``RateClock``) so motions take
milliseconds; tests that need to watch a motion slow it down. Faults (silent firmware, a
vanished port) get their own emulator where they would break the shared one.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import struct
import termios
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import serial

from assistd.arm_command import (
    arm_gripper,
    arm_home,
    arm_pick_place,
    arm_status,
    parse_xy,
)
from assistd.arms.base import OBSERVATION_ANGLES, Pose
from assistd.arms.dry_run import OBSERVATION_POSE, DryRunArm
from assistd.arms.factory import open_arm
from assistd.arms.mycobot import MyCobotArm, MyCobotSettings
from assistd.arms.pymycobot_workarounds import import_pymycobot, wire_value
from assistd.arms.sim import SimArm, WorldHooks, open_sim_arm
from assistd.config import ArmConfig, CalibrationConfig, Config, SafetyConfig
from assistd.errors import ArmError
from assistd.execution.clearance_guard import WorkspaceOccupied
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import GraspFailed, Primitives
from assistd.execution.safety_limits import SafetyLimits, SafetyViolation
from assistd.geometry.calibration import DEFAULT_DIR, load_default
from assistd.geometry.kinematics import (
    forward_kinematics,
    joint_origins,
    matrix_to_pose,
    pose_to_matrix,
)
from assistd.sim.clock import RateClock
from assistd.sim.firmware import (
    Cmd,
    EmulatorConfig,
    FirmwareFaults,
    MyCobot280Emulator,
    ReceivedFrame,
    Silence,
)
from assistd.sim.world import Pose2D, World
from tests.loop_helpers import record_stops, until

CALIBRATION = load_default()
LIMITS = SafetyLimits.from_workspace(CALIBRATION.workspace, SafetyConfig())
# Fast polling so an accelerated emulator is not outrun by the poll period.
FAST = MyCobotSettings(poll_interval_s=0.01, gripper_settle_s=0.05, stall_s=0.2)
MOTION = MotionConfig(clear_poll_s=0.01)
TOOL_Z = FAST.tool_offset_mm[2]
PICK_AT = (210.0, -40.0)  # in the candidate tray
PLACE_AT = (130.0, 60.0)  # in the work area
COMMANDS = {  # what the arm is told to do; everything else is polling
    Cmd.SEND_COORDS,
    Cmd.SEND_ANGLES,
    Cmd.SET_GRIPPER_STATE,
    Cmd.STOP,
    Cmd.PAUSE,
    Cmd.RESUME,
}


def new_world(*blocks_mm: tuple[float, float]) -> World:
    world = World.from_calibration(CALIBRATION)
    for i, (x, y) in enumerate(blocks_mm):
        world.add_block(str(i), Pose2D(x / 1000, y / 1000))
    return world


@dataclass
class Rig:
    arm: SimArm
    emu: MyCobot280Emulator
    clock: RateClock
    hooks: WorldHooks
    root_after_connect: tuple[list[logging.Handler], int]

    def mark(self) -> int:
        return len(self.emu.received())

    def since(self, mark: int) -> list[ReceivedFrame]:
        return self.emu.received()[mark:]


@pytest.fixture(scope="module")
def shared() -> Iterator[Rig]:
    clock = RateClock(50.0)
    hooks = WorldHooks(new_world())
    arm = open_sim_arm(
        ArmConfig(kind="sim", motion_timeout_s=5.0), settings=FAST, hooks=hooks, clock=clock
    )
    # pymycobot adds a root handler (and sets the root level) only when the root logger has
    # no handlers, which under pytest it always has: take them away to see the side effect.
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    root.handlers[:] = []
    root.setLevel(logging.INFO)
    try:
        asyncio.run(arm.connect())
        after = (root.handlers[:], root.level)
    finally:
        root.handlers[:] = saved
        root.setLevel(level)
    yield Rig(arm, arm.emulator, clock, hooks, after)
    asyncio.run(arm.close())


@pytest.fixture
async def rig(shared: Rig) -> Rig:
    """The shared arm at the observation pose, gripper open, empty world, no faults, fast."""
    shared.emu.faults = FirmwareFaults()
    shared.clock.set_rate(50.0)
    shared.arm.motion_timeout_s = 5.0
    shared.hooks.world = new_world()
    await shared.arm.stop()
    await shared.arm.open_gripper(100)
    await shared.arm.home(100)
    return shared


def primitives(arm: object, **kwargs: float) -> Primitives:
    return Primitives(arm, LIMITS, MOTION, **kwargs)  # type: ignore[arg-type]


def commands(frames: list[ReceivedFrame]) -> list[ReceivedFrame]:
    return [f for f in frames if f.cmd in COMMANDS]


def decode_coords(frame: ReceivedFrame) -> tuple[list[float], int, int | None]:
    raw = struct.unpack_from(">6h", frame.payload)
    coords = [v / 10 for v in raw[:3]] + [v / 100 for v in raw[3:]]
    mode = frame.payload[13] if len(frame.payload) > 13 else None
    return coords, frame.payload[12], mode


def flange_z_of(tcp_z: float) -> float:
    return tcp_z + TOOL_Z  # pointing straight down: the flange is right above the fingertips


def assert_flange_target(frame: ReceivedFrame, x: float, y: float, tcp_z: float) -> None:
    coords, _, _ = decode_coords(frame)
    assert coords[:3] == pytest.approx([x, y, flange_z_of(tcp_z)], abs=0.11)
    want = pose_to_matrix([0, 0, 0, -180, 0, MOTION.gripper_yaw_deg])[:3, :3]
    got = pose_to_matrix([0, 0, 0, *coords[3:]])[:3, :3]
    assert np.allclose(got, want, atol=1e-3)


# --- value types and conversions, no serial port ------------------------------------------


def test_wire_values_survive_pymycobots_truncating_conversion() -> None:
    robot_class, _ = import_pymycobot()
    rng = np.random.default_rng(3)
    for v in [*rng.uniform(-300, 300, 2000), 0.0, 180.0, -180.0, 12.3, -0.05]:
        assert robot_class._coord2int(None, wire_value(v, 10)) == round(v * 10)
        assert robot_class._angle2int(None, wire_value(v, 100)) == round(v * 100)
    # Without it, a plain float can lose a unit of the last digit: the bug being prevented.
    assert robot_class._angle2int(None, -327.65) != round(-327.65 * 100)


def test_pose_matrices_agree_with_the_firmware_convention() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        values = [*rng.uniform(-300, 300, 3), *rng.uniform(-179, 179, 3)]
        pose = Pose.from_list(values)
        assert np.allclose(pose.matrix(), pose_to_matrix(values), atol=1e-9)
        back = Pose.from_matrix(pose.matrix())
        assert back.distance_mm(pose) < 1e-6 and back.turn_deg(pose) < 1e-5
    assert Pose.down(0, 0, 0, 0).turn_deg(Pose(0, 0, 0, 180, 0, 0)) == pytest.approx(0, abs=1e-6)
    with pytest.raises(ArmError, match="not finite"):
        Pose(math.nan, 0, 0, 0, 0, 0)


def test_the_observation_pose_is_out_of_the_cameras_view_of_the_work_area() -> None:
    tool = np.eye(4)
    tool[:3, 3] = (0.0, 0.0, TOOL_Z)
    flange = forward_kinematics(OBSERVATION_ANGLES)
    assert Pose(*matrix_to_pose(flange @ tool)).distance_mm(OBSERVATION_POSE) < 0.05
    # Everything from the elbow on, and the open fingers, against the image of the work area
    # and the tray with 30 mm blocks on them.
    corners = [
        (x, y, z)
        for name in ("work_area", "candidate_tray")
        for x, y in CALIBRATION.workspace.region(name).corners()
        for z in (0.0, 0.03)
    ]
    uv, _ = CALIBRATION.base_to_pixel(np.array(corners))
    hull = cv2.convexHull(uv.astype(np.float32))
    joints = np.array(joint_origins(OBSERVATION_ANGLES)[2:])
    fingers = [(flange @ [dx, 0.0, dz, 1.0])[:3] for dx in (-30, 0, 30) for dz in (60, TOOL_Z)]
    points = np.vstack([joints, fingers])
    assert points[:, 2].min() > 80.0  # mm above the table
    px, depth = CALIBRATION.base_to_pixel(points / 1000.0)
    assert (depth > 0).all()
    nearest = max(cv2.pointPolygonTest(hull, (float(u), float(v)), True) for u, v in px)
    assert nearest < -100.0  # pixels outside the hull


# --- connecting ---------------------------------------------------------------------------


async def test_connect_reports_the_arm_and_leaves_the_root_logger_alone(rig: Rig) -> None:
    assert rig.root_after_connect == ([], logging.INFO)
    # The connect check, then the fresh mode that makes the 280 honour linear moves.
    first = rig.emu.received()[:2]
    assert [f.cmd for f in first] == [Cmd.IS_POWER_ON, Cmd.SET_FRESH_MODE]
    assert first[1].payload == b"\x00"
    assert str(rig.arm) == f"MyCobot280({rig.emu.port}@1000000)"
    status = await rig.arm.status()
    assert status.angles == pytest.approx(OBSERVATION_ANGLES, abs=0.02)
    snap = rig.emu.snapshot()
    assert status.pose.distance_mm(Pose(*snap.tcp.as_list())) < 0.2  # the TCP, not the flange
    assert (status.gripper, status.powered, status.moving) == (100, True, False)
    assert "power   on" in str(status)


async def test_connect_to_silent_firmware_fails_clearly_within_a_bounded_time() -> None:
    arm = open_sim_arm(faults=FirmwareFaults(silence=Silence.ALL))
    start = time.monotonic()
    with pytest.raises(ArmError) as excinfo:
        await arm.connect()
    took = time.monotonic() - start
    assert took < 5.0  # 1.5 s constructor + 1.5 s of pymycobot retries
    message = str(excinfo.value)
    assert arm.port in message and "1000000 baud" in message
    assert "does not answer" in message and "arm.baud" in message
    await arm.close()  # safe after a failed connect, and twice
    await arm.close()
    assert not arm.emulator.is_connected


async def test_connect_to_a_missing_port_names_it() -> None:
    arm = MyCobotArm("/dev/assistd-no-such-port", 115200)
    with pytest.raises(ArmError, match="cannot open serial port /dev/assistd-no-such-port at "):
        await arm.connect()
    await arm.stop()  # a no-op when not connected
    await arm.close()


# --- motion -------------------------------------------------------------------------------


async def test_moves_arrive_within_tolerance_and_send_the_types_pymycobot_needs(rig: Rig) -> None:
    arm, emu = rig.arm, rig.emu
    targets = [
        (Pose.down(200.0, -60.0, 120.0, 0.0), False),
        (Pose.down(150.0, 50.0, 40.0, 30.0), True),
        (Pose(180.0, 0.0, 150.0, -170.0, 10.0, -45.0), False),
    ]
    for target, linear in targets:
        mark = rig.mark()
        reached = await arm.move_to(target, np.int64(30), linear=linear)  # type: ignore[arg-type]
        snap = emu.snapshot()
        tcp = Pose(*snap.tcp.as_list())
        assert tcp.distance_mm(target) <= FAST.position_tolerance_mm
        assert tcp.turn_deg(target) <= FAST.orientation_tolerance_deg
        assert reached.distance_mm(tcp) < 0.2 and not snap.moving  # arrived, not passing by
        (sent,) = [f for f in rig.since(mark) if f.cmd == Cmd.SEND_COORDS]
        _, speed, mode = decode_coords(sent)
        assert (speed, mode) == (30, 1 if linear else 0)
    # Values pymycobot's int(v * scale) would truncate a unit low: sent exactly rounded.
    mark = rig.mark()
    await arm.move_to(Pose.down(200.06, -59.94, 120.04, 0.0), 30)
    (sent,) = [f for f in rig.since(mark) if f.cmd == Cmd.SEND_COORDS]
    assert struct.unpack_from(">3h", sent.payload) == (2001, -599, round(10 * flange_z_of(120.04)))
    angles = (0.29, -0.57, 30.0, -40.0, 50.0, -60.0)
    mark = rig.mark()
    reached_angles = await arm.move_joints(list(angles), 30.0)  # type: ignore[arg-type]
    assert reached_angles == pytest.approx(angles, abs=FAST.joint_tolerance_deg)
    assert emu.snapshot().angles == pytest.approx(angles, abs=FAST.joint_tolerance_deg)
    (sent,) = [f for f in rig.since(mark) if f.cmd == Cmd.SEND_ANGLES]
    assert struct.unpack_from(">6h", sent.payload) == (29, -57, 3000, -4000, 5000, -6000)
    assert sent.payload[12] == 30
    # On the real clock a reading passes through the tolerance while the arm still moves:
    # arrival waits until it has stopped.
    rig.clock.set_rate(1.0)
    await arm.move_to(Pose.down(200.0, 0.0, 100.0, 0.0), 100)
    await arm.move_to(Pose.down(200.0, 0.0, 80.0, 0.0), 20, linear=True)  # 40 mm/s
    snap = emu.snapshot()
    assert not snap.moving and snap.tcp.z == pytest.approx(80.0, abs=0.3)
    with pytest.raises(ArmError, match=r"speed 0\.5 must be an integer"):
        await arm.move_to(targets[0][0], 0.5)  # type: ignore[arg-type]
    with pytest.raises(ArmError, match="joint 2 angle 170"):
        await arm.move_joints([0, 170, 0, 0, 0, 0], 30)


async def test_an_unreachable_target_is_refused_quickly_and_the_arm_stopped(rig: Rig) -> None:
    mark = rig.mark()
    start = time.monotonic()
    with pytest.raises(ArmError, match=r"no inverse-kinematics solution .*error 32"):
        await rig.arm.move_to(Pose.down(100.0, 50.0, 15.0, 0.0), 40)
    assert time.monotonic() - start < 1.5  # the stall check, not the 5 s motion timeout
    assert Cmd.STOP in [f.cmd for f in rig.since(mark)]


async def test_a_motion_that_does_not_arrive_times_out_with_the_arm_stopped(rig: Rig) -> None:
    rig.clock.set_rate(0.0)  # the arm stands still: the firmware's time does not pass
    rig.arm.motion_timeout_s = 0.4
    mark = rig.mark()
    start = time.monotonic()
    with pytest.raises(
        ArmError, match=r"not reached within arm\.motion_timeout_s = 0\.4 s; stopped .* mm"
    ):
        await rig.arm.move_to(Pose.down(200.0, 0.0, 100.0, 0.0), 40)
    assert time.monotonic() - start < 2.0
    assert [f.cmd for f in commands(rig.since(mark))] == [Cmd.SEND_COORDS, Cmd.STOP]


async def test_silent_firmware_mid_motion_fails_within_a_bounded_time_after_a_stop(
    rig: Rig,
) -> None:
    rig.clock.set_rate(1.0)
    move = asyncio.ensure_future(rig.arm.move_joints([0, 0, 0, 0, 0, 0], 20))
    # Until the move is under way (not a fixed sleep: on a slow machine it takes longer to
    # reach the firmware, and the fault must come mid-motion).
    await until(lambda: rig.emu.snapshot().moving, "the arm moving", 5.0)
    mark = rig.mark()
    rig.emu.faults = FirmwareFaults(silence=Silence.ALL)
    start = time.monotonic()
    with pytest.raises(ArmError, match=r"get_angles: no answer from the firmware"):
        await move
    took = time.monotonic() - start
    assert took < 4.5  # the poll's three tries, then the stop's (not the 5 s motion timeout)
    stops = [f for f in rig.since(mark) if f.cmd == Cmd.STOP]
    assert len(stops) == 3  # pymycobot tried three times: the stop was attempted


async def test_a_vanished_port_mid_motion_fails_within_a_bounded_time_after_a_stop() -> None:
    unpowered = EmulatorConfig(powered=False, initial_angles=OBSERVATION_ANGLES)
    arm = open_sim_arm(settings=FAST, emulator_config=unpowered)
    await arm.connect()
    assert arm.emulator.snapshot().powered  # connect switched it on
    assert Cmd.POWER_ON in [f.cmd for f in arm.emulator.received()]
    attempts = record_stops(arm)
    try:
        move = asyncio.ensure_future(arm.move_joints([0, 0, 0, 0, 0, 0], 10))
        await until(lambda: arm.emulator.snapshot().moving, "the arm moving", 5.0)
        pulled = time.monotonic()
        await asyncio.to_thread(arm.emulator.disconnect)
        with pytest.raises(ArmError, match="serial error in get_angles") as excinfo:
            await move
        assert time.monotonic() - pulled < 1.5
        assert isinstance(excinfo.value.__cause__, serial.SerialException | termios.error)
        assert attempts and attempts[0] >= pulled
        with pytest.raises(ArmError, match="serial error"):  # and it stays an ArmError
            await arm.status()
    finally:
        start = time.monotonic()
        await arm.close()
        assert time.monotonic() - start < 2.5


# --- the gripper and the primitives -------------------------------------------------------


async def test_pick_sends_open_above_descend_close_lift_and_holds_the_block(rig: Rig) -> None:
    rig.hooks.world = world = new_world(PICK_AT)
    x, y = PICK_AT
    mark = rig.mark()
    result = await primitives(rig.arm).pick(x, y)
    frames = rig.since(mark)
    sent = commands(frames)
    assert [f.cmd for f in sent] == [
        Cmd.SET_GRIPPER_STATE,
        Cmd.SEND_COORDS,
        Cmd.SEND_COORDS,
        Cmd.SET_GRIPPER_STATE,
        Cmd.SEND_COORDS,
    ]
    assert sent[0].payload[:2] == bytes([0, MOTION.gripper_speed])  # open
    assert_flange_target(sent[1], x, y, MOTION.approach_height_mm)
    assert decode_coords(sent[1])[1:] == (MOTION.travel_speed, 0)
    assert_flange_target(sent[2], x, y, MOTION.grasp_height_mm)
    assert decode_coords(sent[2])[1:] == (MOTION.descend_speed, 1)  # a straight line down
    assert sent[3].payload[:2] == bytes([1, MOTION.gripper_speed])  # close
    assert_flange_target(sent[4], x, y, MOTION.lift_height_mm)
    # Each command waits for the last to be confirmed by polling, never by its reply alone.
    for a, b in itertools.pairwise(sent):
        between = [f.cmd for f in frames if a.time <= f.time <= b.time and f not in (a, b)]
        polls = Cmd.GET_COORDS if a.cmd == Cmd.SEND_COORDS else Cmd.GET_GRIPPER_VALUE
        assert between.count(polls) >= FAST.confirm_readings
    assert result.grip is not None and result.grip.holding and result.grip.value == 50
    assert world.held_block == 0
    tcp = rig.emu.snapshot().tcp
    assert (tcp.x, tcp.y, tcp.z) == pytest.approx((x, y, MOTION.lift_height_mm), abs=0.5)
    assert [r.step.label for r in result.steps] == ["open", "above", "descend", "grasp", "lift"]


async def test_place_sends_above_descend_open_lift_and_retreats_home(rig: Rig) -> None:
    rig.hooks.world = world = new_world(PICK_AT)
    motion = primitives(rig.arm)
    await motion.pick(*PICK_AT)
    x, y = PLACE_AT
    mark = rig.mark()
    result = await motion.place(x, y)
    sent = commands(rig.since(mark))
    assert [f.cmd for f in sent] == [
        Cmd.SEND_COORDS,
        Cmd.SEND_COORDS,
        Cmd.SET_GRIPPER_STATE,
        Cmd.SEND_COORDS,
        Cmd.SEND_ANGLES,
    ]
    assert_flange_target(sent[0], x, y, MOTION.approach_height_mm)
    assert_flange_target(sent[1], x, y, MOTION.place_height_mm)
    assert decode_coords(sent[1])[1:] == (MOTION.descend_speed, 1)
    assert sent[2].payload[:2] == bytes([0, MOTION.gripper_speed])
    assert_flange_target(sent[3], x, y, MOTION.lift_height_mm)
    home = [v / 100 for v in struct.unpack_from(">6h", sent[4].payload)]
    assert home == pytest.approx(OBSERVATION_ANGLES) and sent[4].payload[12] == MOTION.travel_speed
    block = world.block(0)
    assert world.held_block is None and block.z == 0.0
    # Released at the target (the world adds ~1.5 mm of placement noise).
    assert math.hypot(block.x * 1000 - x, block.y * 1000 - y) < 6.0
    assert rig.emu.snapshot().angles == pytest.approx(OBSERVATION_ANGLES, abs=1.5)
    assert result.grip is None and len(result.steps) == 5


async def test_closing_on_nothing_fails_the_pick_clearly_after_lifting_out(rig: Rig) -> None:
    x, y = PICK_AT  # the world is empty
    mark = rig.mark()
    with pytest.raises(GraspFailed, match=r"closed on nothing \(gripper 0 \(empty\)\)"):
        await primitives(rig.arm).pick(x, y)
    sent = commands(rig.since(mark))
    assert [f.cmd for f in sent][-3:] == [
        Cmd.SET_GRIPPER_STATE,  # the close
        Cmd.SET_GRIPPER_STATE,  # open again
        Cmd.SEND_COORDS,  # and lift back out of the blocks
    ]
    snap = rig.emu.snapshot()
    assert snap.tcp.z == pytest.approx(MOTION.lift_height_mm, abs=0.5)
    assert snap.gripper_value == 100


async def test_safety_refusals_send_nothing(rig: Rig) -> None:
    motion = primitives(rig.arm)
    mark, before = rig.mark(), rig.emu.snapshot().angles
    low = Primitives(rig.arm, LIMITS, MotionConfig(grasp_height_mm=5.0, place_height_mm=5.0))
    with pytest.raises(
        SafetyViolation, match=r"descend: \(150.0, 0.0, 5.0\) mm .* is 10.0 mm below"
    ) as low_exc:
        await low.pick(150.0, 0.0)
    assert low_exc.value.limit == "min_height" and low_exc.value.pose is not None
    with pytest.raises(
        SafetyViolation, match=r"above: \(320.0, 0.0, 80.0\) mm .*x 60.0…290.0 mm"
    ) as out:
        await motion.pick(320.0, 0.0)
    assert out.value.limit == "envelope"
    with pytest.raises(SafetyViolation, match=r"y -200.0…200.0 mm"):
        await motion.place(150.0, 250.0)
    fast = Primitives(rig.arm, LIMITS, MotionConfig(travel_speed=80))
    with pytest.raises(SafetyViolation, match="speed 80 exceeds the safety limit 60") as quick:
        await fast.pick(150.0, 0.0)
    assert quick.value.limit == "max_speed"
    with pytest.raises(SafetyViolation, match="speed 80"):
        await arm_home(sim_config(), rig.arm, motion=MotionConfig(travel_speed=80))
    assert rig.since(mark) == []  # not a single frame, not even the gripper's open
    assert rig.emu.snapshot().angles == before


class Person:
    """``is_clear`` for a person who steps in once the arm is descending, for ``stay_s``.

    The emulator runs slowly until the person leaves (time to step in), fast after."""

    def __init__(self, rig: Rig, stay_s: float) -> None:
        self.emu = rig.emu
        self.clock = rig.clock
        self.stay_s = stay_s
        self.arrived: float | None = None
        self.seen: list[tuple[bool, float]] = []  # (moving, tcp z) while present

    async def is_clear(self) -> bool:
        snap = self.emu.snapshot()
        if self.arrived is None:
            if snap.moving and snap.tcp.z < 60.0:
                self.arrived = time.monotonic()
                return False
            return True
        if time.monotonic() - self.arrived < self.stay_s:
            self.seen.append((snap.moving, snap.tcp.z))
            return False
        self.clock.set_rate(50.0)
        return True


async def above_slowly(rig: Rig, at: tuple[float, float]) -> None:
    """Put the arm above ``at`` quickly, then slow the emulator so a descent can be watched."""
    await rig.arm.move_to(Pose.down(*at, MOTION.approach_height_mm, MOTION.gripper_yaw_deg), 100)
    rig.clock.set_rate(2.0)  # the descent takes ~0.8 s


async def test_a_person_stops_the_arm_and_the_pick_resumes_once_clear(rig: Rig) -> None:
    rig.hooks.world = world = new_world(PICK_AT)
    await above_slowly(rig, PICK_AT)
    person = Person(rig, stay_s=0.4)
    mark = rig.mark()
    start = time.monotonic()
    result = await primitives(rig.arm).pick(*PICK_AT, is_clear=person.is_clear)
    assert person.arrived is not None and time.monotonic() - start > 0.4
    assert result.pauses == 1 and result.grip is not None and result.grip.holding
    assert world.held_block == 0
    cmds = [f.cmd for f in commands(rig.since(mark))]
    assert cmds == [
        Cmd.SET_GRIPPER_STATE,
        Cmd.SEND_COORDS,
        Cmd.SEND_COORDS,  # descending ...
        Cmd.STOP,  # ... a person: halt
        Cmd.SEND_COORDS,  # clear again: the descent re-sent from where the arm stood
        Cmd.SET_GRIPPER_STATE,
        Cmd.SEND_COORDS,
    ]
    # While the person was there the arm stood still, part-way down.
    still = person.seen[len(person.seen) // 2 :]
    assert still and not any(moving for moving, _ in still)
    heights = {round(z, 1) for _, z in still}
    assert len(heights) == 1 and MOTION.grasp_height_mm + 5 < heights.pop() < 60.0


async def test_a_person_who_stays_aborts_the_pick_with_the_arm_stopped(rig: Rig) -> None:
    rig.hooks.world = new_world(PICK_AT)
    await above_slowly(rig, PICK_AT)
    person = Person(rig, stay_s=math.inf)
    mark = rig.mark()
    with pytest.raises(WorkspaceOccupied, match=r"descend: a person stayed .* for 0.3 s"):
        await primitives(rig.arm, clear_timeout_s=0.3).pick(*PICK_AT, is_clear=person.is_clear)
    assert person.arrived is not None and 0.3 <= time.monotonic() - person.arrived < 2.0
    assert [f.cmd for f in commands(rig.since(mark))][-2:] == [Cmd.SEND_COORDS, Cmd.STOP]
    snap = rig.emu.snapshot()
    assert not snap.moving and snap.tcp.z > MOTION.grasp_height_mm + 5


async def test_people_are_ignored_when_pausing_is_off_and_a_failing_is_clear_stops() -> None:
    arm = DryRunArm()
    always_blocked_calls = 0

    async def blocked() -> bool:
        nonlocal always_blocked_calls
        always_blocked_calls += 1
        return False

    off = Primitives(arm, LIMITS, MOTION, pause_on_people=False)
    await off.pick(*PICK_AT, is_clear=blocked)
    assert always_blocked_calls == 0

    async def broken() -> bool:
        raise ArmError("activity signal lost")

    arm.commands.clear()
    with pytest.raises(ArmError, match="activity signal lost"):
        await primitives(arm).pick(*PICK_AT, is_clear=broken)
    assert arm.commands == []  # checked before the first step: nothing moved


# --- dry run and bring-up -----------------------------------------------------------------


def sim_config() -> Config:
    return Config(arm=ArmConfig(kind="sim"), calibration=CalibrationConfig(dir=DEFAULT_DIR))


async def test_dry_run_arm_logs_a_pick_and_place_and_can_miss() -> None:
    arm = DryRunArm()
    report = await arm_pick_place(
        Config(calibration=CalibrationConfig(dir=DEFAULT_DIR)), PICK_AT, PLACE_AT
    )
    assert report.pick.grip is not None and report.pick.grip.holding
    assert "pick at (210.0, -40.0) mm" in str(report) and "retreat" in str(report)
    await arm.connect()
    motion = primitives(arm)
    await motion.pick(*PICK_AT)
    await motion.place(*PLACE_AT)
    assert arm.commands == [
        "open_gripper",
        "move_to",
        "move_to",
        "close_gripper",
        "move_to",
        *("move_to", "move_to", "open_gripper", "move_to", "move_joints"),
    ]
    assert (await arm.status()).pose == OBSERVATION_POSE
    with pytest.raises(GraspFailed):
        await primitives(DryRunArm(grasp_succeeds=False)).pick(*PICK_AT)


async def test_bringup_functions_on_the_sim_arm(rig: Rig) -> None:
    config = sim_config()
    assert parse_xy(" 150, -40 ") == (150.0, -40.0)
    for bad in ("150", "a,b", "1,2,3", "nan,0"):
        with pytest.raises(ValueError, match=r"X,Y|finite"):
            parse_xy(bad)
    rig.hooks.world = new_world(PICK_AT)
    report = await arm_pick_place(config, PICK_AT, PLACE_AT, rig.arm)
    assert report.pick.grip is not None and report.pick.grip.holding
    assert f"total {report.seconds:.2f} s" in str(report)
    assert "empty" in str(await arm_gripper(config, "close", rig.arm))  # nothing left to grip
    assert (await arm_gripper(config, "open", rig.arm)).value == 100
    status = await arm_home(config, rig.arm)
    assert status.angles == pytest.approx(OBSERVATION_ANGLES, abs=1.5)
    assert (await arm_status(config, rig.arm)).powered
    # A refused target is refused before the arm is even opened.
    with pytest.raises(SafetyViolation):
        await arm_pick_place(config, PICK_AT, (400.0, 0.0))
    # The sim arm bring-up builds: an emulator with a block where it will pick.
    sim = open_arm(config, sim_blocks_mm=(PICK_AT,))
    assert isinstance(sim, SimArm)
    assert isinstance(sim.emulator, MyCobot280Emulator)
    await sim.close()
    assert not sim.emulator.is_connected


# --- partial opening and the bring-up command line ------------------------------------------


async def test_a_partial_open_sends_a_proportional_value_and_waits_for_it(rig: Rig) -> None:
    mark = rig.mark()
    grip = await rig.arm.open_gripper(100, 36.0)
    sent = [f for f in rig.since(mark) if f.cmd == Cmd.SET_GRIPPER_VALUE]
    assert len(sent) == 1 and sent[0].payload[:2] == bytes([60, 100])  # 36 of 60 mm
    assert grip.value == pytest.approx(60, abs=1) and not grip.holding
    assert rig.emu.snapshot().gripper_value == pytest.approx(60, abs=1)
    with pytest.raises(ArmError, match="exceeds its stroke 60"):
        await rig.arm.open_gripper(100, 70.0)
    assert (await DryRunArm().open_gripper(50, 30.0)).value == 50


def test_motion_settings_come_from_the_arm_section() -> None:
    arm = ArmConfig(speed=35, approach_height_mm=90.0, descend_speed=15, gripper_yaw_deg=10.0)
    motion = MotionConfig.from_config(arm)
    assert (motion.travel_speed, motion.approach_height_mm) == (35, 90.0)
    assert (motion.descend_speed, motion.gripper_yaw_deg) == (15, 10.0)
    with pytest.raises(ValueError, match="approach_height_mm and lift_height_mm"):
        ArmConfig(approach_height_mm=10.0)


def test_the_arm_command_line_on_the_emulator() -> None:
    from typer.testing import CliRunner

    from assistd.cli import app

    runner = CliRunner()
    config = str(Path(__file__).resolve().parents[1] / "configs" / "sim.toml")
    status = runner.invoke(app, ["arm", "--config", config, "--sim", "status"])
    assert status.exit_code == 0, status.output
    assert "power   on" in status.output and "gripper 100" in status.output
    closed = runner.invoke(app, ["arm", "--sim", "--config", config, "gripper", "close"])
    assert closed.exit_code == 0 and "empty" in closed.output
    refused = runner.invoke(
        app, ["arm", "--sim", "pick-place", "--from", "210,-40", "--to", "400,0"]
    )
    assert refused.exit_code == 2 and "refused before moving" in refused.output
    assert "outside the workspace envelope" in refused.output
    bad = runner.invoke(app, ["arm", "pick-place", "--from", "210", "--to", "150,0"])
    assert bad.exit_code == 2 and "expected X,Y in millimetres" in bad.output
    missing = runner.invoke(app, ["arm", "--config", "/nonexistent.toml", "status"])
    assert missing.exit_code == 2 and "config file not found" in missing.output
    gone = runner.invoke(
        app, ["arm", "--port", "/dev/assistd-no-port", "--config", _mycobot(), "home"]
    )
    assert gone.exit_code == 1 and "cannot open serial port /dev/assistd-no-port" in gone.output


def _mycobot() -> str:
    import tempfile

    path = Path(tempfile.mkdtemp()) / "arm.toml"
    path.write_text(f'[arm]\nkind = "mycobot"\n[calibration]\ndir = "{DEFAULT_DIR}"\n')
    return str(path)
