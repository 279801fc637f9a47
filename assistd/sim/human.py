"""The scripted person across the table: the steps of a script and the person's style.

A script is a list of steps (:class:`Move` a block, :class:`Hover` and leave, :class:`Pause`),
performed in a :class:`HumanStyle` (pace, jitter, hesitation, looks); the planner
(:mod:`assistd.sim.human_plan`) turns it into a timeline that the actor
(:mod:`assistd.sim.human_actor`) plays into the world. How the person moves and what the
camera sees of them: docs/simulator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from assistd.sim.primitives import BGR, Vec3
from assistd.sim.world import Pose2D

FloatArray = npt.NDArray[np.float64]

# --- steps --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Move:
    """Take block ``block_id`` from wherever it rests and put it down at ``target``.

    ``hesitate_s`` > 0 stops the hand dead over the table for that long, mid-reach (before
    grasping) or mid-carry (block in hand), as a person deciding would. ``chained`` starts
    where the move before it ended, without the hand going back out of view in between (one
    interaction that moves two blocks).
    """

    block_id: int
    target: Pose2D
    hesitate_s: float = 0.0
    hesitate_at: Literal["reach", "carry"] = "carry"
    chained: bool = False


@dataclass(frozen=True, slots=True)
class Hover:
    """Reach over the table point ``at`` (x, y), hold, drift a little, leave: moves nothing."""

    at: tuple[float, float]
    hold_s: float = 1.2
    height_m: float = 0.10
    """Height of the grip above the table while hovering."""
    drift_m: float = 0.02


@dataclass(frozen=True, slots=True)
class Pause:
    """Extra idle time (the hand out of view), on top of the style's idle gap."""

    seconds: float


Step = Move | Hover | Pause


# --- style --------------------------------------------------------------------------------

_SKINS: tuple[BGR, ...] = ((150, 182, 228), (118, 156, 210), (92, 128, 180), (64, 92, 140))
_SLEEVES: tuple[BGR, ...] = ((140, 92, 52), (110, 110, 112), (70, 118, 64), (60, 60, 150))


@dataclass(frozen=True, slots=True)
class HumanStyle:
    """How the person moves and looks. Distances in metres, times in seconds, base frame."""

    reach_speed_m_s: float = 0.55
    """Mean speed of the long moves (reach, carry, retreat)."""
    fine_speed_m_s: float = 0.20
    """Mean speed of the short vertical moves (descend, lift, lower, rise)."""
    move_base_s: float = 0.20
    """Fixed part of every segment's duration (Fitts-like: short moves still take time)."""
    timing_jitter: float = 0.15
    """Relative, uniform ± jitter of every duration."""
    grasp_s: float = 0.35
    release_s: float = 0.25
    lead_in_s: float = 1.5
    """Idle before the first gesture (a stable scene for the monitor's pre snapshot)."""
    idle_s: tuple[float, float] = (1.5, 3.0)
    """Idle between gestures, drawn uniformly."""
    tail_s: float = 2.5
    """Idle after the last gesture."""
    hesitation_prob: float = 0.0
    """Chance that a move from a scenario hesitates (explicit ``Move.hesitate_s`` wins)."""
    hesitation_s: tuple[float, float] = (0.6, 1.5)
    tremor_m: float = 0.0
    """Amplitude of physiological tremor (8–12 Hz); 0 holds perfectly still (the hard case)."""
    approach_m: float = 0.04
    """Height of the grip above its grasp point before descending and after releasing."""
    carry_lift_m: float = 0.045
    """Height of a carried block's bottom above the table."""
    placement_sigma_m: float = 0.001
    placement_yaw_sigma_rad: float = math.radians(1.5)
    handedness: Literal["right", "left"] = "right"
    shoulder: Vec3 = (0.80, 0.17, 0.30)
    """The right shoulder; mirrored in y for a left-handed person."""
    rest: Vec3 = (0.72, 0.20, 0.16)
    """The grip out of view between gestures (mirrored in y like the shoulder)."""
    hand_scale: float = 1.0
    skin: BGR = _SKINS[1]
    sleeve: BGR = _SLEEVES[0]

    def __post_init__(self) -> None:
        positive = {
            "reach_speed_m_s": self.reach_speed_m_s,
            "fine_speed_m_s": self.fine_speed_m_s,
            "hand_scale": self.hand_scale,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"HumanStyle.{name} must be positive (got {value})")
        if not 0 <= self.timing_jitter < 1:
            raise ValueError(
                f"HumanStyle.timing_jitter must be in [0, 1) (got {self.timing_jitter})"
            )
        if not 0 <= self.hesitation_prob <= 1:
            raise ValueError("HumanStyle.hesitation_prob must be in [0, 1]")
        for name in ("idle_s", "hesitation_s"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"HumanStyle.{name} must be (lo, hi) with 0 <= lo <= hi")

    @property
    def side(self) -> float:
        """+1 for a right-handed person (shoulder at +y, their right), −1 for left."""
        return 1.0 if self.handedness == "right" else -1.0

    def shoulder_point(self) -> FloatArray:
        x, y, z = self.shoulder
        return np.array([x, y * self.side, z])

    def rest_point(self) -> FloatArray:
        x, y, z = self.rest
        return np.array([x, y * self.side, z])

    @classmethod
    def person(cls, seed: int, **overrides: object) -> HumanStyle:
        """A seeded person: skin tone, sleeve, hand size, handedness (1 in 10 left) and pace."""
        rng = np.random.default_rng([seed, 71])
        values: dict[str, object] = {
            "skin": _SKINS[int(rng.integers(len(_SKINS)))],
            "sleeve": _SLEEVES[int(rng.integers(len(_SLEEVES)))],
            "hand_scale": float(rng.uniform(0.92, 1.08)),
            "handedness": "left" if rng.random() < 0.1 else "right",
            "reach_speed_m_s": float(rng.uniform(0.45, 0.65)),
        }
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]
