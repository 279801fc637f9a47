"""A planned script: keyframes of the hand in simulated time and the truth of each gesture.

:class:`HumanTimeline` answers where the hand is at any instant (minimum-jerk motion between
keyframes, optional tremor), which gesture and phase is in progress and what it carries;
:class:`ActionTruth` is a gesture's ground truth. Made by :mod:`assistd.sim.human_plan`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from assistd.sim.human import HumanStyle
from assistd.sim.human_geometry import HandPose, arm_primitives, vec3
from assistd.sim.primitives import Primitive, Vec3
from assistd.sim.world import Pose2D

FloatArray = npt.NDArray[np.float64]
Phase = Literal["absent", "reach", "grasp", "carry", "hold", "place", "release", "retreat", "hover"]


@dataclass(frozen=True, slots=True)
class Keyframe:
    """The hand at one instant of a gesture's plan; motion between keyframes is minimum-jerk."""

    t: float
    grip: Vec3
    aperture: float
    block_yaw: float
    phase: Phase
    """The phase of the segment that ends at this key."""


@dataclass(frozen=True, slots=True)
class ActionTruth:
    """Ground truth of one gesture. Times are simulated seconds on the scene's clock.

    ``visible_from_t`` / ``visible_until_t`` bound the instants at which any hand or arm
    pixel can be in the image (to 1 ms); frame fields are filled in by the scene, which knows
    the frame rate (``None`` before that, or when the hand never showed).
    """

    index: int
    kind: Literal["move", "hover"]
    start_t: float
    """The hand leaves its rest pose (out of view), or the gesture before it ends when this
    one is chained to it."""
    end_t: float
    """The hand is back at rest (out of view), or over the placed block when the next
    gesture is chained to this one."""
    visible_from_t: float | None = None
    visible_until_t: float | None = None
    block_id: int | None = None
    symbol: str | None = None
    grasp_t: float | None = None
    """The block leaves the table (fingers closed)."""
    release_t: float | None = None
    """The block rests on the table again (fingers start to open)."""
    hold: tuple[float, float] | None = None
    """The interval during which the hand holds still over the table (hesitation/hover)."""
    pick: Pose2D | None = None
    target: Pose2D | None = None
    placed: Pose2D | None = None
    """Where the block is put down: the target plus placement noise."""
    world_changed: bool = False
    scenario_id: str = ""
    first_visible_frame: int | None = None
    last_visible_frame: int | None = None


@dataclass(frozen=True, slots=True)
class HandState:
    """The hand at one instant: None pose when it is out of view at rest."""

    t: float
    action: int | None
    phase: Phase
    pose: HandPose | None
    carrying: int | None
    block_yaw: float


@dataclass(slots=True)
class Gesture:
    """One planned gesture: its ground truth and its keyframes."""

    truth: ActionTruth
    keys: list[Keyframe]
    times: list[float] = field(default_factory=list)
    width: float = 0.03

    def __post_init__(self) -> None:
        self.times = [key.t for key in self.keys]


def _min_jerk(tau: float) -> float:
    tau = min(max(tau, 0.0), 1.0)
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


class HumanTimeline:
    """The planned gestures of one script: hand state and ground truth at any time."""

    def __init__(
        self,
        gestures: list[Gesture],
        start_t: float,
        end_t: float,
        style: HumanStyle,
        table_z: float,
        tremor_phase: FloatArray,
    ) -> None:
        self._gestures = gestures
        self._starts = [g.truth.start_t for g in gestures]
        self.start_t = start_t
        self.end_t = end_t
        """The script's end: after the tail idle following the last gesture."""
        self.style = style
        self.table_z = table_z
        self._tremor = tremor_phase

    @property
    def actions(self) -> list[ActionTruth]:
        return [g.truth for g in self._gestures]

    def _gesture_at(self, t: float) -> Gesture | None:
        i = bisect.bisect_right(self._starts, t) - 1
        if i < 0:
            return None
        g = self._gestures[i]
        return g if t < g.truth.end_t else None

    def state(self, t: float) -> HandState:
        g = self._gesture_at(t)
        if g is None:
            return HandState(t, None, "absent", None, None, 0.0)
        i = min(max(bisect.bisect_right(g.times, t) - 1, 0), len(g.keys) - 2)
        a, b = g.keys[i], g.keys[i + 1]
        span = b.t - a.t
        sj = _min_jerk((t - a.t) / span) if span > 0 else 1.0
        grip = np.asarray(a.grip) + (np.asarray(b.grip) - np.asarray(a.grip)) * sj
        if self.style.tremor_m > 0:
            w = 2 * math.pi * np.array([8.3, 9.7, 11.1])
            grip = grip + self.style.tremor_m * np.sin(w * t + self._tremor)
        aperture = a.aperture + (b.aperture - a.aperture) * sj
        yaw = a.block_yaw + (b.block_yaw - a.block_yaw) * sj
        tr = g.truth
        carrying = None
        if tr.grasp_t is not None and tr.release_t is not None and tr.grasp_t <= t < tr.release_t:
            carrying = tr.block_id
        pose = HandPose(vec3(grip), aperture, g.width)
        return HandState(t, tr.index, b.phase, pose, carrying, yaw)

    def primitives(self, state: HandState) -> list[Primitive]:
        if state.pose is None:
            return []
        return arm_primitives(state.pose, self.style, self.table_z)
