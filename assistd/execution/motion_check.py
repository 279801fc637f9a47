"""Grounding's motion check: every pose of a planned primitive is safe and reachable.

Safety limits, the arm's reach from the base axis (``workspace.json`` ``arm_reach_m``), and an
inverse-kinematics solution within the joint limits for every pose, the straight descents and
lifts sampled along their line without a jump between adjacent solutions (the 280 refuses
those). Apart from the grounder because it knows the arm, not the table. The rules:
``docs/grounding.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from assistd.arms.base import Pose
from assistd.errors import ArmError
from assistd.execution.grounded_plan import GroundingError
from assistd.execution.motion_plan import Step
from assistd.execution.safety_limits import SafetyLimits
from assistd.execution.table_frame import FloatArray
from assistd.geometry.kinematics import inverse_kinematics

_LINE_STEP_MM = 10.0
"""Straight moves are checked for reachability every this many millimetres."""
_MAX_JOINT_STEP_DEG = 20.0
"""An IK solution further than this from the last one along a line: the line left its branch
(the emulator's threshold, and the 280's error 33)."""


class MotionCheck:
    """Checks primitives against one set of safety limits, reach and tool offset."""

    def __init__(
        self,
        limits: SafetyLimits,
        reach_mm: float | None,
        tool_offset_mm: tuple[float, float, float],
    ) -> None:
        self.limits = limits
        self.reach_mm = reach_mm
        tool = np.eye(4)
        tool[:3, 3] = tool_offset_mm
        self._tool_inv = np.linalg.inv(tool)

    def check(
        self, what: str, steps: Sequence[Step], seed_angles: Sequence[float] | FloatArray
    ) -> FloatArray:
        """Safety limits, reach and joint solutions for every pose of a primitive, starting
        from ``seed_angles`` (where the arm is); returns the joint solution it ends at."""
        for step in steps:
            try:
                self.limits.check(step)
            except ArmError as exc:
                raise GroundingError(f"{what}: {exc}") from None
        poses = [(s.pose, s.linear, s.label) for s in steps if s.pose is not None]
        if self.reach_mm is not None:
            for pose, _, label in poses:
                radius = math.hypot(pose.x, pose.y)
                if radius > self.reach_mm:
                    raise GroundingError(
                        f"{what}: {label} at ({pose.x:.1f}, {pose.y:.1f}) mm is {radius:.0f} mm "
                        f"from the base axis, beyond the arm's reach of {self.reach_mm:.0f} mm "
                        "(workspace.json arm_reach_m)"
                    )
        seed: FloatArray = np.asarray(seed_angles, dtype=np.float64)
        last: Pose | None = None
        for pose, linear, label in poses:
            points = [pose]
            if linear and last is not None:
                n = max(1, math.ceil(last.distance_mm(pose) / _LINE_STEP_MM))
                points = [_lerp(last, pose, k / n) for k in range(1, n + 1)]
            for point in points:
                solution = inverse_kinematics(self._flange(point), seed)
                jump = math.inf if solution is None else float(np.max(np.abs(solution - seed)))
                if solution is None or (linear and last is not None and jump > _MAX_JOINT_STEP_DEG):
                    raise GroundingError(
                        f"{what}: {label} to {point} is out of the arm's reach (no joint "
                        "solution within the joint limits"
                        + (" along the straight line)" if linear else ")")
                    )
                seed = solution
            last = pose
        return seed

    def _flange(self, tcp: Pose) -> FloatArray:
        result: FloatArray = tcp.matrix() @ self._tool_inv
        return result


def _lerp(a: Pose, b: Pose, t: float) -> Pose:
    """A point of the straight line a → b (same orientation: grounding moves straight down)."""
    return Pose(
        a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.z + (b.z - a.z) * t, b.rx, b.ry, b.rz
    )
