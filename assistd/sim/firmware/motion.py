"""The arm's motion model: joint moves and straight lines over time, the gripper, motion faults.

Joint moves run at constant joint velocity with all joints arriving together; straight lines
(``send_coords`` mode 1) solve the URDF's IK at every step and stop with error 33 where the
line leaves the reachable set. No I/O: :class:`Arm` runs on the emulator's thread only. See
docs/firmware-emulator.md, *Model*.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np

from assistd.arms.base import Pose
from assistd.geometry.kinematics import (
    JOINT_MAX_DEG,
    JOINT_MIN_DEG,
    joint_origins,
    matrix_to_pose,
    pose_to_matrix,
    rotation_between_deg,
    slerp_transform,
)
from assistd.sim.firmware import urdf
from assistd.sim.firmware.config import EmulatorConfig
from assistd.sim.firmware.hooks import ArmSnapshot, ArmWorldHooks
from assistd.sim.firmware.protocol import Six
from assistd.sim.firmware.urdf import Mat, Vec, urdf_flange, urdf_inverse_kinematics

log = logging.getLogger(__name__)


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

NO_ERROR = 0
ERR_NO_IK = 32
ERR_NO_ADJACENT = 33
# A linear move whose IK solution jumps this far between two steps has left its branch.
_MAX_LINEAR_STEP_DEG = 20.0


@dataclass
class _Gripper:
    value: float
    target: float
    rate: float = 100.0  # units per second
    held_width_mm: float | None = None
    enabled: bool = True


class Arm:
    """The arm's joints, motion queue and gripper, and the modes its motion depends on (no I/O:
    only the emulator thread touches it)."""

    def __init__(self, cfg: EmulatorConfig, hooks: ArmWorldHooks, now: float) -> None:
        urdf.load()  # load the arm model (about a second) before any command waits on it
        self.cfg = cfg
        self.hooks = hooks
        self.now = now
        self.angles = np.array(cfg.initial_angles, dtype=np.float64)
        self.velocity = np.zeros(6)
        self.joint_min = np.array(JOINT_MIN_DEG)
        self.joint_max = np.array(JOINT_MAX_DEG)
        self.powered = cfg.powered
        self.servo_enabled = [cfg.powered] * 6
        self.fresh_mode = cfg.fresh_mode
        self.end_type = 0
        self.tool_reference = [0.0] * 6
        self.paused = False
        self.error = NO_ERROR
        self.motion: _Motion | None = None
        self.queue: deque[_Motion] = deque()
        self.gripper = _Gripper(cfg.gripper_initial_value, cfg.gripper_initial_value)
        self._was_moving = False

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
        if s <= m.done:
            return True  # no time passed (the scene's clock waits for its next frame)
        steps = max(1, math.ceil((s - m.done) * m.steps))
        start = m.done
        for k in range(1, steps + 1):
            at = start + (s - start) * k / steps
            q = urdf_inverse_kinematics(
                slerp_transform(m.start, m.target, at), self.angles, *self._limits()
            )
            if q is None or float(np.max(np.abs(q - self.angles))) > _MAX_LINEAR_STEP_DEG:
                self.error = ERR_NO_ADJACENT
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
            self.error = ERR_NO_IK  # the real firmware ignores such a target
            return
        if not (linear and self.fresh_mode == 0):
            self._move_joints(goal, speed)
            return
        start = urdf_flange(start_angles)
        dist = float(np.linalg.norm(flange_goal[:3, 3] - start[:3, 3]))
        turn = rotation_between_deg(start, flange_goal)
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
