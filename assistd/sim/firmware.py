"""An emulator of the myCobot 280 firmware that speaks the real serial protocol on a pty.

It is the stand-in for the arm in every test of the executor: the real ``pymycobot.MyCobot280``
opens :attr:`MyCobot280Emulator.port` (a pseudo-terminal slave such as ``/dev/pts/7``) exactly
as it opens ``/dev/ttyTHS1`` on the JetCobot, so the code under test cannot tell the difference
short of timing. Usage::

    with MyCobot280Emulator() as emu:
        mc = MyCobot280(emu.port, 1000000)
        mc.send_angles([0, -45, -45, 0, 0, 0], 50)

Wire format (what pymycobot 4.0.7 sends and parses, read from its ``common.py``)
------------------------------------------------------------------------------
Host → firmware: ``FE FE LEN CMD DATA… FA`` with ``LEN = len(DATA) + 2``. Multi-byte values are
int16 big-endian; angles are degrees × 100, positions millimetres × 10, speeds one byte 1–100.
Firmware → host: the same frame shape. ``MyCobot280`` waits for a reply to *every* command, not
only to getters: it writes, reads until one whole frame arrives or 0.5 s pass, and accepts the
frame only if its CMD byte equals the command sent; otherwise it flushes its input and writes the
command again, three times in all, then returns -1. So the firmware must answer set commands too,
and it does: ``FE FE 03 CMD 01 FA`` ("1: completed" in Elephant's MyCobot280 docs). A reply must
carry at least one data byte (pymycobot raises ``struct.error`` on an empty one) and LEN ≤ 30
(longer frames are discarded by its reader). Replies are written in one ``write`` so pymycobot's
byte-at-a-time reader never sees a header stall.

Commands implemented (code: request data → reply data; "ack" = ``[01]``)
-------------------------------------------------------------------------
======  ===========================  ==========================================================
code    pymycobot call               request → reply
======  ===========================  ==========================================================
0x01    get_modify_version           – → [u8]
0x02    get_system_version           – → [u8 version×10]  (pymycobot divides by 10)
0x05    clear_queue                  – → ack (drops queued motions)
0x06    check_async_or_sync          – → [1]
0x07    get_error_information        – → [u8] 0, 1–6 joint limit, 32 no IK solution,
                                           33 linear move has no adjacent solution
0x08    clear_error_information      – → ack
0x10    power_on / 0x11 power_off    – → ack
0x12    is_power_on                  – → [0|1]
0x13    release_all_servos           [mode] → ack (joints go limp; motion stops)
0x14    is_controller_connected      – → [1]
0x16    set_fresh_mode               [mode] → ack;   0x17 get_fresh_mode → [mode]
0x1A    set_free_mode                [flag] → ack;   0x1B is_free_mode → [flag]
0x1D    set_vision_mode              [flag] → ack
0x20    get_angles                   – → 6 × i16 deg×100
0x21    send_angle                   [id, i16 deg×100, speed] → ack
0x22    send_angles                  6 × i16, speed → ack
0x23    get_coords                   – → 3 × i16 mm×10 + 3 × i16 deg×100
        angles_to_coords             6 × i16 deg×100 → the same layout (FK, no motion)
0x24    send_coord                   [id, i16, speed] → ack (id 1–3 mm×10, 4–6 deg×100)
0x25    send_coords                  6 × i16, speed[, mode 0 joint | 1 linear] → ack
0x26    pause / 0x28 resume          – → ack;        0x27 is_paused → [0|1]
0x29    stop                         – → ack (halts, clears the queue and the pause)
0x2A    is_in_position               6 × i16, id (0 angles, 1 coords) → [0|1]
0x2B    is_moving                    – → [0|1]
0x30    jog_angle                    [joint, dir, speed] → ack (runs to the joint limit)
0x32    jog_coord                    [axis, dir, speed] → ack (linear, until IK fails)
0x33    jog_increment(_angle)        [joint, i16 deg×100, speed] → ack
0x34    jog_increment_coord          [axis, i16, speed] → ack; a 1-byte request is jog_stop
0x35    set_HTS_gripper_torque       i16 → ack;  0x36 get_HTS_gripper_torque → i16
0x37    get_gripper_protect_current  – → i16;    0x39 set_gripper_protect_current i16 → ack
0x38    init_gripper                 – → [1]
0x3A    set_encoder                  [joint, i16 enc, speed] → ack;  0x3B get_encoder → i16
0x3C    set_encoders                 6 × i16, speed → ack;           0x3D get_encoders → 6 × i16
0x4A    get_joint_min_angle          [joint] → i16 deg×10;  0x4B get_joint_max_angle likewise
0x4C    set_joint_min                [joint, i16 deg×10] → ack;  0x4D set_joint_max likewise
0x50    is_servo_enable              [joint] → [joint, 0|1]
0x51    is_all_servo_enable          – → [0|1]
0x55    joint_brake                  [joint] → ack (stops motion)
0x56    release_servo                [joint[, mode]] → ack;  0x57 focus_servo [joint | 0 = all]
0x60    set_pin_mode, 0x61 set_digital_output, 0x64 set_pwm_output, 0xA0 set_basic_output → ack
0x62    get_digital_input            [pin] → [pin, 0];  0xA1 get_basic_input likewise
0x65    get_gripper_value            [type] → [u8 0–100] (0 closed, 100 open)
0x66    set_gripper_state            [flag 0 open | 1 close | 254 release, speed, …] → ack
0x67    set_gripper_value            [value, speed, …] → ack
0x68    set_gripper_calibration      – → ack
0x69    is_gripper_moving            – → [0|1]
0x6A    set_color                    [r, g, b] → ack
0x81    set_tool_reference           6 × i16 → ack;  0x82 get_tool_reference → 6 × i16
0x83    set_world_reference          6 × i16 → ack;  0x84 get_world_reference → 6 × i16
0x85    set_reference_frame, 0x87 set_movement_type, 0x89 set_end_type [v] → ack;
        0x86 / 0x88 / 0x8A the matching getters → [v]
0x8D    solve_inv_kinematics         6 × i16 coords + 6 × i16 seed angles → 6 × i16 angles
0xC1    get_basic_version            – → [u8 version×10]
0xD5    get_angles_coords            – → 6 × i16 angles + 6 × i16 coords
0xE1    get_servo_speeds             – → 6 × i16 (steps/s, from the joint velocity)
0xE3    get_servo_voltages           – → 6 × u8 volts×10;  0xE5 get_servo_temps → 6 × u8 °C
0xE4    get_servo_status             – → 6 × u8 0 (pymycobot then calls the deprecated
                                           ``locale.getdefaultlocale``, a DeprecationWarning)
0xF6    get_angles_plan              – → 6 × i16 (final queued target);  0xF7 get_coords_plan
======  ===========================  ==========================================================

Any other code gets no reply (pymycobot returns -1 after its three 0.5 s tries), which is also
what an old firmware does with a command it does not know.

Model
-----
*Motion.* Constant joint velocity, all joints arriving together: a move of Δ degrees (the
largest joint change) at speed ``s`` lasts ``Δ / (max_joint_speed_dps × s / 100)``; with the
default 160 °/s a 90° move at speed 50 takes 1.125 s. ``send_coords`` mode 1 moves the flange
on a straight line (position lerp, rotation slerp) at ``max_linear_speed_mm_s × s / 100``,
solving IK on every tick and stopping with error 33 if the line leaves the reachable set; as
on the real 280 (pymycobot issue #124) linear mode is honoured only in fresh mode 0, and a
missing mode byte means the movement type set by 0x87. Fresh mode 0 (the default here) queues
motion commands; fresh mode 1 replaces the running motion. ``pause`` freezes progress,
``resume`` continues it, ``stop`` halts and clears the queue. While paused ``is_moving`` is 0
(the joints stand still) and ``is_paused`` is 1. Power off or released servos stop motion;
a motion command re-locks released servos (the real arm stiffens when commanded) but is
ignored while the power is off.

*Kinematics.* The emulated arm's kinematics are the vendor's model, not the controller's: the
flange pose of the joint angles (``get_coords``, ``is_in_position``, the TCP the world hooks
see, the start of a straight line) is the forward kinematics of Elephant Robotics' URDF of the
280 JN (``assistd/data/urdf/mycobot_280_jn.urdf``) evaluated by ikpy, with its two wrist
offsets set to the firmware's d4 and d5 below (the published URDF has 64.62 and 73.18 mm) and
its root moved up 25.34 mm to the firmware's base frame; URDF joint *i* is ``radians(angle_i)``
(``tests/test_urdf_kinematics.py`` derives the mapping and measures the agreement). Joint angles
for coordinates (``send_coords``, every step of a straight line, ``solve_inv_kinematics``)
come from :func:`urdf_inverse_kinematics`, a numerical IK of that same chain (scipy least
squares). So a wrong length, sign or zero in :mod:`assistd.geometry.kinematics` (re-exported
here, unused by the arm) shows: the controller's plan would not be where this arm goes. The
standard DH table of the myCobot 280 (Elephant Robotics) that the firmware uses::

    joint   d (mm)   a (mm)   alpha    theta offset
    1       131.22   0        +pi/2    0
    2       0        -110.4   0        -pi/2
    3       0        -96.0    0        0
    4       63.4     0        +pi/2    -pi/2
    5       75.05    0        -pi/2    +pi/2
    6       45.6     0        0        0

which puts the flange at (45.6, -63.4, 412.67) mm, (rx, ry, rz) = (-90, 0, -90)° at zero angles
(412.67 mm is the z limit pymycobot itself enforces). Coordinates are the flange pose in the
base frame, orientation as fixed-axis XYZ Euler angles (R = Rz(rz)·Ry(ry)·Rx(rx)), unless end
type 1 is set, in which case the tool reference (0x81) is applied. IK solves for the URDF
flange within 0.5 mm and 0.1° of the target, inside the joint limits, from the current angles
and, unless that lands near them, from a table start in each of the arm's eight branches
(shoulder, elbow, wrist); the solution closest to the current angles wins (about 1 ms for a
nearby target, 10–20 ms for a far one). A target without a solution is ignored and sets
error 32, as the real firmware does. The world reference (0x83) is stored and echoed only.

``is_in_position`` accepts 1° per joint (angles) or 2 mm and 1° (coords); both in
:class:`EmulatorConfig`.

*Gripper.* Value 0 (closed) … 100 (open), proportional to the jaw opening (``gripper_max_width_mm``
at 100). Closing calls :meth:`ArmWorldHooks.on_gripper_close` with the gripper pose; if it
returns an object width the jaws stop at that width and :meth:`get_gripper_value` reports it
(about 50 for a 30 mm block with the default 60 mm stroke) instead of 0 for closing on nothing.
Opening calls :meth:`ArmWorldHooks.on_gripper_open`. A full stroke at speed 100 takes
``gripper_full_stroke_s``, proportionally longer at lower speeds.

*Clock.* Motion advances with ``clock()`` (``time.monotonic`` unless injected), so an
accelerated or stepped clock runs the arm faster than real time. Fault delays and the tick
period are real time, because the host's timeouts are.

Faults
------
:class:`FirmwareFaults` can be given to the constructor and swapped at run time through
:attr:`MyCobot280Emulator.faults`: ``silence=Silence.SETS`` executes set commands but never
acknowledges them (getters still answer: pymycobot then returns -1 from every set call after
about 1.5 s, having sent the command three times); ``silence=Silence.ALL`` is a hung firmware
that neither executes nor answers anything (motion already running continues);
``reply_delay_s`` delays every reply. :meth:`MyCobot280Emulator.disconnect` closes the pty
master, so the host's port hangs up as if the USB cable were pulled. What pymycobot 4.0.7 then
does (measured, see the tests): a reply up to ~1.5 s late is still accepted, because its second
or third try reads the first try's late answer (so a stale reply can also reach a later call);
beyond that it returns -1. After a disconnect, a call already waiting for its reply raises
``serial.SerialException``, and every later call raises ``termios.error`` (EIO) from the
``tcflush`` in ``reset_input_buffer``: neither is an ``OSError``, and neither returns -1.

Readings no 280 gives: ``angles_reading``, ``coords_reading`` and ``gripper_reading`` are sent
in place of the true reading (the first ``bad_readings`` times, or always), e.g. a joint at
327.67° (int16 0x7FFF, a garbled frame) or a gripper at 208.

Importing pymycobot 4.0.7 on Python ≥ 3.11 emits a DeprecationWarning (its ``myagvpro`` module
calls ``locale.getdefaultlocale()`` at import time); a warnings-as-errors test run must filter it.

Diagnostics: :meth:`MyCobot280Emulator.received` lists every well-formed frame received (for
tests of command sequences), :meth:`MyCobot280Emulator.snapshot` the arm's state.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import heapq
import io
import logging
import math
import os
import select
import struct
import threading
import time
import tty
import warnings
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol, TypeAlias

import numpy as np
from numpy.typing import NDArray

from assistd.errors import ConfigError

# Re-exported for the tests and tools that import them from here. The emulated arm's motion
# uses none of the controller's FK or IK: it places and solves its arm with the URDF below
# (urdf_flange, urdf_inverse_kinematics). What it still shares are the wire conventions
# (pose_to_matrix / matrix_to_pose, the firmware's XYZ Euler angles) and the stick figure it
# reports for drawing (joint_origins).
from assistd.geometry.kinematics import (
    DH_A_MM,
    DH_ALPHA_RAD,
    DH_D_MM,
    DH_THETA_OFFSET_RAD,
    JOINT_MAX_DEG,
    JOINT_MIN_DEG,
    forward_kinematics,
    inverse_kinematics,
    joint_origins,
    matrix_to_pose,
    pose_to_matrix,
)
from assistd.package_data import data_dir

__all__ = [
    "DH_ALPHA_RAD",
    "DH_A_MM",
    "DH_D_MM",
    "DH_THETA_OFFSET_RAD",
    "JOINT_MAX_DEG",
    "JOINT_MIN_DEG",
    "ArmSnapshot",
    "ArmWorldHooks",
    "Cmd",
    "EmulatorConfig",
    "FirmwareFaults",
    "FrameParser",
    "MyCobot280Emulator",
    "NullWorldHooks",
    "Pose",
    "ReceivedFrame",
    "Silence",
    "encode_frame",
    "forward_kinematics",
    "inverse_kinematics",
    "joint_origins",
    "matrix_to_pose",
    "pose_to_matrix",
    "urdf_flange",
    "urdf_inverse_kinematics",
]

log = logging.getLogger(__name__)

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]
# Six joint angles or six coordinates, as a list (the wire) or an array (the model).
Six: TypeAlias = "Sequence[float] | NDArray[np.float64]"

# The vendor's URDF (see *Kinematics* above): where its root lies below the firmware's base
# frame, and the two joint origins set to the firmware's DH lengths (xyz index, metres).
URDF_BASE_OFFSET_MM: Final = 25.34
_FIRMWARE_WRIST_M: Final = {"joint5_to_joint4": (2, 0.0634), "joint6_to_joint5": (1, -0.07505)}


@functools.cache
def _urdf_chain() -> Any:
    """The 280 JN's URDF as an ikpy chain, with the firmware's wrist offsets (loaded once)."""
    try:
        from ikpy.chain import Chain  # type: ignore[import-untyped]
    except ImportError:
        raise ConfigError(
            "the firmware emulator (arm.kind = \"sim\") needs ikpy: pip install 'assistd[sim]'"
        ) from None

    tree = ET.parse(data_dir("urdf") / "mycobot_280_jn.urdf")
    for joint in tree.getroot().iter("joint"):
        fix = _FIRMWARE_WRIST_M.get(joint.get("name", ""))
        origin = joint.find("origin")
        if fix is not None and origin is not None:
            xyz = [float(v) for v in origin.get("xyz", "").split()]
            xyz[fix[0]] = fix[1]
            origin.set("xyz", " ".join(repr(v) for v in xyz))
    urdf = io.BytesIO()
    tree.write(urdf)
    urdf.seek(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ikpy warns about the fixed root link it adds
        return Chain.from_urdf_file(
            urdf, base_elements=["joint1"], active_links_mask=[False] + [True] * 6
        )


def urdf_flange(angles_deg: Six) -> Mat:
    """The flange in the firmware's base frame (4×4, mm) by the vendor's URDF."""
    q = [0.0, *(math.radians(float(a)) for a in angles_deg)]
    t: Mat = np.array(_urdf_chain().forward_kinematics(q), dtype=np.float64)
    t[:3, 3] *= 1000.0
    t[2, 3] -= URDF_BASE_OFFSET_MM
    return t


def _urdf_frames(angles_deg: Six) -> NDArray[np.float64]:
    """The root, then each joint's child link (its z axis the joint's axis), then the flange:
    ``(7, 4, 4)`` in the firmware's base frame (mm) by the vendor's URDF; the last is
    :func:`urdf_flange`."""
    q = [0.0, *(math.radians(float(a)) for a in angles_deg)]
    frames = np.array(_urdf_chain().forward_kinematics(q, full_kinematics=True), np.float64)
    frames[:, :3, 3] *= 1000.0
    frames[:, 2, 3] -= URDF_BASE_OFFSET_MM
    return frames


# IK of the URDF chain (see *Kinematics* above). A solution must put urdf_flange within these
# of the target.
_IK_TOLERANCE_MM: Final = 0.5
_IK_TOLERANCE_DEG: Final = 0.1
# The orientation residual is this many mm times R − R_target (whose norm is about √2 times the
# angle between them): 0.1° then weighs about as much as 0.5 mm.
_IK_ROTATION_MM: Final = 200.0
# A solution from the seed this close to it (largest joint change) is taken as it is.
_IK_LOCAL_DEG: Final = 30.0
# Evaluations per solve: from the seed (the nearby solutions of a straight line or a short move
# converge in about 5), and from a table start.
_IK_SEED_NFEV: Final = 12
_IK_TABLE_NFEV: Final = 20
# A solve that ran out of evaluations this close (residual norm, mm) goes on with this many.
_IK_FINISH_MM: Final = 5.0
_IK_FINISH_NFEV: Final = 50
# Unbounded solutions at most this far outside a joint's limits are solved again bounded.
_IK_CLIP_DEG: Final = 3.0
_IK_TABLE_SIZE: Final = 4096


class _PoseError:
    """The flange's pose error at joint angles (deg) as least-squares residuals (mm: position,
    then the weighted rotation-matrix difference) with their Jacobian; one URDF FK per point."""

    def __init__(self, target: Mat) -> None:
        self.p = np.array(target[:3, 3], dtype=np.float64)
        self.r = np.array(target[:3, :3], dtype=np.float64)
        self._key = b""
        self._frames = np.empty((7, 4, 4))

    def _at(self, q: Vec) -> NDArray[np.float64]:
        key = q.tobytes()
        if key != self._key:
            self._frames, self._key = _urdf_frames(q), key
        return self._frames

    def residual(self, q: Vec) -> Vec:
        flange = self._at(q)[-1]
        turn = _IK_ROTATION_MM * (flange[:3, :3] - self.r)
        return np.concatenate([flange[:3, 3] - self.p, turn.ravel()])

    def jacobian(self, q: Vec) -> Mat:
        frames = self._at(q)
        flange = frames[-1]
        axes, origins = frames[1:7, :3, 2], frames[1:7, :3, 3]
        skew = np.zeros((6, 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = axes[:, 2], -axes[:, 1], axes[:, 0]
        # Joint i turning by dθ about its axis ω_i through o_i moves the flange by
        # ω_i × (p − o_i) dθ and turns it by [ω_i]× R dθ.
        jac = np.empty((12, 6))
        jac[:3] = np.einsum("ijk,ik->ji", skew, flange[:3, 3] - origins)
        jac[3:] = _IK_ROTATION_MM * (skew @ flange[:3, :3]).reshape(6, 9).T
        return jac * (math.pi / 180.0)

    def solve(self, start: Vec, low: Vec, high: Vec, max_nfev: int) -> Vec | None:
        """Least squares from ``start``: angles within the limits that reach the target, or None.

        Levenberg–Marquardt first (unbounded: several times cheaper per iteration than scipy's
        bounded solver, and most solutions lie well inside the limits). Its solution is turned
        by whole turns into the limits where it can be; one just outside them is solved again
        with the limits as bounds from where they clip it; one far outside is another branch.
        """
        from scipy.optimize import least_squares  # type: ignore[import-untyped]

        tol = {"xtol": 1e-12, "ftol": 1e-12, "gtol": 1e-12}
        x0 = np.clip(start, low, high)
        fit = least_squares(
            self.residual, x0, jac=self.jacobian, method="lm", max_nfev=max_nfev, **tol
        )
        if fit.status == 0 and float(np.linalg.norm(fit.fun)) < _IK_FINISH_MM:
            # Out of evaluations close to a solution (slow near a singularity): finish it.
            fit = least_squares(
                self.residual,
                fit.x,
                jac=self.jacobian,
                method="lm",
                max_nfev=_IK_FINISH_NFEV,
                **tol,
            )
        q = np.asarray(fit.x, dtype=np.float64)
        q = q - 360.0 * np.round((q - 0.5 * (low + high)) / 360.0)
        outside = float(np.max(np.maximum(low - q, q - high)))
        if outside > 0.0:
            if not fit.success or outside > _IK_CLIP_DEG:
                return None
            fit = least_squares(
                self.residual,
                np.clip(q, low, high),
                jac=self.jacobian,
                bounds=(low, high),
                method="trf",
                max_nfev=max_nfev,
                **tol,
            )
            q = np.clip(np.asarray(fit.x, dtype=np.float64), low, high)
        return q if self.reached_by(q) else None

    def reached_by(self, q: Vec) -> bool:
        from scipy.spatial.transform import Rotation  # type: ignore[import-untyped]

        flange = urdf_flange(q)
        if float(np.linalg.norm(flange[:3, 3] - self.p)) > _IK_TOLERANCE_MM:
            return False
        turn = float(Rotation.from_matrix(self.r.T @ flange[:3, :3]).magnitude())
        return math.degrees(turn) <= _IK_TOLERANCE_DEG


@functools.cache
def _ik_table() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int_]]:
    """Starting points for targets far from the seed: random configurations within the default
    limits, their flanges, and which of the eight branches each is in: the wrist's (joint 5's
    origin's) side of the plane through joint 1's and joint 2's axes, the elbow's side of
    straight (joint 3 at 0), and the wrist's side of its singularity (joint 5 at −90, where
    joints 4 and 6 align). Built once (about 0.2 s)."""
    angles = np.random.default_rng(280).uniform(
        JOINT_MIN_DEG, JOINT_MAX_DEG, size=(_IK_TABLE_SIZE, 6)
    )
    frames = np.stack([_urdf_frames(q) for q in angles])
    normal = np.cross(frames[:, 1, :3, 2], frames[:, 2, :3, 2])
    wrist = frames[:, 5, :3, 3] - frames[:, 1, :3, 3]
    shoulder = np.einsum("ij,ij->i", normal, wrist) >= 0.0
    branch = 4 * shoulder + 2 * (angles[:, 2] >= 0.0) + (angles[:, 4] >= -90.0)
    return angles, frames[:, -1], branch.astype(np.int_)


def urdf_inverse_kinematics(
    target: Mat,
    seed_deg: Six,
    joint_min: Six = JOINT_MIN_DEG,
    joint_max: Six = JOINT_MAX_DEG,
) -> Vec | None:
    """Joint angles (deg) within the limits that put the URDF's flange (:func:`urdf_flange`)
    at ``target`` (4×4, mm) to within 0.5 mm and 0.1°, the nearest found to ``seed_deg``;
    None where none is found (unreachable, or reachable only outside the limits).

    Least squares from the seed first: a solution near it (each step of a straight line, a
    short move) is the answer. Otherwise also from the configuration of each of the eight
    branches whose flange is nearest the target in a table (:func:`_ik_table`); of all the
    solutions, the one nearest the seed (sum of squared joint changes) wins. About 1 ms near
    the seed, 10–20 ms from far away.
    """
    low = np.asarray(joint_min, dtype=np.float64)
    high = np.asarray(joint_max, dtype=np.float64)
    if np.any(low > high):
        return None
    high = np.maximum(high, low + 1e-9)  # least_squares wants each lower bound below its upper
    seed = np.asarray(seed_deg, dtype=np.float64)
    error = _PoseError(target)
    first = error.solve(seed, low, high, _IK_SEED_NFEV)
    if first is not None and float(np.max(np.abs(first - seed))) <= _IK_LOCAL_DEG:
        return first
    found = [] if first is None else [first]
    angles, flanges, branch = _ik_table()
    gap = np.linalg.norm(flanges[:, :3, 3] - error.p, axis=1) + _IK_ROTATION_MM * np.linalg.norm(
        flanges[:, :3, :3] - error.r, axis=(1, 2)
    )
    order = np.argsort(gap)
    _, nearest = np.unique(branch[order], return_index=True)  # first in order of each branch
    for i in order[nearest]:
        q = error.solve(angles[i], low, high, _IK_TABLE_NFEV)
        if q is not None:
            found.append(q)
    if not found:
        return None
    return min(found, key=lambda q: float(np.sum((q - seed) ** 2)))


# ---------------------------------------------------------------------------------------------
# Protocol
# ---------------------------------------------------------------------------------------------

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


def _i16(value: float) -> bytes:
    """Big-endian int16, saturated rather than wrapped (a wrapped angle would be a lie)."""
    return struct.pack(">h", max(-32768, min(32767, round(value))))


def _u8(value: float) -> bytes:
    return bytes((max(0, min(255, round(value))),))


def _idx(one_based: int) -> int:
    """Joint or axis id 1–6 → index; anything else is a malformed request (dropped)."""
    if not 1 <= one_based <= 6:
        raise IndexError(f"joint/axis id {one_based} out of range")
    return one_based - 1


def _read_i16s(payload: bytes, count: int, offset: int = 0) -> list[int]:
    return list(struct.unpack_from(f">{count}h", payload, offset))


def _rotation_angle(r_a: Mat, r_b: Mat) -> float:
    """Angle (rad) of the rotation taking ``r_a`` to ``r_b``."""
    c = (float(np.trace(r_a.T @ r_b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def _quat(r: Mat) -> Vec:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / float(np.linalg.norm(q))


def _quat_to_matrix(q: Vec) -> Mat:
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _interpolate(a: Mat, b: Mat, s: float) -> Mat:
    """Straight-line position, shortest-arc (slerp) rotation between two transforms."""
    qa, qb = _quat(a[:3, :3]), _quat(b[:3, :3])
    dot = float(np.dot(qa, qb))
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + s * (qb - qa)
    else:
        omega = math.acos(dot)
        q = (math.sin((1 - s) * omega) * qa + math.sin(s * omega) * qb) / math.sin(omega)
    out = np.eye(4)
    out[:3, :3] = _quat_to_matrix(q / float(np.linalg.norm(q)))
    out[:3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
    return out


# ---------------------------------------------------------------------------------------------
# World binding
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose in the robot base frame: millimetres and fixed-axis XYZ Euler degrees."""

    x: float
    y: float
    z: float
    rx: float
    ry: float
    rz: float

    @classmethod
    def from_matrix(cls, t: Mat) -> Pose:
        return cls(*matrix_to_pose(t))

    def matrix(self) -> Mat:
        return pose_to_matrix(self.as_list())

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z, self.rx, self.ry, self.rz]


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


# ---------------------------------------------------------------------------------------------
# Configuration and faults
# ---------------------------------------------------------------------------------------------


class Silence(enum.Enum):
    """Which commands a silent firmware leaves unanswered."""

    NONE = "none"
    SETS = "sets"  # set commands run but are never acknowledged; getters still answer
    ALL = "all"  # hung: nothing is executed, nothing is answered


@dataclass(frozen=True, slots=True)
class FirmwareFaults:
    """Injected misbehaviour; swap the whole object at run time through ``emulator.faults``."""

    silence: Silence = Silence.NONE
    reply_delay_s: float = 0.0  # every reply is written this late (real seconds)
    # Readings no 280 gives (a garbled frame, a confused firmware), sent instead of the truth:
    angles_reading: tuple[float, ...] | None = None  # get_angles, degrees (int16 on the wire)
    coords_reading: tuple[float, ...] | None = None  # get_coords, flange mm and degrees
    gripper_reading: int | None = None  # get_gripper_value (one byte on the wire: 0–255)
    bad_readings: int | None = None  # how many such replies before the truth again; None: all


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Physical and firmware parameters; the defaults are those of a myCobot 280 M5/JN."""

    initial_angles: tuple[float, float, float, float, float, float] = (0.0,) * 6
    powered: bool = True
    fresh_mode: int = 0  # 0: motion commands queue; 1: the latest replaces the running one
    max_joint_speed_dps: float = 160.0  # joint speed at speed 100
    max_linear_speed_mm_s: float = 200.0  # linear (mode 1) speed at speed 100
    in_position_tolerance_deg: float = 1.0  # is_in_position, angles (per joint)
    in_position_tolerance_mm: float = 2.0  # is_in_position, coords (position)
    gripper_initial_value: float = 100.0
    gripper_max_width_mm: float = 60.0  # jaw opening at value 100
    gripper_full_stroke_s: float = 0.6  # 0 → 100 at speed 100
    # Fingertip centre in the flange frame (mm): an approximation of the adaptive gripper.
    gripper_tcp_offset_mm: tuple[float, float, float] = (0.0, 0.0, 100.0)
    system_version: float = 7.2
    basic_version: float = 1.1
    modify_version: int = 1
    tick_s: float = 0.01  # real seconds between motion updates
    max_queue: int = 100


# ---------------------------------------------------------------------------------------------
# Arm model (no I/O; runs on the emulator thread only)
# ---------------------------------------------------------------------------------------------


@dataclass
class _JointMotion:
    start: Vec
    target: Vec
    duration: float
    elapsed: float = 0.0

    def at(self, s: float) -> Vec:
        return self.start + (self.target - self.start) * s


@dataclass
class _LinearMotion:
    start: Mat  # flange
    target: Mat
    target_angles: Vec  # IK of the target, for planning what follows
    duration: float
    steps: int  # IK solves over the whole line: one per 2 mm or 2 degrees
    elapsed: float = 0.0
    done: float = 0.0  # fraction of the line already followed


_Motion: TypeAlias = "_JointMotion | _LinearMotion"

_NO_ERROR = 0
_ERR_NO_IK = 32
_ERR_NO_ADJACENT = 33
# A linear move whose IK solution jumps this far between two steps has left its branch.
_MAX_LINEAR_STEP_DEG = 20.0
_ENCODER_PER_DEG = 4096.0 / 360.0


@dataclass
class _Gripper:
    value: float
    target: float
    rate: float = 100.0  # units per second
    held_width_mm: float | None = None
    enabled: bool = True


class _ArmModel:
    """The firmware's state and its command handlers. Only the emulator thread touches it."""

    def __init__(self, cfg: EmulatorConfig, hooks: ArmWorldHooks, now: float) -> None:
        _urdf_chain()  # load the arm model (about a second) before any command waits on it
        _ik_table()
        self.cfg = cfg
        self.hooks = hooks
        self.now = now
        self.angles = np.array(cfg.initial_angles, dtype=np.float64)
        self.velocity = np.zeros(6)
        self.joint_min = np.array(JOINT_MIN_DEG)
        self.joint_max = np.array(JOINT_MAX_DEG)
        self.powered = cfg.powered
        self.servo_enabled = [cfg.powered] * 6
        self.free_mode = 0
        self.fresh_mode = cfg.fresh_mode
        self.movement_type = 0
        self.end_type = 0
        self.reference_frame = 0
        self.vision_mode = 0
        self.tool_reference = [0.0] * 6
        self.world_reference = [0.0] * 6
        self.paused = False
        self.error = _NO_ERROR
        self.motion: _Motion | None = None
        self.queue: deque[_Motion] = deque()
        self.gripper = _Gripper(cfg.gripper_initial_value, cfg.gripper_initial_value)
        self.hts_torque = 300
        self.protect_current = 150
        self.color = (255, 255, 255)
        self._was_moving = False
        self._handlers: dict[int, Callable[[bytes], bytes | None]] = self._handler_table()

    # -- time ------------------------------------------------------------------------------

    def advance(self, now: float) -> None:
        """Run motion and the gripper forward to ``now`` (the emulator clock)."""
        dt = max(0.0, now - self.now)
        self.now = max(self.now, now)
        before = self.angles.copy()
        self._advance_motion(dt)
        self._advance_gripper(dt)
        if dt > 0:
            self.velocity = (self.angles - before) / dt

    def _advance_motion(self, dt: float) -> None:
        # Zero-duration motions complete even when no time passed (a frozen test clock).
        remaining = dt
        while self.motion is not None and not self.paused:
            m = self.motion
            step = max(0.0, min(remaining, m.duration - m.elapsed))
            m.elapsed += step
            remaining -= step
            s = 1.0 if m.duration <= 0 else min(1.0, m.elapsed / m.duration)
            if isinstance(m, _JointMotion):
                self.angles = m.at(s)
            elif not self._follow_line(m, s):
                return
            if s < 1.0:
                return
            self.motion = self.queue.popleft() if self.queue else None

    def _follow_line(self, m: _LinearMotion, s: float) -> bool:
        """Track the line from ``m.done`` to ``s`` in steps short enough that each IK solution
        is adjacent to the last, however far one clock jump goes; False if the line broke."""
        steps = max(1, math.ceil((s - m.done) * m.steps))
        start = m.done
        for k in range(1, steps + 1):
            at = start + (s - start) * k / steps
            q = urdf_inverse_kinematics(
                _interpolate(m.start, m.target, at), self.angles, *self._limits()
            )
            if q is None or float(np.max(np.abs(q - self.angles))) > _MAX_LINEAR_STEP_DEG:
                self.error = _ERR_NO_ADJACENT
                self._halt()
                return False
            self.angles, m.done = q, at
        return True

    def _advance_gripper(self, dt: float) -> None:
        g = self.gripper
        if not g.enabled:
            return
        goal = self._gripper_goal()
        step = g.rate * dt
        g.value = (
            goal if abs(goal - g.value) <= step else g.value + math.copysign(step, goal - g.value)
        )

    def _gripper_goal(self) -> float:
        g = self.gripper
        if g.held_width_mm is not None:
            return max(g.target, self._width_to_value(g.held_width_mm))
        return g.target

    # -- state queries ---------------------------------------------------------------------

    def moving(self) -> bool:
        return self.motion is not None and not self.paused

    def gripper_moving(self) -> bool:
        return self.gripper.enabled and abs(self._gripper_goal() - self.gripper.value) > 0.5

    def flange(self) -> Mat:
        return urdf_flange(self.angles)

    def tcp(self) -> Pose:
        offset = np.eye(4)
        offset[:3, 3] = self.cfg.gripper_tcp_offset_mm
        return Pose.from_matrix(self.flange() @ offset)

    def snapshot(self) -> ArmSnapshot:
        q = tuple(float(v) for v in self.angles)
        return ArmSnapshot(
            time=self.now,
            angles=(q[0], q[1], q[2], q[3], q[4], q[5]),
            flange=Pose.from_matrix(self.flange()),
            tcp=self.tcp(),
            joint_points=tuple(joint_origins(self.angles)),
            gripper_value=self.gripper.value,
            holding=self.gripper.held_width_mm is not None,
            moving=self.moving() or self.gripper_moving(),
            powered=self.powered,
        )

    def active(self) -> bool:
        """Something moves, or stopped since the last tick (one more is due)."""
        return self.moving() or self.gripper_moving() or self._was_moving

    def tick_due(self) -> bool:
        """True when on_tick should run: something moves, or just stopped."""
        now_moving = self.moving() or self.gripper_moving()
        due = now_moving or self._was_moving
        self._was_moving = now_moving
        return due

    def _limits(self) -> tuple[Vec, Vec]:
        return self.joint_min, self.joint_max

    def _end_matrix(self) -> Mat:
        """The tool frame in the flange frame, per end type (0 flange, 1 tool reference)."""
        return pose_to_matrix(self.tool_reference) if self.end_type == 1 else np.eye(4)

    def _coords_of(self, angles: Six) -> list[float]:
        return matrix_to_pose(urdf_flange(angles) @ self._end_matrix())

    def _flange_target(self, coords: Six) -> Mat:
        return pose_to_matrix(coords) @ np.linalg.inv(self._end_matrix())

    # -- motion planning -------------------------------------------------------------------

    def _tail_angles(self) -> Vec:
        """Where the arm will be when the last queued motion ends (the seed for new ones)."""
        last = self.queue[-1] if self.queue else self.motion
        if last is None or self.fresh_mode == 1:
            return np.array(self.angles)
        end: Vec = last.target if isinstance(last, _JointMotion) else last.target_angles
        return np.array(end)

    def _joint_speed(self, speed: int) -> float:
        return self.cfg.max_joint_speed_dps * max(1, min(100, speed)) / 100.0

    def _enqueue(self, motion: _Motion) -> None:
        # Sending a target re-locks released joints; nothing moves without power.
        self.servo_enabled = [True] * 6
        if self.fresh_mode == 1 or self.motion is None:
            self.motion = motion
            self.queue.clear()
        elif len(self.queue) < self.cfg.max_queue:
            self.queue.append(motion)

    def _move_joints(self, target: Six, speed: int) -> None:
        if not self.powered:
            return
        goal = np.asarray(target, dtype=np.float64)
        for i in range(6):
            if not self.joint_min[i] <= goal[i] <= self.joint_max[i]:
                self.error = i + 1  # 1–6: that joint exceeds its limit
                return
        start = self._tail_angles()
        duration = float(np.max(np.abs(goal - start))) / self._joint_speed(speed)
        self._enqueue(_JointMotion(start, goal, duration))

    def _move_coords(self, coords: Six, speed: int, linear: bool) -> None:
        if not self.powered:
            return
        start_angles = self._tail_angles()
        flange_goal = self._flange_target(coords)
        goal = urdf_inverse_kinematics(flange_goal, start_angles, *self._limits())
        if goal is None:
            self.error = _ERR_NO_IK  # the real firmware ignores such a target
            return
        if not (linear and self.fresh_mode == 0):
            self._move_joints(goal, speed)
            return
        start = urdf_flange(start_angles)
        dist = float(np.linalg.norm(flange_goal[:3, 3] - start[:3, 3]))
        turn = math.degrees(_rotation_angle(start[:3, :3], flange_goal[:3, :3]))
        lin = self.cfg.max_linear_speed_mm_s * max(1, min(100, speed)) / 100.0
        duration = max(dist / lin, turn / self._joint_speed(speed))
        steps = max(1, math.ceil(dist / 2.0 + turn / 2.0))
        self._enqueue(_LinearMotion(start, flange_goal, goal, duration, steps))

    def _halt(self) -> None:
        self.motion = None
        self.queue.clear()
        self.paused = False

    # -- gripper ---------------------------------------------------------------------------

    def _width_to_value(self, width_mm: float) -> float:
        return max(0.0, min(100.0, 100.0 * width_mm / self.cfg.gripper_max_width_mm))

    def _set_gripper(self, target: float, speed: int) -> None:
        g = self.gripper
        g.enabled = True
        g.rate = 100.0 / self.cfg.gripper_full_stroke_s * max(1, min(100, speed)) / 100.0
        target = max(0.0, min(100.0, target))
        if target < g.target and g.held_width_mm is None:
            width = self._call_close_hook()
            if width is not None and 0 < self._width_to_value(width) < g.value:
                g.held_width_mm = width
        elif target > g.target:
            held_value = None if g.held_width_mm is None else self._width_to_value(g.held_width_mm)
            if held_value is None or target > held_value:
                g.held_width_mm = None
                self._call_open_hook()
        g.target = target

    def _release_gripper(self) -> None:
        g = self.gripper
        g.enabled = False
        if g.held_width_mm is not None:
            g.held_width_mm = None
            self._call_open_hook()

    def _call_close_hook(self) -> float | None:
        try:
            width = self.hooks.on_gripper_close(self.tcp())
        except Exception:
            log.exception("world hook on_gripper_close failed")
            return None
        return None if width is None else float(width)

    def _call_open_hook(self) -> None:
        try:
            self.hooks.on_gripper_open(self.tcp())
        except Exception:
            log.exception("world hook on_gripper_open failed")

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
            return lambda _p: _u8(get())

        return {
            Cmd.MODIFY_VERSION: flag(lambda: self.cfg.modify_version),
            Cmd.SOFTWARE_VERSION: const(_u8(self.cfg.system_version * 10)),
            Cmd.GET_BASIC_VERSION: const(_u8(self.cfg.basic_version * 10)),
            Cmd.CLEAR_COMMAND_QUEUE: self._h_clear_queue,
            Cmd.CHECK_ASYNC_OR_SYNC: const(b"\x01"),
            Cmd.GET_ERROR_INFO: flag(lambda: self.error),
            Cmd.CLEAR_ERROR_INFO: self._h_clear_error,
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
            Cmd.GET_ANGLES: lambda _p: b"".join(_i16(a * 100) for a in self.angles),
            Cmd.SEND_ANGLE: self._h_send_angle,
            Cmd.SEND_ANGLES: self._h_send_angles,
            Cmd.GET_COORDS: self._h_get_coords,
            Cmd.SEND_COORD: self._h_send_coord,
            Cmd.SEND_COORDS: self._h_send_coords,
            Cmd.PAUSE: self._h_pause,
            Cmd.IS_PAUSED: flag(lambda: int(self.paused)),
            Cmd.RESUME: self._h_resume,
            Cmd.STOP: self._h_stop,
            Cmd.IS_IN_POSITION: self._h_is_in_position,
            Cmd.IS_MOVING: flag(lambda: int(self.moving())),
            Cmd.JOG_ANGLE: self._h_jog_angle,
            Cmd.JOG_COORD: self._h_jog_coord,
            Cmd.JOG_INCREMENT: self._h_jog_increment,
            Cmd.JOG_INCREMENT_COORD: self._h_jog_increment_coord,
            Cmd.SET_HTS_GRIPPER_TORQUE: self._h_set_torque,
            Cmd.GET_HTS_GRIPPER_TORQUE: lambda _p: _i16(self.hts_torque),
            Cmd.GET_GRIPPER_PROTECT_CURRENT: lambda _p: _i16(self.protect_current),
            Cmd.INIT_GRIPPER: const(b"\x01"),
            Cmd.SET_GRIPPER_PROTECT_CURRENT: self._h_set_protect_current,
            Cmd.SET_ENCODER: self._h_set_encoder,
            Cmd.GET_ENCODER: self._h_get_encoder,
            Cmd.SET_ENCODERS: self._h_set_encoders,
            Cmd.GET_ENCODERS: lambda _p: b"".join(_i16(self._encoder(a)) for a in self.angles),
            Cmd.GET_JOINT_MIN_ANGLE: lambda p: _i16(self.joint_min[_idx(p[0])] * 10),
            Cmd.GET_JOINT_MAX_ANGLE: lambda p: _i16(self.joint_max[_idx(p[0])] * 10),
            Cmd.SET_JOINT_MIN: self._h_set_joint_min,
            Cmd.SET_JOINT_MAX: self._h_set_joint_max,
            Cmd.IS_SERVO_ENABLE: lambda p: bytes((p[0], int(self.servo_enabled[_idx(p[0])]))),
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
            Cmd.GET_GRIPPER_VALUE: lambda _p: _u8(self.gripper.value),
            Cmd.SET_GRIPPER_STATE: self._h_gripper_state,
            Cmd.SET_GRIPPER_VALUE: self._h_gripper_value,
            Cmd.SET_GRIPPER_CALIBRATION: const(ACK),
            Cmd.IS_GRIPPER_MOVING: flag(lambda: int(self.gripper_moving())),
            Cmd.SET_COLOR: self._h_set_color,
            Cmd.SET_TOOL_REFERENCE: self._h_set_tool_reference,
            Cmd.GET_TOOL_REFERENCE: lambda _p: self._encode_coords(self.tool_reference),
            Cmd.SET_WORLD_REFERENCE: self._h_set_world_reference,
            Cmd.GET_WORLD_REFERENCE: lambda _p: self._encode_coords(self.world_reference),
            Cmd.SET_REFERENCE_FRAME: self._setter("reference_frame"),
            Cmd.GET_REFERENCE_FRAME: flag(lambda: self.reference_frame),
            Cmd.SET_MOVEMENT_TYPE: self._setter("movement_type"),
            Cmd.GET_MOVEMENT_TYPE: flag(lambda: self.movement_type),
            Cmd.SET_END_TYPE: self._setter("end_type"),
            Cmd.GET_END_TYPE: flag(lambda: self.end_type),
            Cmd.SOLVE_INV_KINEMATICS: self._h_solve_ik,
            Cmd.GET_ANGLES_COORDS: self._h_angles_coords,
            Cmd.GET_SERVO_SPEED: lambda _p: b"".join(
                _i16(abs(v) * _ENCODER_PER_DEG) for v in self.velocity
            ),
            Cmd.GET_SERVO_VOLTAGES: const(bytes([80] * 6)),
            Cmd.GET_SERVO_STATUS: const(bytes(6)),
            Cmd.GET_SERVO_TEMPS: const(bytes([32] * 6)),
            Cmd.GET_ANGLES_PLAN: lambda _p: b"".join(_i16(a * 100) for a in self._tail_angles()),
            Cmd.GET_COORDS_PLAN: lambda _p: self._encode_coords(
                self._coords_of(self._tail_angles())
            ),
        }

    def _setter(self, attr: str) -> Callable[[bytes], bytes | None]:
        def handler(payload: bytes) -> bytes:
            setattr(self, attr, payload[0])
            return ACK

        return handler

    @staticmethod
    def _encode_coords(coords: Six) -> bytes:
        return b"".join(_i16(v * 10) for v in coords[:3]) + b"".join(
            _i16(v * 100) for v in coords[3:6]
        )

    @staticmethod
    def _decode_coords(payload: bytes, offset: int = 0) -> list[float]:
        raw = _read_i16s(payload, 6, offset)
        return [v / 10.0 for v in raw[:3]] + [v / 100.0 for v in raw[3:]]

    @staticmethod
    def _decode_angles(payload: bytes, offset: int = 0) -> list[float]:
        return [v / 100.0 for v in _read_i16s(payload, 6, offset)]

    @staticmethod
    def _encoder(angle: float) -> float:
        return 2048.0 + angle * _ENCODER_PER_DEG

    # -- handlers --------------------------------------------------------------------------

    def _h_clear_queue(self, _p: bytes) -> bytes:
        self.queue.clear()
        return ACK

    def _h_clear_error(self, _p: bytes) -> bytes:
        self.error = _NO_ERROR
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
        joint, (raw,), speed = p[0], _read_i16s(p, 1, 1), p[3]
        target = self._tail_angles()
        target[_idx(joint)] = raw / 100.0
        self._move_joints(target, speed)
        return ACK

    def _h_send_angles(self, p: bytes) -> bytes:
        self._move_joints(self._decode_angles(p), p[12])
        return ACK

    def _h_get_coords(self, p: bytes) -> bytes:
        # With six angles attached this is angles_to_coords: FK only, the arm does not move.
        angles = self._decode_angles(p) if len(p) >= 12 else list(self.angles)
        return self._encode_coords(self._coords_of(angles))

    def _h_send_coord(self, p: bytes) -> bytes:
        axis, (raw,), speed = p[0], _read_i16s(p, 1, 1), p[3]
        coords = self._coords_of(self._tail_angles())
        coords[_idx(axis)] = raw / 10.0 if axis <= 3 else raw / 100.0
        self._move_coords(coords, speed, linear=self.movement_type == 1)
        return ACK

    def _h_send_coords(self, p: bytes) -> bytes:
        mode = p[13] if len(p) >= 14 else self.movement_type
        self._move_coords(self._decode_coords(p), p[12], linear=mode == 1)
        return ACK

    def _h_pause(self, _p: bytes) -> bytes:
        # Paused even when idle: a motion sent while paused waits for resume (or stop).
        self.paused = True
        return ACK

    def _h_resume(self, _p: bytes) -> bytes:
        self.paused = False
        return ACK

    def _h_stop(self, _p: bytes) -> bytes:
        self._halt()
        return ACK

    def _h_is_in_position(self, p: bytes) -> bytes:
        if p[12] == 1:
            want = pose_to_matrix(self._decode_coords(p))
            have = urdf_flange(self.angles) @ self._end_matrix()
            dist = float(np.linalg.norm(want[:3, 3] - have[:3, 3]))
            turn = math.degrees(_rotation_angle(want[:3, :3], have[:3, :3]))
            ok = dist <= self.cfg.in_position_tolerance_mm and (
                turn <= self.cfg.in_position_tolerance_deg
            )
        else:
            diff = np.abs(np.asarray(self._decode_angles(p)) - self.angles)
            ok = bool(np.all(diff <= self.cfg.in_position_tolerance_deg))
        return _u8(int(ok))

    def _h_jog_angle(self, p: bytes) -> bytes:
        joint, direction, speed = p[0], p[1], p[2]
        target = self.angles.copy()
        limit = self.joint_max if direction == 1 else self.joint_min
        target[_idx(joint)] = limit[_idx(joint)]
        self._halt()  # jogs act now, from where the arm is, whatever the fresh mode
        self._move_joints(target, speed)
        return ACK

    def _h_jog_coord(self, p: bytes) -> bytes:
        axis, direction, speed = p[0], p[1], p[2]
        coords = self._coords_of(self.angles)
        # Run far along the axis; the linear motion stops itself where IK fails (error 33).
        coords[_idx(axis)] += (500.0 if axis <= 3 else 180.0) * (1 if direction == 1 else -1)
        self._halt()
        self._move_coords(coords, speed, linear=True)
        return ACK

    def _h_jog_increment(self, p: bytes) -> bytes:
        joint, (raw,), speed = p[0], _read_i16s(p, 1, 1), p[3]
        target = self.angles.copy()
        target[_idx(joint)] += raw / 100.0
        self._halt()
        self._move_joints(target, speed)
        return ACK

    def _h_jog_increment_coord(self, p: bytes) -> bytes:
        if len(p) == 1:  # jog_stop shares this code
            self._halt()
            return ACK
        axis, (raw,), speed = p[0], _read_i16s(p, 1, 1), p[3]
        coords = self._coords_of(self.angles)
        coords[_idx(axis)] += raw / 10.0 if axis <= 3 else raw / 100.0
        self._halt()
        self._move_coords(coords, speed, linear=False)
        return ACK

    def _h_set_torque(self, p: bytes) -> bytes:
        self.hts_torque = _read_i16s(p, 1)[0]
        return ACK

    def _h_set_protect_current(self, p: bytes) -> bytes:
        self.protect_current = _read_i16s(p, 1)[0]
        return ACK

    def _h_set_encoder(self, p: bytes) -> bytes:
        joint, (raw,), speed = p[0], _read_i16s(p, 1, 1), p[3]
        target = self._tail_angles()
        target[_idx(joint)] = (raw - 2048.0) / _ENCODER_PER_DEG
        self._move_joints(target, speed)
        return ACK

    def _h_get_encoder(self, p: bytes) -> bytes:
        return _i16(self._encoder(self.angles[_idx(p[0])]))

    def _h_set_encoders(self, p: bytes) -> bytes:
        raw = _read_i16s(p, 6)
        self._move_joints([(v - 2048.0) / _ENCODER_PER_DEG for v in raw], p[12])
        return ACK

    def _h_set_joint_min(self, p: bytes) -> bytes:
        self.joint_min[_idx(p[0])] = _read_i16s(p, 1, 1)[0] / 10.0
        return ACK

    def _h_set_joint_max(self, p: bytes) -> bytes:
        self.joint_max[_idx(p[0])] = _read_i16s(p, 1, 1)[0] / 10.0
        return ACK

    def _h_joint_brake(self, _p: bytes) -> bytes:
        self._halt()
        return ACK

    def _h_release_servo(self, p: bytes) -> bytes:
        self.servo_enabled[_idx(p[0])] = False
        self._halt()
        return ACK

    def _h_focus_servo(self, p: bytes) -> bytes:
        if p[0] == 0:
            self.servo_enabled = [True] * 6
        else:
            self.servo_enabled[_idx(p[0])] = True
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
        self.tool_reference = self._decode_coords(p)
        return ACK

    def _h_set_world_reference(self, p: bytes) -> bytes:
        self.world_reference = self._decode_coords(p)
        return ACK

    def _h_solve_ik(self, p: bytes) -> bytes:
        coords, seed = self._decode_coords(p), self._decode_angles(p, 12)
        q = urdf_inverse_kinematics(self._flange_target(coords), seed, *self._limits())
        if q is None:
            self.error = _ERR_NO_IK
            q = np.asarray(seed)
        return b"".join(_i16(a * 100) for a in q)

    def _h_angles_coords(self, _p: bytes) -> bytes:
        angles = b"".join(_i16(a * 100) for a in self.angles)
        return angles + self._encode_coords(self._coords_of(self.angles))


# ---------------------------------------------------------------------------------------------
# The emulator: a pty, a thread, faults
# ---------------------------------------------------------------------------------------------


# A partial frame this long without a further byte is line noise that happened to contain a
# header (a host writes each frame in one go); it is given up so it cannot swallow real frames.
_STALE_PARTIAL_S = 0.05


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    """One well-formed frame the firmware received, for tests that check command sequences."""

    time: float  # the emulator clock
    cmd: int
    payload: bytes


@dataclass(order=True)
class _PendingReply:
    due: float
    seq: int
    frame: bytes = field(compare=False)


_IDLE_WAIT_S = 0.2
"""How long the emulator thread sleeps between looks when the arm is still and the host silent."""


class MyCobot280Emulator:
    """The firmware on a pseudo-terminal, served by one daemon thread.

    The thread starts in the constructor and owns all arm state; other threads read it through
    :meth:`snapshot` (published after every batch of commands and every tick, so it is current
    by the time the host has the reply) and change only :attr:`faults`.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        *,
        hooks: ArmWorldHooks | None = None,
        faults: FirmwareFaults | None = None,
        clock: Callable[[], float] = time.monotonic,
        history: int = 10_000,
    ) -> None:
        self.config = config or EmulatorConfig()
        self.faults = faults or FirmwareFaults()
        self._misreport_for: FirmwareFaults | None = None  # the faults _misreported counts for
        self._misreported = 0
        self._clock = clock
        self._hooks: ArmWorldHooks = hooks or NullWorldHooks()
        self._model = _ArmModel(self.config, self._hooks, clock())
        self._parser = FrameParser()
        self._master, self._slave = os.openpty()
        # Raw from the start: until the host opens and configures the port, a cooked line
        # discipline would echo and translate bytes.
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port: str = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)  # a wake-up must never block the caller
        self._stop = threading.Event()
        self._disconnect = threading.Event()
        self._disconnected = threading.Event()
        self._replies: list[_PendingReply] = []
        self._seq = 0
        self._history: deque[ReceivedFrame] = deque(maxlen=history)
        self._history_lock = threading.Lock()
        self._snapshot = self._model.snapshot()
        self._last_rx = time.monotonic()
        self._closed = False
        self._clock_lock = threading.Lock()
        self._new_clock: tuple[Callable[[], float], threading.Event] | None = None
        self._thread = threading.Thread(target=self._run, name="mycobot280-emulator", daemon=True)
        self._thread.start()

    # -- public API ------------------------------------------------------------------------

    def set_hooks(self, hooks: ArmWorldHooks) -> None:
        """Bind the arm to another world. Takes effect from the emulator's next tick; a
        held object stays "held" by the jaws until they open (the new world gets the open)."""
        self._hooks = hooks
        self._model.hooks = hooks

    def set_clock(self, clock: Callable[[], float], timeout: float = 2.0) -> None:
        """Run motion on ``clock`` from now on (e.g. a scene's simulated time).

        Applied on the emulator's thread between two ticks: motion is first advanced to now
        on the old clock, then continues on the new one from its current reading, so nothing
        jumps. Returns once applied (TimeoutError if the thread does not get to it)."""
        done = threading.Event()
        with self._clock_lock:
            self._new_clock = (clock, done)
        self._wake()
        if not done.wait(timeout):
            raise TimeoutError("emulator thread did not switch clocks")

    def _switch_clock(self) -> None:
        with self._clock_lock:
            pending, self._new_clock = self._new_clock, None
        if pending is None:
            return
        clock, done = pending
        self._model.advance(self._clock())
        self._clock = clock
        self._model.now = clock()
        done.set()

    def snapshot(self) -> ArmSnapshot:
        """The arm as of the last command batch or tick."""
        return self._snapshot

    def received(self) -> list[ReceivedFrame]:
        """Every well-formed frame received so far (bounded history), oldest first."""
        with self._history_lock:
            return list(self._history)

    @property
    def pending_replies(self) -> int:
        """Replies scheduled but not yet written (non-zero only with ``reply_delay_s``)."""
        return len(self._replies)

    @property
    def bad_frames(self) -> int:
        """Frames rejected for a bad length or footer."""
        return self._parser.bad_frames

    @property
    def is_connected(self) -> bool:
        return not self._disconnected.is_set() and not self._closed

    def disconnect(self, timeout: float = 2.0) -> None:
        """Pull the cable: close the pty master so the host's port hangs up (EIO)."""
        self._disconnect.set()
        self._wake()
        if not self._disconnected.wait(timeout):
            raise TimeoutError("emulator thread did not disconnect")

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread (bounded join) and release the pty; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake()
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("emulator thread did not stop within %.1f s", timeout)
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> MyCobot280Emulator:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- thread ----------------------------------------------------------------------------

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self._disconnect.is_set():
                    self._close_pty()
                    self._disconnected.set()
                    return
                data = self._wait_for_input()
                self._serve(data)
        except Exception:
            # A dead firmware should look dead to the host (its port hangs up), not merely
            # silent; the exception still reaches threading.excepthook.
            log.exception("emulator thread crashed")
            self._close_pty()
            raise
        finally:
            self._disconnected.set()

    def _wait_for_input(self) -> bytes:
        model = self._model
        # Ticking is for motion; a still arm waits for the host (or a wake-up) and spends
        # no CPU on the daemon's interpreter, which it shares.
        timeout = self.config.tick_s if model.active() else _IDLE_WAIT_S
        if self._replies:
            timeout = max(0.0, min(timeout, self._replies[0].due - time.monotonic()))
        readable, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
        if self._wake_r in readable:
            os.read(self._wake_r, 1024)
        if self._master not in readable:
            return b""
        try:
            return os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        except OSError:
            # EIO: no slave is open. Cannot happen while we hold our own slave fd, but a
            # spinning loop would be worse than missing a byte.
            time.sleep(self.config.tick_s)
            return b""

    def _serve(self, data: bytes) -> None:
        model = self._model
        self._switch_clock()
        model.advance(self._clock())
        for cmd, payload in self._frames(data):
            self._on_frame(cmd, payload)
        tick = model.tick_due()
        if tick or data:
            # Published before any reply is written, so snapshot() is never behind the host.
            self._snapshot = model.snapshot()
        if tick:
            self._call_tick(self._snapshot)
        self._flush_replies()

    def _frames(self, data: bytes) -> list[tuple[int, bytes]]:
        now = time.monotonic()
        if data:
            self._last_rx = now
            return self._parser.feed(data)
        if self._parser.pending and now - self._last_rx > _STALE_PARTIAL_S:
            return self._parser.expire()
        return []

    def _on_frame(self, cmd: int, payload: bytes) -> None:
        model = self._model
        with self._history_lock:
            self._history.append(ReceivedFrame(model.now, cmd, payload))
        faults = self.faults
        if faults.silence is Silence.ALL:
            return
        model.advance(self._clock())
        reply = model.handle(cmd, payload)
        if reply is None:
            return
        if faults.silence is Silence.SETS and cmd not in QUERY_COMMANDS:
            return
        reply = self._misreport(cmd, reply, faults)
        frame = encode_frame(cmd, reply)
        if len(frame) - 3 > MAX_REPLY_LEN:
            log.error("firmware reply for 0x%02X too long for pymycobot", cmd)
            return
        self._seq += 1
        heapq.heappush(
            self._replies, _PendingReply(time.monotonic() + faults.reply_delay_s, self._seq, frame)
        )

    def _misreport(self, cmd: int, reply: bytes, faults: FirmwareFaults) -> bytes:
        """The reply with a reading ``faults`` replaces (counted per faults object)."""
        if cmd == Cmd.GET_ANGLES and faults.angles_reading is not None:
            bad = b"".join(_i16(a * 100) for a in faults.angles_reading)
        elif cmd == Cmd.GET_COORDS and faults.coords_reading is not None:
            c = faults.coords_reading
            bad = b"".join(_i16(v * 10) for v in c[:3]) + b"".join(_i16(v * 100) for v in c[3:])
        elif cmd == Cmd.GET_GRIPPER_VALUE and faults.gripper_reading is not None:
            bad = _u8(faults.gripper_reading)
        else:
            return reply
        if faults is not self._misreport_for:
            self._misreport_for, self._misreported = faults, 0
        if faults.bad_readings is not None and self._misreported >= faults.bad_readings:
            return reply
        self._misreported += 1
        return bad

    def _flush_replies(self) -> None:
        now = time.monotonic()
        while self._replies and self._replies[0].due <= now:
            frame = heapq.heappop(self._replies).frame
            try:
                os.write(self._master, frame)
            except BlockingIOError:
                # The host is not reading and its buffer is full; a UART would drop it too.
                log.debug("firmware: host buffer full, reply dropped")
            except OSError as exc:
                log.debug("firmware: reply write failed: %s", exc)

    def _call_tick(self, snapshot: ArmSnapshot) -> None:
        try:
            self._hooks.on_tick(snapshot)
        except Exception:
            log.exception("world hook on_tick failed")

    def _close_pty(self) -> None:
        for attr in ("_master", "_slave"):
            fd = getattr(self, attr)
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, attr, -1)
