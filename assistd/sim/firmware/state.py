"""The firmware's state machine: each command's effect on the arm, and the data it replies.

:class:`Firmware` is the arm (:class:`~assistd.sim.firmware.motion.Arm`) plus a handler for
every command code of docs/firmware-emulator.md; an unknown code or a malformed request gets no
reply, as on the real 280.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable

import numpy as np

from assistd.geometry.kinematics import pose_to_matrix, rotation_between_deg
from assistd.sim.firmware.config import EmulatorConfig
from assistd.sim.firmware.hooks import ArmWorldHooks
from assistd.sim.firmware.motion import ERR_NO_IK, NO_ERROR, Arm
from assistd.sim.firmware.protocol import (
    ACK,
    Cmd,
    decode_angles,
    decode_coords,
    encode_angles,
    encode_coords,
    i16,
    index_of,
    read_i16s,
    u8,
)
from assistd.sim.firmware.urdf import urdf_flange, urdf_inverse_kinematics

log = logging.getLogger(__name__)

_ENCODER_PER_DEG = 4096.0 / 360.0


class Firmware(Arm):
    """The firmware's command handlers over the arm's state. Only the emulator thread uses it."""

    def __init__(self, cfg: EmulatorConfig, hooks: ArmWorldHooks, now: float) -> None:
        super().__init__(cfg, hooks, now)
        # Settings only the commands read back (they move nothing here).
        self.free_mode = 0
        self.movement_type = 0  # send_coords without a mode byte: 0 joint, 1 linear
        self.reference_frame = 0
        self.vision_mode = 0
        self.world_reference = [0.0] * 6
        self.hts_torque = 300
        self.protect_current = 150
        self.color = (255, 255, 255)
        self._handlers: dict[int, Callable[[bytes], bytes | None]] = self._handler_table()

    # -- dispatch --------------------------------------------------------------------------

    def handle(self, cmd: int, payload: bytes) -> bytes | None:
        """Execute one command; return the reply's data bytes, or None for no reply."""
        handler = self._handlers.get(cmd)
        if handler is None:
            log.debug("firmware: unknown command 0x%02X, no reply", cmd)
            return None
        try:
            return handler(payload)
        except (struct.error, IndexError, ValueError):
            # A short or malformed payload: the real firmware drops it without a word.
            log.debug("firmware: malformed payload for 0x%02X: %s", cmd, payload.hex())
            return None

    def _handler_table(self) -> dict[int, Callable[[bytes], bytes | None]]:
        def const(value: bytes) -> Callable[[bytes], bytes | None]:
            return lambda _p: value

        def flag(get: Callable[[], int]) -> Callable[[bytes], bytes | None]:
            return lambda _p: u8(get())

        return {
            Cmd.MODIFY_VERSION: flag(lambda: self.cfg.modify_version),
            Cmd.SOFTWARE_VERSION: const(u8(self.cfg.system_version * 10)),
            Cmd.GET_BASIC_VERSION: const(u8(self.cfg.basic_version * 10)),
            Cmd.CLEAR_COMMAND_QUEUE: self._h_clear_queue,
            Cmd.CHECK_ASYNC_OR_SYNC: const(b"\x01"),
            Cmd.GET_ERROR_INFO: flag(lambda: self.error),
            Cmd.CLEAR_ERROR_INFO: self._set_to("error", NO_ERROR),
            Cmd.POWER_ON: self._h_power_on,
            Cmd.POWER_OFF: self._h_power_off,
            Cmd.IS_POWER_ON: flag(lambda: int(self.powered)),
            Cmd.RELEASE_ALL_SERVOS: self._h_release_all,
            Cmd.IS_CONTROLLER_CONNECTED: const(b"\x01"),
            Cmd.SET_FRESH_MODE: self._setter("fresh_mode"),
            Cmd.GET_FRESH_MODE: flag(lambda: self.fresh_mode),
            Cmd.SET_FREE_MODE: self._setter("free_mode"),
            Cmd.IS_FREE_MODE: flag(lambda: self.free_mode),
            Cmd.SET_VISION_MODE: self._setter("vision_mode"),
            Cmd.GET_ANGLES: lambda _p: encode_angles(self.angles),
            Cmd.SEND_ANGLE: self._h_send_angle,
            Cmd.SEND_ANGLES: self._h_send_angles,
            Cmd.GET_COORDS: self._h_get_coords,
            Cmd.SEND_COORD: self._h_send_coord,
            Cmd.SEND_COORDS: self._h_send_coords,
            # Paused even when idle: a motion sent while paused waits for resume (or stop).
            Cmd.PAUSE: self._set_to("paused", True),
            Cmd.IS_PAUSED: flag(lambda: int(self.paused)),
            Cmd.RESUME: self._set_to("paused", False),
            Cmd.STOP: self._h_stop,
            Cmd.IS_IN_POSITION: self._h_is_in_position,
            Cmd.IS_MOVING: flag(lambda: int(self.moving())),
            Cmd.JOG_ANGLE: self._h_jog_angle,
            Cmd.JOG_COORD: self._h_jog_coord,
            Cmd.JOG_INCREMENT: self._h_jog_increment,
            Cmd.JOG_INCREMENT_COORD: self._h_jog_increment_coord,
            Cmd.SET_HTS_GRIPPER_TORQUE: self._h_set_torque,
            Cmd.GET_HTS_GRIPPER_TORQUE: lambda _p: i16(self.hts_torque),
            Cmd.GET_GRIPPER_PROTECT_CURRENT: lambda _p: i16(self.protect_current),
            Cmd.INIT_GRIPPER: const(b"\x01"),
            Cmd.SET_GRIPPER_PROTECT_CURRENT: self._h_set_protect_current,
            Cmd.SET_ENCODER: self._h_set_encoder,
            Cmd.GET_ENCODER: self._h_get_encoder,
            Cmd.SET_ENCODERS: self._h_set_encoders,
            Cmd.GET_ENCODERS: lambda _p: b"".join(i16(self._encoder(a)) for a in self.angles),
            Cmd.GET_JOINT_MIN_ANGLE: lambda p: i16(self.joint_min[index_of(p[0])] * 10),
            Cmd.GET_JOINT_MAX_ANGLE: lambda p: i16(self.joint_max[index_of(p[0])] * 10),
            Cmd.SET_JOINT_MIN: self._h_set_joint_min,
            Cmd.SET_JOINT_MAX: self._h_set_joint_max,
            Cmd.IS_SERVO_ENABLE: lambda p: bytes((p[0], int(self.servo_enabled[index_of(p[0])]))),
            Cmd.IS_ALL_SERVO_ENABLE: flag(lambda: int(all(self.servo_enabled))),
            Cmd.JOINT_BRAKE: self._h_joint_brake,
            Cmd.RELEASE_SERVO: self._h_release_servo,
            Cmd.FOCUS_SERVO: self._h_focus_servo,
            Cmd.SET_PIN_MODE: const(ACK),
            Cmd.SET_DIGITAL_OUTPUT: const(ACK),
            Cmd.GET_DIGITAL_INPUT: lambda p: bytes((p[0], 0)),
            Cmd.SET_PWM_OUTPUT: const(ACK),
            Cmd.SET_BASIC_OUTPUT: const(ACK),
            Cmd.GET_BASIC_INPUT: lambda p: bytes((p[0], 0)),
            Cmd.GET_GRIPPER_VALUE: lambda _p: u8(self.gripper.value),
            Cmd.SET_GRIPPER_STATE: self._h_gripper_state,
            Cmd.SET_GRIPPER_VALUE: self._h_gripper_value,
            Cmd.SET_GRIPPER_CALIBRATION: const(ACK),
            Cmd.IS_GRIPPER_MOVING: flag(lambda: int(self.gripper_moving())),
            Cmd.SET_COLOR: self._h_set_color,
            Cmd.SET_TOOL_REFERENCE: self._h_set_tool_reference,
            Cmd.GET_TOOL_REFERENCE: lambda _p: encode_coords(self.tool_reference),
            Cmd.SET_WORLD_REFERENCE: self._h_set_world_reference,
            Cmd.GET_WORLD_REFERENCE: lambda _p: encode_coords(self.world_reference),
            Cmd.SET_REFERENCE_FRAME: self._setter("reference_frame"),
            Cmd.GET_REFERENCE_FRAME: flag(lambda: self.reference_frame),
            Cmd.SET_MOVEMENT_TYPE: self._setter("movement_type"),
            Cmd.GET_MOVEMENT_TYPE: flag(lambda: self.movement_type),
            Cmd.SET_END_TYPE: self._setter("end_type"),
            Cmd.GET_END_TYPE: flag(lambda: self.end_type),
            Cmd.SOLVE_INV_KINEMATICS: self._h_solve_ik,
            Cmd.GET_ANGLES_COORDS: self._h_angles_coords,
            Cmd.GET_SERVO_SPEED: lambda _p: b"".join(
                i16(abs(v) * _ENCODER_PER_DEG) for v in self.velocity
            ),
            Cmd.GET_SERVO_VOLTAGES: const(bytes([80] * 6)),
            Cmd.GET_SERVO_STATUS: const(bytes(6)),
            Cmd.GET_SERVO_TEMPS: const(bytes([32] * 6)),
            Cmd.GET_ANGLES_PLAN: lambda _p: encode_angles(self._tail_angles()),
            Cmd.GET_COORDS_PLAN: lambda _p: encode_coords(self._coords_of(self._tail_angles())),
        }

    def _setter(self, attr: str) -> Callable[[bytes], bytes | None]:
        def handler(payload: bytes) -> bytes:
            setattr(self, attr, payload[0])
            return ACK

        return handler

    def _set_to(self, attr: str, value: object) -> Callable[[bytes], bytes | None]:
        def handler(_p: bytes) -> bytes:
            setattr(self, attr, value)
            return ACK

        return handler

    @staticmethod
    def _encoder(angle: float) -> float:
        return 2048.0 + angle * _ENCODER_PER_DEG

    # -- handlers --------------------------------------------------------------------------

    def _h_clear_queue(self, _p: bytes) -> bytes:
        self.queue.clear()
        return ACK

    def _h_power_on(self, _p: bytes) -> bytes:
        self.powered = True
        self.servo_enabled = [True] * 6
        return ACK

    def _h_power_off(self, _p: bytes) -> bytes:
        self.powered = False
        self.servo_enabled = [False] * 6
        self._halt()
        return ACK

    def _h_release_all(self, _p: bytes) -> bytes:
        self.servo_enabled = [False] * 6
        self._halt()
        return ACK

    def _h_send_angle(self, p: bytes) -> bytes:
        joint, (raw,), speed = p[0], read_i16s(p, 1, 1), p[3]
        target = self._tail_angles()
        target[index_of(joint)] = raw / 100.0
        self._move_joints(target, speed)
        return ACK

    def _h_send_angles(self, p: bytes) -> bytes:
        self._move_joints(decode_angles(p), p[12])
        return ACK

    def _h_get_coords(self, p: bytes) -> bytes:
        # With six angles attached this is angles_to_coords: FK only, the arm does not move.
        angles = decode_angles(p) if len(p) >= 12 else list(self.angles)
        return encode_coords(self._coords_of(angles))

    def _h_send_coord(self, p: bytes) -> bytes:
        axis, (raw,), speed = p[0], read_i16s(p, 1, 1), p[3]
        coords = self._coords_of(self._tail_angles())
        coords[index_of(axis)] = raw / 10.0 if axis <= 3 else raw / 100.0
        self._move_coords(coords, speed, linear=self.movement_type == 1)
        return ACK

    def _h_send_coords(self, p: bytes) -> bytes:
        mode = p[13] if len(p) >= 14 else self.movement_type
        self._move_coords(decode_coords(p), p[12], linear=mode == 1)
        return ACK

    def _h_stop(self, _p: bytes) -> bytes:
        self._halt()
        return ACK

    def _h_is_in_position(self, p: bytes) -> bytes:
        if p[12] == 1:
            want = pose_to_matrix(decode_coords(p))
            have = urdf_flange(self.angles) @ self._end_matrix()
            dist = float(np.linalg.norm(want[:3, 3] - have[:3, 3]))
            turn = rotation_between_deg(want, have)
            ok = dist <= self.cfg.in_position_tolerance_mm and (
                turn <= self.cfg.in_position_tolerance_deg
            )
        else:
            diff = np.abs(np.asarray(decode_angles(p)) - self.angles)
            ok = bool(np.all(diff <= self.cfg.in_position_tolerance_deg))
        return u8(int(ok))

    def _h_jog_angle(self, p: bytes) -> bytes:
        joint, direction, speed = p[0], p[1], p[2]
        target = self.angles.copy()
        limit = self.joint_max if direction == 1 else self.joint_min
        target[index_of(joint)] = limit[index_of(joint)]
        self._halt()  # jogs act now, from where the arm is, whatever the fresh mode
        self._move_joints(target, speed)
        return ACK

    def _h_jog_coord(self, p: bytes) -> bytes:
        axis, direction, speed = p[0], p[1], p[2]
        coords = self._coords_of(self.angles)
        # Run far along the axis; the linear motion stops itself where IK fails (error 33).
        coords[index_of(axis)] += (500.0 if axis <= 3 else 180.0) * (1 if direction == 1 else -1)
        self._halt()
        self._move_coords(coords, speed, linear=True)
        return ACK

    def _h_jog_increment(self, p: bytes) -> bytes:
        joint, (raw,), speed = p[0], read_i16s(p, 1, 1), p[3]
        target = self.angles.copy()
        target[index_of(joint)] += raw / 100.0
        self._halt()
        self._move_joints(target, speed)
        return ACK

    def _h_jog_increment_coord(self, p: bytes) -> bytes:
        if len(p) == 1:  # jog_stop shares this code
            self._halt()
            return ACK
        axis, (raw,), speed = p[0], read_i16s(p, 1, 1), p[3]
        coords = self._coords_of(self.angles)
        coords[index_of(axis)] += raw / 10.0 if axis <= 3 else raw / 100.0
        self._halt()
        self._move_coords(coords, speed, linear=False)
        return ACK

    def _h_set_torque(self, p: bytes) -> bytes:
        self.hts_torque = read_i16s(p, 1)[0]
        return ACK

    def _h_set_protect_current(self, p: bytes) -> bytes:
        self.protect_current = read_i16s(p, 1)[0]
        return ACK

    def _h_set_encoder(self, p: bytes) -> bytes:
        joint, (raw,), speed = p[0], read_i16s(p, 1, 1), p[3]
        target = self._tail_angles()
        target[index_of(joint)] = (raw - 2048.0) / _ENCODER_PER_DEG
        self._move_joints(target, speed)
        return ACK

    def _h_get_encoder(self, p: bytes) -> bytes:
        return i16(self._encoder(self.angles[index_of(p[0])]))

    def _h_set_encoders(self, p: bytes) -> bytes:
        raw = read_i16s(p, 6)
        self._move_joints([(v - 2048.0) / _ENCODER_PER_DEG for v in raw], p[12])
        return ACK

    def _h_set_joint_min(self, p: bytes) -> bytes:
        self.joint_min[index_of(p[0])] = read_i16s(p, 1, 1)[0] / 10.0
        return ACK

    def _h_set_joint_max(self, p: bytes) -> bytes:
        self.joint_max[index_of(p[0])] = read_i16s(p, 1, 1)[0] / 10.0
        return ACK

    def _h_joint_brake(self, _p: bytes) -> bytes:
        self._halt()
        return ACK

    def _h_release_servo(self, p: bytes) -> bytes:
        self.servo_enabled[index_of(p[0])] = False
        self._halt()
        return ACK

    def _h_focus_servo(self, p: bytes) -> bytes:
        if p[0] == 0:
            self.servo_enabled = [True] * 6
        else:
            self.servo_enabled[index_of(p[0])] = True
        return ACK

    def _h_gripper_state(self, p: bytes) -> bytes:
        flag_, speed = p[0], p[1]
        if flag_ == 254:
            self._release_gripper()
        elif flag_ in (0, 1):
            self._set_gripper(100.0 if flag_ == 0 else 0.0, speed)
        return ACK

    def _h_gripper_value(self, p: bytes) -> bytes:
        self._set_gripper(float(p[0]), p[1])
        return ACK

    def _h_set_color(self, p: bytes) -> bytes:
        self.color = (p[0], p[1], p[2])
        return ACK

    def _h_set_tool_reference(self, p: bytes) -> bytes:
        self.tool_reference = decode_coords(p)
        return ACK

    def _h_set_world_reference(self, p: bytes) -> bytes:
        self.world_reference = decode_coords(p)
        return ACK

    def _h_solve_ik(self, p: bytes) -> bytes:
        coords, seed = decode_coords(p), decode_angles(p, 12)
        q = urdf_inverse_kinematics(self._flange_target(coords), seed, *self._limits())
        if q is None:
            self.error = ERR_NO_IK
            q = np.asarray(seed)
        return encode_angles(q)

    def _h_angles_coords(self, _p: bytes) -> bytes:
        angles = encode_angles(self.angles)
        return angles + encode_coords(self._coords_of(self.angles))
