"""The myCobot 280 serial protocol: frame layout, command codes, and the values on the wire.

Frames are ``FE FE LEN CMD DATA… FA``; multi-byte values are big-endian int16 (angles in
degrees × 100, positions in millimetres × 10). The whole protocol, as pymycobot 4.0.7 speaks
it, is in docs/firmware-emulator.md.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from typing import Final, TypeAlias

import numpy as np
from numpy.typing import NDArray

# Six joint angles or six coordinates, as a list (the wire) or an array (the model).
Six: TypeAlias = "Sequence[float] | NDArray[np.float64]"

HEADER: Final = 0xFE
FOOTER: Final = 0xFA
# pymycobot's own frames are at most LEN 26 (solve_inv_kinematics); anything much longer is
# garbage that happens to start with FE FE, so the parser resyncs instead of waiting for it.
MAX_REQUEST_LEN: Final = 64
# pymycobot's reader discards frames whose LEN byte is above 30.
MAX_REPLY_LEN: Final = 30


class Cmd(enum.IntEnum):
    """Command codes of the myCobot 280 protocol, named after pymycobot's ``ProtocolCode``."""

    MODIFY_VERSION = 0x01
    SOFTWARE_VERSION = 0x02
    CLEAR_COMMAND_QUEUE = 0x05
    CHECK_ASYNC_OR_SYNC = 0x06
    GET_ERROR_INFO = 0x07
    CLEAR_ERROR_INFO = 0x08
    POWER_ON = 0x10
    POWER_OFF = 0x11
    IS_POWER_ON = 0x12
    RELEASE_ALL_SERVOS = 0x13
    IS_CONTROLLER_CONNECTED = 0x14
    SET_FRESH_MODE = 0x16
    GET_FRESH_MODE = 0x17
    SET_FREE_MODE = 0x1A
    IS_FREE_MODE = 0x1B
    SET_VISION_MODE = 0x1D
    GET_ANGLES = 0x20
    SEND_ANGLE = 0x21
    SEND_ANGLES = 0x22
    GET_COORDS = 0x23
    SEND_COORD = 0x24
    SEND_COORDS = 0x25
    PAUSE = 0x26
    IS_PAUSED = 0x27
    RESUME = 0x28
    STOP = 0x29
    IS_IN_POSITION = 0x2A
    IS_MOVING = 0x2B
    JOG_ANGLE = 0x30
    JOG_COORD = 0x32
    JOG_INCREMENT = 0x33
    JOG_INCREMENT_COORD = 0x34
    SET_HTS_GRIPPER_TORQUE = 0x35
    GET_HTS_GRIPPER_TORQUE = 0x36
    GET_GRIPPER_PROTECT_CURRENT = 0x37
    INIT_GRIPPER = 0x38
    SET_GRIPPER_PROTECT_CURRENT = 0x39
    SET_ENCODER = 0x3A
    GET_ENCODER = 0x3B
    SET_ENCODERS = 0x3C
    GET_ENCODERS = 0x3D
    GET_JOINT_MIN_ANGLE = 0x4A
    GET_JOINT_MAX_ANGLE = 0x4B
    SET_JOINT_MIN = 0x4C
    SET_JOINT_MAX = 0x4D
    IS_SERVO_ENABLE = 0x50
    IS_ALL_SERVO_ENABLE = 0x51
    JOINT_BRAKE = 0x55
    RELEASE_SERVO = 0x56
    FOCUS_SERVO = 0x57
    SET_PIN_MODE = 0x60
    SET_DIGITAL_OUTPUT = 0x61
    GET_DIGITAL_INPUT = 0x62
    SET_PWM_OUTPUT = 0x64
    GET_GRIPPER_VALUE = 0x65
    SET_GRIPPER_STATE = 0x66
    SET_GRIPPER_VALUE = 0x67
    SET_GRIPPER_CALIBRATION = 0x68
    IS_GRIPPER_MOVING = 0x69
    SET_COLOR = 0x6A
    SET_TOOL_REFERENCE = 0x81
    GET_TOOL_REFERENCE = 0x82
    SET_WORLD_REFERENCE = 0x83
    GET_WORLD_REFERENCE = 0x84
    SET_REFERENCE_FRAME = 0x85
    GET_REFERENCE_FRAME = 0x86
    SET_MOVEMENT_TYPE = 0x87
    GET_MOVEMENT_TYPE = 0x88
    SET_END_TYPE = 0x89
    GET_END_TYPE = 0x8A
    SOLVE_INV_KINEMATICS = 0x8D
    SET_BASIC_OUTPUT = 0xA0
    GET_BASIC_INPUT = 0xA1
    GET_BASIC_VERSION = 0xC1
    GET_ANGLES_COORDS = 0xD5
    GET_SERVO_SPEED = 0xE1
    GET_SERVO_VOLTAGES = 0xE3
    GET_SERVO_STATUS = 0xE4
    GET_SERVO_TEMPS = 0xE5
    GET_ANGLES_PLAN = 0xF6
    GET_COORDS_PLAN = 0xF7


# Commands that only read state. Under Silence.SETS these are still answered.
QUERY_COMMANDS: Final[frozenset[int]] = frozenset(
    {
        Cmd.MODIFY_VERSION,
        Cmd.SOFTWARE_VERSION,
        Cmd.CHECK_ASYNC_OR_SYNC,
        Cmd.GET_ERROR_INFO,
        Cmd.IS_POWER_ON,
        Cmd.IS_CONTROLLER_CONNECTED,
        Cmd.GET_FRESH_MODE,
        Cmd.IS_FREE_MODE,
        Cmd.GET_ANGLES,
        Cmd.GET_COORDS,
        Cmd.IS_PAUSED,
        Cmd.IS_IN_POSITION,
        Cmd.IS_MOVING,
        Cmd.GET_HTS_GRIPPER_TORQUE,
        Cmd.GET_GRIPPER_PROTECT_CURRENT,
        Cmd.GET_ENCODER,
        Cmd.GET_ENCODERS,
        Cmd.GET_JOINT_MIN_ANGLE,
        Cmd.GET_JOINT_MAX_ANGLE,
        Cmd.IS_SERVO_ENABLE,
        Cmd.IS_ALL_SERVO_ENABLE,
        Cmd.GET_DIGITAL_INPUT,
        Cmd.GET_GRIPPER_VALUE,
        Cmd.IS_GRIPPER_MOVING,
        Cmd.GET_TOOL_REFERENCE,
        Cmd.GET_WORLD_REFERENCE,
        Cmd.GET_REFERENCE_FRAME,
        Cmd.GET_MOVEMENT_TYPE,
        Cmd.GET_END_TYPE,
        Cmd.SOLVE_INV_KINEMATICS,
        Cmd.GET_BASIC_INPUT,
        Cmd.GET_BASIC_VERSION,
        Cmd.GET_ANGLES_COORDS,
        Cmd.GET_SERVO_SPEED,
        Cmd.GET_SERVO_VOLTAGES,
        Cmd.GET_SERVO_STATUS,
        Cmd.GET_SERVO_TEMPS,
        Cmd.GET_ANGLES_PLAN,
        Cmd.GET_COORDS_PLAN,
    }
)

ACK: Final = b"\x01"


def encode_frame(cmd: int, payload: bytes = b"") -> bytes:
    """``FE FE LEN CMD payload FA`` with ``LEN = len(payload) + 2``."""
    return bytes((HEADER, HEADER, len(payload) + 2, cmd)) + payload + bytes((FOOTER,))


class FrameParser:
    """Incremental parser of ``FE FE LEN CMD DATA FA`` frames that survives line noise.

    Bytes before a header are skipped; a frame whose LEN is out of range or whose last byte is
    not the footer is rejected by dropping its first byte and scanning on, so a real frame that
    started inside the rejected one is still found.
    """

    def __init__(self, max_len: int = MAX_REQUEST_LEN) -> None:
        self._buf = bytearray()
        self._max_len = max_len
        self.skipped_bytes = 0
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Add bytes; return the complete ``(cmd, payload)`` frames now available."""
        self._buf += data
        frames: list[tuple[int, bytes]] = []
        while True:
            start = self._buf.find(b"\xfe\xfe")
            if start < 0:
                # Keep a trailing FE: it may be the first half of the next header.
                keep = 1 if self._buf[-1:] == b"\xfe" else 0
                self.skipped_bytes += len(self._buf) - keep
                del self._buf[: len(self._buf) - keep]
                return frames
            if start:
                self.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < 3:
                return frames
            length = self._buf[2]
            if not 2 <= length <= self._max_len:
                self._reject()
                continue
            total = length + 3
            if len(self._buf) < total:
                return frames
            if self._buf[total - 1] != FOOTER:
                self._reject()
                continue
            frames.append((self._buf[3], bytes(self._buf[4 : total - 1])))
            del self._buf[:total]

    def expire(self) -> list[tuple[int, bytes]]:
        """The line went idle with a partial frame buffered: it can no longer complete (a host
        writes each frame at once), so give up on it, keeping any whole frame inside it."""
        frames: list[tuple[int, bytes]] = []
        while self._buf:
            self._reject()
            frames += self.feed(b"")
        return frames

    @property
    def pending(self) -> int:
        """Bytes buffered towards an incomplete frame."""
        return len(self._buf)

    def _reject(self) -> None:
        if self._buf[:2] == b"\xfe\xfe":
            self.bad_frames += 1
        self.skipped_bytes += 1
        del self._buf[:1]


def i16(value: float) -> bytes:
    """Big-endian int16, saturated rather than wrapped (a wrapped angle would be a lie)."""
    return struct.pack(">h", max(-32768, min(32767, round(value))))


def u8(value: float) -> bytes:
    return bytes((max(0, min(255, round(value))),))


def index_of(one_based: int) -> int:
    """Joint or axis id 1–6 → index; anything else is a malformed request (dropped)."""
    if not 1 <= one_based <= 6:
        raise IndexError(f"joint/axis id {one_based} out of range")
    return one_based - 1


def read_i16s(payload: bytes, count: int, offset: int = 0) -> list[int]:
    return list(struct.unpack_from(f">{count}h", payload, offset))


def encode_angles(angles: Six) -> bytes:
    """Joint angles (degrees) as int16 degrees × 100."""
    return b"".join(i16(a * 100) for a in angles)


def encode_coords(coords: Six) -> bytes:
    """Coordinates as three int16 mm × 10 and three int16 degrees × 100."""
    return b"".join(i16(v * 10) for v in coords[:3]) + b"".join(i16(v * 100) for v in coords[3:6])


def decode_coords(payload: bytes, offset: int = 0) -> list[float]:
    raw = read_i16s(payload, 6, offset)
    return [v / 10.0 for v in raw[:3]] + [v / 100.0 for v in raw[3:]]


def decode_angles(payload: bytes, offset: int = 0) -> list[float]:
    return [v / 100.0 for v in read_i16s(payload, 6, offset)]
