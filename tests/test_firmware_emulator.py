"""The myCobot 280 firmware emulator, driven by the real ``pymycobot.MyCobot280`` over a pty.

One emulator and one connected ``MyCobot280`` are shared by the module (its constructor sleeps
1.5 s). The emulator runs on a :class:`StepClock`: it follows real time, but a test can freeze
it and step it, which makes motion timing exact, or jump it forward to finish a motion at once.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import termios
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import serial

from assistd.geometry.kinematics import (
    JOINT_MAX_DEG,
    JOINT_MIN_DEG,
    dh_frames,
    dh_frames_many,
    forward_kinematics,
    inverse_kinematics,
    joint_origins,
    matrix_to_pose,
    pose_to_matrix,
)
from assistd.sim.firmware import (
    ArmSnapshot,
    Cmd,
    EmulatorConfig,
    FirmwareFaults,
    FrameParser,
    MyCobot280Emulator,
    Pose,
    Silence,
    encode_frame,
)

# pymycobot's package __init__ imports myagvpro, which calls the deprecated
# locale.getdefaultlocale() at import time; under filterwarnings=error that would fail collection.
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", "'locale.getdefaultlocale'", DeprecationWarning)
    from pymycobot import MyCobot280

HOME = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
SPEED_50_DPS = 160.0 * 0.5  # EmulatorConfig.max_joint_speed_dps at speed 50
PYMYCOBOT_GIVE_UP_S = 1.5  # three tries of 0.5 s each

# ---------------------------------------------------------------------------------------------
# Fixtures and helpers
# ---------------------------------------------------------------------------------------------


class StepClock:
    """A monotonic clock that follows real time, or stands still and moves when told to."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._offset = 0.0
        self._frozen_at: float | None = None
        self._rate = 1.0
        self._base = time.monotonic()

    def __call__(self) -> float:
        with self._lock:
            return self._now()

    def _now(self) -> float:
        if self._frozen_at is not None:
            return self._frozen_at
        return self._base + self._rate * (time.monotonic() - self._base) + self._offset

    def freeze(self) -> None:
        with self._lock:
            self._frozen_at = self._now()

    def advance(self, seconds: float) -> None:
        with self._lock:
            if self._frozen_at is not None:
                self._frozen_at += seconds
            else:
                self._offset += seconds

    def run(self, rate: float = 1.0) -> None:
        """Follow real time again, ``rate`` times as fast, from where the clock stands."""
        with self._lock:
            now = self._now()
            self._frozen_at = None
            self._rate = rate
            self._base = time.monotonic()
            self._offset = now - self._base


@dataclass
class RecordingWorld:
    """World hooks that remember what they were told."""

    width_mm: float | None = None
    fail: bool = False
    closes: list[Pose] = field(default_factory=list)
    opens: list[Pose] = field(default_factory=list)
    ticks: list[ArmSnapshot] = field(default_factory=list)

    def on_gripper_close(self, tcp: Pose) -> float | None:
        self.closes.append(tcp)
        if self.fail:
            raise RuntimeError("world exploded")
        return self.width_mm

    def on_gripper_open(self, tcp: Pose) -> None:
        self.opens.append(tcp)

    def on_tick(self, snapshot: ArmSnapshot) -> None:
        self.ticks.append(snapshot)

    def reset(self) -> None:
        self.width_mm, self.fail = None, False
        self.closes.clear()
        self.opens.clear()
        self.ticks.clear()


@dataclass
class Rig:
    emu: MyCobot280Emulator
    mc: Any  # pymycobot is untyped
    clock: StepClock
    world: RecordingWorld


def connect(port: str) -> Any:
    """``MyCobot280(port, 1000000)`` without its side effect on the root logger."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        return MyCobot280(port, 1000000)
    finally:
        for handler in root.handlers[:]:
            if handler not in handlers:
                root.removeHandler(handler)
        root.setLevel(level)


def wait_until(predicate: Callable[[], bool], timeout: float = 3.0) -> float:
    """Poll until true; the seconds it took. Fails the test instead of hanging it."""
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout:
            pytest.fail(f"condition not met within {timeout} s")
        time.sleep(0.005)
    return time.monotonic() - start


def timed(call: Callable[[], Any]) -> tuple[Any, float]:
    start = time.monotonic()
    result = call()
    return result, time.monotonic() - start


def sent(emu: MyCobot280Emulator, cmd: int, since: int) -> int:
    """How many frames with ``cmd`` the firmware received after the first ``since``."""
    return sum(1 for f in emu.received()[since:] if f.cmd == cmd)


def assert_pose_close(got: list[float], want: list[float], mm: float, deg: float) -> None:
    assert len(got) == 6, got
    for i in range(3):
        assert abs(got[i] - want[i]) <= mm, (got, want)
    rot = (
        pose_to_matrix([0, 0, 0, *got[3:]])[:3, :3].T @ pose_to_matrix([0, 0, 0, *want[3:]])[:3, :3]
    )
    turn = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rot) - 1) / 2))))
    assert turn <= deg, (got, want)


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    clock, world = StepClock(), RecordingWorld()
    emu = MyCobot280Emulator(hooks=world, clock=clock)
    mc = connect(emu.port)
    yield Rig(emu, mc, clock, world)
    mc.close()
    emu.close()


@pytest.fixture
def arm(rig: Rig) -> Rig:
    """The shared rig, back at home with the gripper open, no faults, real-time clock."""
    emu, mc, clock = rig.emu, rig.mc, rig.clock
    emu.faults = FirmwareFaults()
    clock.run()
    assert mc.power_on() == 1
    assert mc.stop() == 1
    assert mc.set_fresh_mode(0) == 1
    assert mc.set_end_type(0) == 1
    assert mc.set_gripper_state(0, 100) == 1
    assert mc.send_angles(HOME, 100) == 1
    clock.advance(10.0)  # finish both at once
    wait_until(lambda: mc.is_moving() == 0 and mc.is_gripper_moving() == 0)
    assert mc.clear_error_information() == 1
    assert mc.get_angles() == HOME
    rig.world.reset()
    return rig


# ---------------------------------------------------------------------------------------------
# Frames and kinematics, without a host
# ---------------------------------------------------------------------------------------------


def test_frame_parser_resyncs_on_garbage_bad_length_and_bad_footer() -> None:
    good = encode_frame(Cmd.GET_ANGLES)
    angles = encode_frame(Cmd.SEND_ANGLES, bytes(13))
    stream = (
        b"\x00\x13\xfa"  # line noise
        + b"\xfe\xfe\xff\x20\xfa"  # LEN 255: impossible
        + b"\xfe\xfe\x03\x12\x01\x00"  # right length, wrong footer
        + good
        + b"\xfe"  # a lone header byte before a real frame
        + angles
    )
    parser = FrameParser()
    frames = [f for i in range(len(stream)) for f in parser.feed(stream[i : i + 1])]
    assert frames == [(Cmd.GET_ANGLES, b""), (Cmd.SEND_ANGLES, bytes(13))]
    assert parser.bad_frames == 3  # the lone FE and the next header read as FE FE LEN=FE
    # The same stream in one piece gives the same frames.
    assert FrameParser().feed(stream) == frames


def test_frame_parser_keeps_a_frame_split_across_reads() -> None:
    frame = encode_frame(Cmd.SEND_COORDS, bytes(range(14)))
    parser = FrameParser()
    assert parser.feed(frame[:5]) == []
    assert parser.feed(frame[5:]) == [(Cmd.SEND_COORDS, bytes(range(14)))]


def test_frame_parser_gives_up_a_stale_partial_frame_but_keeps_frames_inside_it() -> None:
    parser = FrameParser()
    # A header claiming 16 bytes, then a whole real frame: not enough bytes to close the first.
    assert parser.feed(b"\xfe\xfe\x10\x25" + encode_frame(Cmd.IS_POWER_ON)) == []
    assert parser.expire() == [(Cmd.IS_POWER_ON, b"")]
    assert parser.pending == 0


def test_forward_kinematics_at_zero_matches_the_280_geometry() -> None:
    # At zero angles the arm points straight up: z is the 412.67 mm pymycobot enforces as the
    # coordinate limit (131.22 + 110.4 + 96 + 75.05), offset sideways by d4 and d6.
    x, y, z, rx, ry, rz = matrix_to_pose(forward_kinematics(HOME))
    assert (round(x, 2), round(y, 2), round(z, 2)) == (45.6, -63.4, 412.67)
    assert (round(rx, 2), round(ry, 2), round(rz, 2)) == (-90.0, 0.0, -90.0)
    points = joint_origins(HOME)
    assert len(points) == 7 and points[0] == (0.0, 0.0, 0.0)
    assert points[1][2] == pytest.approx(131.22)


def test_forward_kinematics_of_many_configurations_at_once_is_the_same() -> None:
    q = np.random.default_rng(3).uniform(JOINT_MIN_DEG, JOINT_MAX_DEG, (50, 6))
    many = dh_frames_many(q)
    assert many.shape == (50, 7, 4, 4)
    for angles, frames in zip(q, many, strict=True):
        assert np.allclose(frames, np.stack(dh_frames(angles)), atol=1e-9)


def test_inverse_kinematics_round_trips_and_refuses_the_unreachable() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        q = rng.uniform(JOINT_MIN_DEG, JOINT_MAX_DEG)
        target = forward_kinematics(q)
        seed = q + rng.normal(0.0, 3.0, 6)
        solution = inverse_kinematics(target, seed)
        assert solution is not None
        assert np.allclose(forward_kinematics(solution), target, atol=1e-6)
        # The nearest solution to the seed: never farther than q itself, which is one.
        assert np.sum((solution - seed) ** 2) <= np.sum((q - seed) ** 2) + 1e-6
    seed = np.zeros(6)
    assert inverse_kinematics(pose_to_matrix([281, 281, 400, 0, 0, 0]), seed) is None
    # Inside the reach sphere but outside joint 2's and 3's limits.
    assert inverse_kinematics(pose_to_matrix([0, 0, -60, 0, 0, 0]), seed) is None


def test_pose_matrix_round_trip_including_gimbal_lock() -> None:
    for coords in ([100, -50, 200, -180, 0, -90], [1, 2, 3, 30, 90, 0], [1, 2, 3, 30, -90, 0]):
        assert np.allclose(
            pose_to_matrix(matrix_to_pose(pose_to_matrix(coords))), pose_to_matrix(coords)
        )


def test_wire_bytes_and_reopening_the_port() -> None:
    with MyCobot280Emulator() as emu:
        for _ in range(2):  # the port survives the host closing it, like a real tty
            with serial.Serial(emu.port, 1000000, timeout=0.2) as port:
                port.write(bytes.fromhex("fefe0210fa"))  # power_on
                assert port.read(6) == bytes.fromhex("fefe031001fa")  # ack: data [01]
                port.write(bytes.fromhex("fefe0220fa"))  # get_angles
                assert port.read(17) == bytes.fromhex("fefe0e20") + bytes(12) + b"\xfa"
                port.write(bytes.fromhex("fefe0223fa"))  # get_coords: mm×10, deg×100
                coords = struct.pack(">6h", 456, -634, 4127, -9000, 0, -9000)
                assert port.read(17) == bytes.fromhex("fefe0e23") + coords + b"\xfa"
                port.write(bytes.fromhex("fefe0299fa"))  # a code the firmware does not know
                assert port.read(1) == b""


# ---------------------------------------------------------------------------------------------
# Driven by pymycobot
# ---------------------------------------------------------------------------------------------


def test_status_getters_answer(arm: Rig) -> None:
    mc = arm.mc
    assert mc.is_power_on() == 1
    assert mc.get_system_version() == 7.2
    assert mc.get_basic_version() == 1.1
    assert mc.get_modify_version() == 1
    assert mc.is_controller_connected() == 1
    assert mc.get_error_information() == 0
    assert mc.get_fresh_mode() == 0
    assert mc.is_free_mode() == 0
    assert mc.check_async_or_sync() == 1
    assert mc.get_joint_min_angle(2) == -140.0
    assert mc.get_joint_max_angle(5) == 160.0
    assert mc.is_servo_enable(3) == 1
    assert mc.get_servo_voltages() == [8.0] * 6
    assert mc.get_servo_temps() == [32] * 6
    assert mc.get_tool_reference() == [0.0] * 6
    assert mc.get_digital_input(19) == 0
    assert mc.set_color(0, 255, 0) == 1


def test_power_and_servos(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    assert mc.power_off() == 1
    assert mc.is_power_on() == 0
    assert mc.is_all_servo_enable() == 0
    # The command is acknowledged but a powered-off arm does not move.
    assert mc.send_angles([30, 0, 0, 0, 0, 0], 100) == 1
    clock.advance(5.0)
    assert mc.is_moving() == 0
    assert mc.get_angles() == HOME
    assert mc.power_on() == 1
    assert mc.is_power_on() == 1
    assert mc.release_all_servos() == 1
    assert mc.is_all_servo_enable() == 0
    assert mc.focus_all_servos() == 1
    assert mc.is_all_servo_enable() == 1


def test_send_angles_interpolates_at_speed_proportional_rate(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    clock.freeze()
    target = [90.0, -30.0, 0.0, 0.0, 0.0, 0.0]
    duration = 90.0 / SPEED_50_DPS  # the largest joint change sets the pace: 1.125 s
    assert mc.send_angles(target, 50) == 1
    assert mc.is_moving() == 1
    assert mc.is_in_position(target, 0) == 0
    clock.advance(duration / 2)
    half = mc.get_angles()
    assert half[0] == pytest.approx(45.0, abs=0.02)
    assert half[1] == pytest.approx(-15.0, abs=0.02)  # all joints arrive together
    assert mc.is_moving() == 1
    clock.advance(duration / 2 + 1e-3)
    assert mc.get_angles() == target
    assert mc.is_moving() == 0
    assert mc.is_in_position(target, 0) == 1
    # Back at half the speed: after the same time only half the way.
    assert mc.send_angles(HOME, 25) == 1
    clock.advance(duration)
    assert mc.get_angles()[0] == pytest.approx(45.0, abs=0.02)
    clock.advance(duration + 1e-3)
    assert mc.get_angles() == HOME
    # A third of the distance at speed 50 takes a third of the time.
    assert mc.send_angle(1, 30.0, 50) == 1
    clock.advance(duration / 3 - 0.01)
    assert mc.is_moving() == 1
    clock.advance(0.011)
    assert mc.is_moving() == 0
    assert mc.get_angles()[0] == 30.0


def test_motion_in_real_time_is_moving_during_and_not_after(arm: Rig) -> None:
    mc = arm.mc
    result, send_s = timed(lambda: mc.send_angles([90.0, 0, 0, 0, 0, 0], 50))
    assert result == 1
    assert send_s < 0.1  # returns long before the motion ends
    assert mc.is_moving() == 1
    took = wait_until(lambda: mc.is_moving() == 0)
    assert took == pytest.approx(90.0 / SPEED_50_DPS, abs=0.1)
    assert mc.get_angles() == [90.0, 0, 0, 0, 0, 0]


def test_accelerated_clock_runs_motion_faster_than_real_time(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    clock.run(rate=10.0)
    assert mc.send_angles([90.0, 0, 0, 0, 0, 0], 50) == 1
    took = wait_until(lambda: mc.is_moving() == 0)
    assert took == pytest.approx(90.0 / SPEED_50_DPS / 10.0, abs=0.05)


def test_send_coords_round_trip_through_the_kinematics(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    target = [200.0, -60.0, 120.0, -180.0, 0.0, -90.0]
    assert mc.send_coords(target, 100) == 1
    clock.advance(5.0)
    wait_until(lambda: mc.is_moving() == 0)
    assert_pose_close(mc.get_coords(), target, mm=0.15, deg=0.05)
    assert mc.is_in_position(target, 1) == 1
    # The joint angles the firmware chose really reach the pose (FK of what get_angles says).
    assert_pose_close(matrix_to_pose(forward_kinematics(mc.get_angles())), target, 0.3, 0.1)
    # One axis at a time, orientation kept.
    assert mc.send_coord(3, 180.0, 100) == 1
    clock.advance(5.0)
    assert_pose_close(mc.get_coords(), [200.0, -60.0, 180.0, -180.0, 0.0, -90.0], 0.15, 0.05)
    # angles_to_coords is FK only: the arm does not move.
    assert mc.angles_to_coords(HOME) == [45.6, -63.4, 412.7, -90.0, 0.0, -90.0]
    assert mc.is_moving() == 0


def test_end_type_tool_reports_and_targets_the_tool_frame(arm: Rig) -> None:
    mc, emu, clock = arm.mc, arm.emu, arm.clock
    assert mc.set_tool_reference([0.0, 0.0, 100.0, 0.0, 0.0, 0.0]) == 1
    assert mc.get_tool_reference() == [0.0, 0.0, 100.0, 0.0, 0.0, 0.0]
    assert mc.set_end_type(1) == 1
    assert mc.get_end_type() == 1
    # The same 100 mm as the emulated gripper's fingertips: get_coords now reports them.
    assert_pose_close(mc.get_coords(), emu.snapshot().tcp.as_list(), 0.15, 0.05)
    target = [200.0, -60.0, 20.0, -180.0, 0.0, -90.0]
    assert mc.send_coords(target, 100) == 1
    clock.advance(5.0)
    assert_pose_close(mc.get_coords(), target, 0.15, 0.05)
    assert_pose_close(emu.snapshot().tcp.as_list(), target, 0.15, 0.05)
    assert mc.set_end_type(0) == 1
    assert mc.get_coords()[2] == pytest.approx(120.0, abs=0.15)  # the flange, 100 mm above


def test_unreachable_coords_are_ignored_with_error_32(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    assert mc.send_coords([281.0, 281.0, 400.0, 0.0, 0.0, 0.0], 50) == 1
    assert mc.is_moving() == 0
    clock.advance(2.0)
    assert mc.get_angles() == HOME
    assert mc.get_error_information() == 32


def test_linear_mode_moves_on_a_straight_line(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    start = [200.0, -60.0, 200.0, -180.0, 0.0, -90.0]
    end = [150.0, 60.0, 120.0, -180.0, 0.0, -90.0]

    def midpoint_off_line(mode: int) -> float:
        assert mc.send_coords(start, 100) == 1
        clock.advance(5.0)
        wait_until(lambda: mc.is_moving() == 0)
        clock.freeze()
        assert mc.send_coords(end, 50, mode) == 1
        clock.advance(0.3)  # well inside either motion
        x, y, z = mc.get_coords()[:3]
        clock.run()
        clock.advance(10.0)
        wait_until(lambda: mc.is_moving() == 0)
        assert_pose_close(mc.get_coords(), end, 0.15, 0.05)
        a, b, p = np.array(start[:3]), np.array(end[:3]), np.array([x, y, z])
        along = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        assert 0.05 < along < 0.95
        return float(np.linalg.norm(p - (a + along * (b - a))))

    assert midpoint_off_line(1) < 0.3
    assert midpoint_off_line(0) > 5.0  # joint interpolation bows away from the line


def test_pause_freezes_progress_and_resume_continues(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    clock.freeze()
    assert mc.send_angles([60.0, 0, 0, 0, 0, 0], 50) == 1  # 0.75 s
    clock.advance(0.25)
    assert mc.pause() == 1
    assert mc.is_paused() == 1
    assert mc.is_moving() == 0  # the joints stand still while paused
    clock.advance(2.0)
    assert mc.get_angles()[0] == pytest.approx(20.0, abs=0.02)
    assert mc.resume() == 1
    assert mc.is_paused() == 0
    assert mc.is_moving() == 1
    clock.advance(0.25)
    assert mc.get_angles()[0] == pytest.approx(40.0, abs=0.02)
    clock.advance(0.26)
    assert mc.get_angles()[0] == 60.0
    assert mc.is_moving() == 0


def test_stop_halts_and_drops_the_queue(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    clock.freeze()
    assert mc.send_angles([40.0, 0, 0, 0, 0, 0], 50) == 1  # 0.5 s
    assert mc.send_angles([40.0, 40.0, 0, 0, 0, 0], 50) == 1  # queued behind it
    assert mc.get_angles_plan() == [40.0, 40.0, 0, 0, 0, 0]
    clock.advance(0.25)
    assert mc.stop() == 1
    assert mc.is_moving() == 0
    clock.advance(3.0)
    assert mc.get_angles() == [20.0, 0, 0, 0, 0, 0]


def test_fresh_mode_0_queues_and_1_replaces(arm: Rig) -> None:
    mc, clock = arm.mc, arm.clock
    clock.freeze()
    assert mc.send_angles([40.0, 0, 0, 0, 0, 0], 50) == 1  # 0.5 s
    assert mc.send_angles([0.0, 0, 0, 0, 0, 0], 50) == 1
    clock.advance(0.25)
    assert mc.get_angles()[0] == pytest.approx(20.0, abs=0.02)  # the first, on its way out
    clock.advance(0.5)
    assert mc.get_angles()[0] == pytest.approx(20.0, abs=0.02)  # the queued one, on its way back
    clock.advance(0.26)
    assert mc.get_angles()[0] == 0.0
    assert mc.set_fresh_mode(1) == 1
    assert mc.get_fresh_mode() == 1
    assert mc.send_angles([40.0, 0, 0, 0, 0, 0], 50) == 1
    clock.advance(0.25)
    assert mc.send_angles([0.0, 0, 0, 0, 0, 0], 50) == 1  # turn back at 20°
    clock.advance(0.25 + 1e-3)
    assert mc.get_angles()[0] == 0.0
    assert mc.is_moving() == 0


def test_gripper_closing_on_a_block_reports_its_width(arm: Rig) -> None:
    mc, clock, world = arm.mc, arm.clock, arm.world
    assert mc.send_coords([200.0, -60.0, 120.0, -180.0, 0.0, -90.0], 100) == 1
    clock.advance(5.0)
    wait_until(lambda: mc.is_moving() == 0)
    flange = pose_to_matrix(mc.get_coords())
    offset = np.eye(4)
    offset[:3, 3] = EmulatorConfig().gripper_tcp_offset_mm
    tcp = Pose.from_matrix(flange @ offset)
    assert tcp.z == pytest.approx(20.0, abs=0.2)  # pointing down, 100 mm below the flange

    world.width_mm = 30.0
    clock.freeze()
    assert mc.set_gripper_state(1, 50) == 1
    assert len(world.closes) == 1
    assert_pose_close(world.closes[0].as_list(), tcp.as_list(), 0.2, 0.05)
    assert mc.is_gripper_moving() == 1
    clock.advance(0.3)
    assert mc.get_gripper_value() == 75  # 100 → 50 takes 0.6 s at speed 50
    clock.advance(1.0)
    assert mc.is_gripper_moving() == 0
    assert mc.get_gripper_value() == 50  # stopped on the 30 mm block (60 mm stroke)

    assert mc.set_gripper_state(0, 50) == 1
    assert len(world.opens) == 1
    assert_pose_close(world.opens[0].as_list(), tcp.as_list(), 0.2, 0.05)
    clock.advance(1.0)
    assert mc.get_gripper_value() == 100


def test_gripper_closing_on_nothing_closes_fully(arm: Rig) -> None:
    mc, clock, world = arm.mc, arm.clock, arm.world
    clock.freeze()
    assert mc.set_gripper_state(1, 100) == 1
    assert len(world.closes) == 1
    clock.advance(1.0)
    assert mc.get_gripper_value() == 0
    assert mc.set_gripper_value(70, 100) == 1
    assert mc.is_gripper_moving() == 1
    clock.advance(1.0)
    assert mc.get_gripper_value() == 70
    assert mc.is_gripper_moving() == 0
    assert len(world.opens) == 1


def test_world_sees_every_motion_tick_with_the_gripper_pose(arm: Rig) -> None:
    mc, world = arm.mc, arm.world
    assert mc.send_angles([30.0, -20.0, 0, 0, 0, 0], 100) == 1
    wait_until(lambda: mc.is_moving() == 0)
    wait_until(lambda: bool(world.ticks) and not world.ticks[-1].moving)
    moving = [t for t in world.ticks if t.moving]
    assert len(moving) >= 5  # ~0.19 s of motion at a 10 ms tick
    xs = [t.tcp.x for t in moving]
    assert len(set(xs)) == len(xs)  # the gripper moved on every tick
    final = world.ticks[-1]
    assert final.angles == pytest.approx((30.0, -20.0, 0, 0, 0, 0))
    assert final.joint_points == tuple(joint_origins(final.angles))
    assert arm.emu.snapshot().angles == final.angles


def test_a_failing_world_hook_does_not_kill_the_firmware(
    arm: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    mc, world = arm.mc, arm.world
    world.fail = True
    with caplog.at_level(logging.ERROR, logger="assistd.sim.firmware"):
        assert mc.set_gripper_state(1, 100) == 1
    assert "on_gripper_close failed" in caplog.text
    assert mc.is_power_on() == 1


def test_garbage_on_the_line_does_not_break_the_next_command(arm: Rig) -> None:
    mc, emu = arm.mc, arm.emu
    bad_before = emu.bad_frames
    mc._serial_port.write(b"\x00\xfe\xfe\x7f\x20\xfa\xfe\xfe\x03\x12\x00\x00\x13")
    assert mc.get_angles() == HOME
    assert emu.bad_frames == bad_before + 2
    # A header promising more bytes than ever come would swallow the next command; the
    # firmware gives it up once the line is idle, in time for pymycobot's first try.
    mc._serial_port.write(b"\xfe\xfe\x1d\x20")
    time.sleep(0.01)
    result, took = timed(mc.get_angles)
    assert result == HOME
    assert took < 0.3


# ---------------------------------------------------------------------------------------------
# Faults
# ---------------------------------------------------------------------------------------------


def test_silent_set_commands_run_but_pymycobot_gives_up(arm: Rig) -> None:
    mc, emu, clock = arm.mc, arm.emu, arm.clock
    emu.faults = FirmwareFaults(silence=Silence.SETS)
    assert mc.is_power_on() == 1  # getters still answer
    mark = len(emu.received())
    result, took = timed(lambda: mc.send_angles([20.0, 0, 0, 0, 0, 0], 100))
    assert result == -1
    assert took == pytest.approx(PYMYCOBOT_GIVE_UP_S, abs=0.15)
    assert sent(emu, Cmd.SEND_ANGLES, mark) == 3  # pymycobot tried three times
    clock.advance(2.0)
    assert mc.get_angles() == [20.0, 0, 0, 0, 0, 0]  # and the firmware did move


def test_silent_firmware_answers_nothing_and_does_nothing(arm: Rig) -> None:
    mc, emu, clock = arm.mc, arm.emu, arm.clock
    emu.faults = FirmwareFaults(silence=Silence.ALL)
    result, took = timed(mc.get_angles)
    assert result == -1
    assert took == pytest.approx(PYMYCOBOT_GIVE_UP_S, abs=0.15)
    assert mc.send_angles([20.0, 0, 0, 0, 0, 0], 100) == -1
    clock.advance(2.0)
    emu.faults = FirmwareFaults()
    assert mc.get_angles() == HOME


def test_late_replies(arm: Rig) -> None:
    mc, emu = arm.mc, arm.emu

    def get_angles_with_delay(delay: float) -> tuple[Any, float, int]:
        emu.faults = FirmwareFaults(reply_delay_s=delay)
        mark = len(emu.received())
        result, took = timed(mc.get_angles)
        emu.faults = FirmwareFaults()
        wait_until(lambda: emu.pending_replies == 0)
        time.sleep(0.05)  # let the stale replies land, so the next call flushes them
        return result, took, sent(emu, Cmd.GET_ANGLES, mark)

    # Within pymycobot's 0.5 s: answered, just late.
    result, took, tries = get_angles_with_delay(0.2)
    assert (result, tries) == (HOME, 1)
    assert took == pytest.approx(0.2, abs=0.05)
    # Past 0.5 s the first try times out, but the retry reads the first try's late reply.
    result, took, tries = get_angles_with_delay(0.7)
    assert (result, tries) == (HOME, 2)
    assert took == pytest.approx(0.7, abs=0.05)
    # Past the third try's window (1.5 s): -1.
    result, took, tries = get_angles_with_delay(1.7)
    assert (result, tries) == (-1, 3)
    assert took == pytest.approx(PYMYCOBOT_GIVE_UP_S, abs=0.15)
    assert mc.get_angles() == HOME  # and the stale replies did not confuse the next call


def test_disconnect_makes_the_port_vanish() -> None:
    with MyCobot280Emulator(faults=FirmwareFaults(silence=Silence.ALL)) as emu:
        mc = connect(emu.port)
        try:
            assert emu.received() == []  # the constructor sends nothing
            # Pulled while pymycobot waits for a reply: pyserial's read fails.
            pull = threading.Timer(0.2, emu.disconnect)
            pull.start()
            with pytest.raises(serial.SerialException, match="returned no data"):
                mc.get_angles()
            pull.join()
            assert not emu.is_connected
            assert not os.path.exists(emu.port)
            # Every later call: pymycobot's reset_input_buffer (tcflush) hits the hung-up tty.
            # termios.error is not an OSError nor a SerialException.
            with pytest.raises(termios.error) as excinfo:
                mc.is_power_on()
            assert excinfo.value.args[0] == 5  # EIO
            with pytest.raises(termios.error):
                mc.send_angles(HOME, 50)
            with pytest.raises(serial.SerialException, match="could not open port"):
                connect(emu.port)
        finally:
            mc.close()


def test_close_is_bounded_and_idempotent() -> None:
    emu = MyCobot280Emulator()
    port = emu.port
    _, took = timed(emu.close)
    assert took < 0.5
    assert not emu._thread.is_alive()
    assert not os.path.exists(port)
    emu.close()
