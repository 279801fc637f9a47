"""The scripted person across the table: a hand and forearm that move blocks, hover and leave.

The person sits at +x in the base frame (across the table from the robot), so in the camera's
view their arm enters from the TOP edge of the image. A script is a list of steps —
:class:`Move` (take block S, put it at pose P), :class:`Hover` (reach over the table, hold, go
away: the distractor that changes nothing) and :class:`Pause` — which :func:`plan_human` turns
into a :class:`HumanTimeline`: keyframes of the hand in simulated time plus the ground truth of
every gesture (:class:`ActionTruth`). :class:`HumanActor` plays a timeline into a
:class:`~assistd.sim.world.World` frame by frame.

Motion. The hand is a point between the pinching fingertips (the *grip*), an aperture and the
arm behind it. Between keyframes every coordinate follows a minimum-jerk profile
(10τ³ − 15τ⁴ + 6τ⁵, zero velocity and acceleration at both ends — the classic model of a
human point-to-point reach); a segment lasts ``move_base_s + distance / speed``, jittered per
segment. A move is: reach over the block, descend, close the fingers (pause), lift, carry at a
lifted height (optionally stopping dead over the table: hesitation), lower onto the target,
open (pause), rise and retreat to a rest pose outside the camera's view. Between gestures the
hand is *absent* (no geometry at all): the rest pose is checked to be out of view, so absence
and rest look the same and cost nothing to render.

Geometry. Palm (a box with rounded knuckles and heel), four fingers and a thumb (cylinders and
spheres) pinching the block's side faces from behind — so the camera, in front, still sees
the block being carried — a wrist, a forearm and an upper arm in a sleeve; the elbow comes
from two-bone inverse kinematics off a shoulder out of view (the person leans in when the
reach is long), and never drops onto the table. About 30 primitives; those out of view are
culled before rendering.

World. While a block is in hand the actor writes its pose (lifted, following the grip) into
the world each frame; at release it puts it down at the target plus a little placement noise,
once. It never re-applies past actions, so other code (the arm) may change the world between
frames. A block that is no longer where the plan expected it when the hand closes is not
grabbed (the hand closes on air) rather than teleported.

Ground truth. :class:`ViewTest` decides whether any hand/arm geometry projects into the image
(conservatively, to within about two pixels: see the class), so "not visible" guarantees the
rendered frame equals the hand-free render, pixel for pixel, noise included.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.sim.render import NEAR_M, Box, Cylinder, Polygon, Primitive, Sphere
from assistd.sim.world import Block, Pose2D, World
from assistd.types import Intrinsics

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
BGR = tuple[int, int, int]
Phase = Literal["absent", "reach", "grasp", "carry", "hold", "place", "release", "retreat", "hover"]

PINCH_BELOW_TOP_M = 0.012
"""The fingertips pinch a block this far below its top face."""
_OPEN_EXTRA_M = 0.035
"""How much wider than the object the fingertips are with the hand fully open."""
_MISS_TOLERANCE_M = 0.02
"""A block further than this from where the plan expected it is not grabbed."""

# --- steps --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Move:
    """Take block ``block_id`` from wherever it rests and put it down at ``target``.

    ``hesitate_s`` > 0 stops the hand dead over the table for that long, mid-reach (before
    grasping) or mid-carry (block in hand), as a person deciding would.
    """

    block_id: int
    target: Pose2D
    hesitate_s: float = 0.0
    hesitate_at: Literal["reach", "carry"] = "carry"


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


# --- the hand's pose and geometry -----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HandPose:
    """The grip point (between the pinching fingertips), opening and what it pinches."""

    grip: Vec3
    aperture: float
    """0: fingers closed on an object of ``width``; 1: wide open."""
    width: float = 0.03


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def _elbow(
    shoulder: FloatArray, wrist: FloatArray, upper: float, fore: float, pole: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Shoulder (moved forward when the wrist is out of reach: the person leans) and elbow.

    Two-bone IK: the elbow lies on the circle of points ``upper`` from the shoulder and
    ``fore`` from the wrist, on the side the ``pole`` direction points to.
    """
    d = wrist - shoulder
    dist = float(np.linalg.norm(d))
    reach = 0.97 * (upper + fore)
    if dist > reach:
        shoulder = wrist - d / dist * reach
        d, dist = wrist - shoulder, reach
    dist = max(dist, abs(upper - fore) + 1e-3)
    n = d / float(np.linalg.norm(d))
    a = (upper * upper - fore * fore + dist * dist) / (2 * dist)
    h = math.sqrt(max(upper * upper - a * a, 0.0))
    p = _unit(pole - float(pole @ n) * n)
    return shoulder, shoulder + a * n + h * p


def _v3(p: FloatArray) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def _rows(m: FloatArray) -> tuple[Vec3, Vec3, Vec3]:
    return (_v3(m[0]), _v3(m[1]), _v3(m[2]))


def arm_primitives(pose: HandPose, style: HumanStyle, table_z: float = 0.0) -> list[Primitive]:
    """Hand, forearm and upper arm for ``pose``, as renderer primitives (base frame)."""
    k = style.hand_scale
    s = style.side
    skin, sleeve = style.skin, style.sleeve
    g = np.asarray(pose.grip, dtype=np.float64)
    shoulder = style.shoulder_point()
    # Heading: from a point behind the shoulder towards the grip, so the forearm always
    # points back to the person's side of the table.
    anchor = np.array([shoulder[0] + 0.3, shoulder[1], 0.0])
    f = _unit(np.array([g[0] - anchor[0], g[1] - anchor[1], 0.0]))
    u = np.array([0.0, 0.0, 1.0])
    left = np.cross(u, f)
    thumb_dir = s * left  # a right hand seen palm-down has its thumb on its left
    gap = pose.width + max(0.0, min(1.0, pose.aperture)) * _OPEN_EXTRA_M * k
    # A lateral pinch from behind: thumb on one side face, index (and middle) on the other,
    # the palm behind and above the block, so the camera (in front) still sees the block.
    pitch = math.radians(22.0)  # knuckles lower than the wrist
    fp = f * math.cos(pitch) - u * math.sin(pitch)
    up = u * math.cos(pitch) + f * math.sin(pitch)
    palm = g + u * (0.046 * k) - f * (0.060 * k)
    rotation = np.column_stack((fp, left, up))
    prims: list[Primitive] = [
        Box(_v3(palm), (0.080 * k, 0.078 * k, 0.026 * k), skin, rotation=_rows(rotation))
    ]
    # Rounded knuckles and heel, so the palm does not read as a box.
    for along in (0.040, -0.040):
        c = palm + fp * (along * k)
        half_w = left * (0.039 * k)
        prims.append(Cylinder(_v3(c - half_w), _v3(c + half_w), 0.0125 * k, skin, sides=8))

    def finger(base: FloatArray, mid: FloatArray, tip: FloatArray, r: float) -> None:
        prims.append(Cylinder(_v3(base), _v3(mid), r, skin, sides=6))
        prims.append(Cylinder(_v3(mid), _v3(tip), r * 0.92, skin, sides=6))
        prims.append(Sphere(_v3(mid), r, skin))
        prims.append(Sphere(_v3(tip), r * 0.92, skin))

    knuckles = palm + fp * (0.042 * k) - up * (0.002 * k)
    side_gap = gap / 2
    # index, middle: pinch the far side face; ring, little: curled under the palm.
    index_tip = g - thumb_dir * (side_gap + 0.0085 * k) + f * (0.004 * k)
    middle_tip = g - thumb_dir * (side_gap + 0.009 * k) - f * (0.013 * k) - u * (0.002 * k)
    for off, r, tip in ((0.008, 0.0085, index_tip), (-0.010, 0.0090, middle_tip)):
        base = knuckles + thumb_dir * (off * k)
        mid = (base + tip) / 2 + u * (0.012 * k) - thumb_dir * (0.006 * k) + f * (0.006 * k)
        finger(base, mid, tip, r * k)
    for off, r in ((-0.026, 0.0085), (-0.038, 0.0075)):
        base = knuckles + thumb_dir * (off * k) + fp * (-0.004 * k)
        finger(
            base,
            base + f * (0.018 * k) - u * (0.012 * k),
            base + f * (0.008 * k) - u * (0.026 * k),
            r * k,
        )
    thumb_base = palm + fp * (0.005 * k) + thumb_dir * (0.040 * k) - up * (0.006 * k)
    thumb_tip = g + thumb_dir * (side_gap + 0.010 * k) - f * (0.004 * k)
    thumb_mid = (thumb_base + thumb_tip) / 2 + thumb_dir * (0.012 * k) + u * (0.006 * k)
    finger(thumb_base, thumb_mid, thumb_tip, 0.0105 * k)

    wrist = palm - fp * (0.048 * k) + up * (0.002 * k)
    pole = np.array([0.35, 0.7 * s, -1.0])
    shoulder, elbow = _elbow(shoulder, wrist, 0.30 * k, 0.27 * k, pole)
    # A forearm resting on the table would pass through the blocks in the tray.
    elbow[2] = max(float(elbow[2]), table_z + 0.06 * k)
    fore_mid = wrist + (elbow - wrist) * 0.45
    cuff = elbow + _unit(wrist - elbow) * (0.07 * k)
    prims += [
        Sphere(_v3(wrist), 0.020 * k, skin),
        Cylinder(_v3(wrist), _v3(fore_mid), 0.023 * k, skin, sides=10),
        Cylinder(_v3(fore_mid), _v3(cuff), 0.032 * k, skin, sides=10),
        Cylinder(_v3(cuff), _v3(elbow), 0.040 * k, sleeve, sides=10),
        Sphere(_v3(elbow), 0.040 * k, sleeve),
        Cylinder(_v3(elbow), _v3(shoulder), 0.046 * k, sleeve, sides=10),
    ]
    return prims


# --- what the camera sees -------------------------------------------------------------------


class ViewTest:
    """Whether any of a set of primitives projects into the image (conservative).

    Each primitive is bounded by 8 points (a box's corners; a box around a cylinder turned
    towards the camera; for a sphere, the exact bounding rectangle of its image), and the
    convex hull of their projection is tested against the image grown by ``margin_px``.
    The renderer fills those shapes or less, so a False answer means no pixel changes; a
    True answer may, for a sliver under a pixel or two wide, change none.
    """

    def __init__(self, calibration: Calibration, intrinsics: Intrinsics, margin_px: float = 1.0):
        t = calibration.T_camera_base
        self._r = t[:3, :3]
        self._t = t[:3, 3]
        self._eye = calibration.camera_position
        self._k = intrinsics
        m = margin_px
        self._lo = np.array([-0.5 - m, -0.5 - m])
        self._hi = np.array([intrinsics.width - 0.5 + m, intrinsics.height - 0.5 + m])
        self._rect = np.array(
            [
                [self._lo[0], self._lo[1]],
                [self._hi[0], self._lo[1]],
                [self._hi[0], self._hi[1]],
                [self._lo[0], self._hi[1]],
            ],
            np.float32,
        )

    def visible(self, primitives: Sequence[Primitive]) -> bool:
        """True when any of ``primitives`` may have a pixel in the image."""
        return bool(self.in_view(primitives).any())

    def in_view(self, primitives: Sequence[Primitive]) -> npt.NDArray[np.bool_]:
        """Per primitive: may it have a pixel in the image? (False: certainly not.)"""
        if not primitives:
            return np.zeros(0, np.bool_)
        hulls = _bound_points(primitives, self._eye, self._r)  # n × 8 × 3
        cam = hulls @ self._r.T + self._t
        z = cam[..., 2]
        near = np.any(z <= NEAR_M, axis=1)  # never for an arm across the table; keep it
        uv = self._k.project_points(cam)
        inside = np.all((uv >= self._lo) & (uv <= self._hi), axis=-1)
        seen: npt.NDArray[np.bool_] = near | np.any(inside, axis=1)
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        apart = np.any((hi < self._lo) | (lo > self._hi), axis=1)
        for i in np.flatnonzero(~seen & ~apart):  # straddles an edge or corner: exact test
            hull = cv2.convexHull(uv[i].astype(np.float32))
            area, _ = cv2.intersectConvexConvex(hull, self._rect)
            seen[i] = area > 0
        return seen

    def cull(self, primitives: Sequence[Primitive]) -> list[Primitive]:
        """The primitives that may show; rendering the rest would only cost time."""
        mask = self.in_view(primitives)
        return [p for p, keep in zip(primitives, mask, strict=True) if keep]


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_RING = np.array([[a, b] for a in (-1.0, 1.0) for b in (-1.0, 1.0)])


def _sphere_frustum(
    centres: FloatArray, radii: FloatArray, eye: FloatArray, r_cb: FloatArray
) -> FloatArray:
    """n × 8 × 3 points whose projection is the exact bounding rectangle of each sphere's
    image (an ellipse): the tangent planes through the optical centre, one pair per axis.

    For an image axis a (x or y) the tangent slopes t = a/z solve
    (c_a − t·c_z)² = r²(1 + t²).
    """
    c = (centres - eye) @ r_cb.T  # camera frame
    cz = c[:, 2]
    lim = np.empty((len(c), 2, 2))
    for axis in (0, 1):
        ca = c[:, axis]
        denom = np.maximum(cz * cz - radii * radii, 1e-12)  # the eye is outside the sphere
        root = radii * np.sqrt(np.maximum(ca * ca + cz * cz - radii * radii, 0.0))
        lim[:, axis, 0] = (ca * cz - root) / denom
        lim[:, axis, 1] = (ca * cz + root) / denom
    depth = np.maximum(cz - radii, NEAR_M * 1.01)
    pts = np.empty((len(c), 8, 3))
    for j, (ix, iy) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
        for near, z in enumerate((depth, cz + radii)):
            pts[:, j * 2 + near, 0] = lim[:, 0, ix] * z
            pts[:, j * 2 + near, 1] = lim[:, 1, iy] * z
            pts[:, j * 2 + near, 2] = z
    base: FloatArray = pts @ r_cb + eye
    return base


def _bound_points(prims: Sequence[Primitive], eye: FloatArray, r_cb: FloatArray) -> FloatArray:
    """n × 8 × 3: for each primitive, 8 points whose projected hull contains its image.

    Boxes: their corners. Cylinders: a box around them turned to face the camera (``eye``,
    rotation base→camera ``r_cb``), so the outline hugs the silhouette. Spheres: the exact
    bounding rectangle of their image. Vectorised by kind: this runs for every frame and in
    every visibility search.
    """
    out = np.empty((len(prims), 8, 3))
    cyl = [i for i, p in enumerate(prims) if isinstance(p, Cylinder)]
    cs = [p for p in prims if isinstance(p, Cylinder)]
    if cs:
        p0 = np.array([c.p0 for c in cs])
        p1 = np.array([c.p1 for c in cs])
        r = np.array([c.radius for c in cs])
        axis = p1 - p0
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
        # e1 across the line of sight: the silhouette's width; e2 towards the camera.
        e1 = np.cross(axis, (p0 + p1) / 2 - eye)
        norm = np.linalg.norm(e1, axis=1, keepdims=True)
        other = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        fallback = np.cross(axis, other)  # looking straight along the axis
        e1 = np.where(norm > 1e-9, e1 / np.maximum(norm, 1e-12), fallback)
        e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
        e2 = np.cross(axis, e1)
        ring = _RING[None, :, :1] * e1[:, None, :] + _RING[None, :, 1:] * e2[:, None, :]
        ring *= r[:, None, None]
        out[cyl] = np.concatenate((p0[:, None] + ring, p1[:, None] + ring), axis=1)
    sph = [i for i, p in enumerate(prims) if isinstance(p, Sphere)]
    ss = [p for p in prims if isinstance(p, Sphere)]
    if ss:
        centres = np.array([p.centre for p in ss])
        radii = np.array([p.radius for p in ss])
        out[sph] = _sphere_frustum(centres, radii, eye, r_cb)
    for i, prim in enumerate(prims):
        if isinstance(prim, Box):
            if prim.rotation is not None:
                axes = np.asarray(prim.rotation, dtype=np.float64)
            else:
                c, sn = math.cos(prim.yaw), math.sin(prim.yaw)
                axes = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            half = np.asarray(prim.size, dtype=np.float64) / 2
            out[i] = np.asarray(prim.centre) + (_CUBE * half) @ axes.T
        elif isinstance(prim, Polygon):  # its (flat) bounding box bounds it
            verts = np.asarray(prim.vertices, dtype=np.float64)
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            out[i] = lo + (_CUBE + 1) / 2 * (hi - lo)
    return out


# --- timelines ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Key:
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
    """The hand leaves its rest pose (out of view)."""
    end_t: float
    """The hand is back at rest (out of view)."""
    visible_from_t: float | None
    visible_until_t: float | None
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
class _Gesture:
    truth: ActionTruth
    keys: list[_Key]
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
        gestures: list[_Gesture],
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

    def _gesture_at(self, t: float) -> _Gesture | None:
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
        pose = HandPose(_v3(grip), aperture, g.width)
        return HandState(t, tr.index, b.phase, pose, carrying, yaw)

    def primitives(self, state: HandState) -> list[Primitive]:
        if state.pose is None:
            return []
        return arm_primitives(state.pose, self.style, self.table_z)


def _carried_pose(state: HandState, block: Block) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) of a block pinched at ``state``'s grip."""
    assert state.pose is not None
    gx, gy, gz = state.pose.grip
    return gx, gy, gz + PINCH_BELOW_TOP_M - block.height, state.block_yaw


# --- planning -------------------------------------------------------------------------------


class _Planner:
    def __init__(
        self,
        world: World,
        style: HumanStyle,
        rng: np.random.Generator,
        view: ViewTest,
        first_index: int,
    ) -> None:
        self.world = world.copy()  # the planner's own idea of where blocks end up
        self.style = style
        self.rng = rng
        self.view = view
        self.index = first_index
        self.rest = style.rest_point()
        self.table_z = world.table_z

    def duration(self, a: FloatArray, b: FloatArray, speed: float) -> float:
        d = float(np.linalg.norm(b - a))
        j = self.style.timing_jitter
        return (self.style.move_base_s + d / speed) * (1.0 + float(self.rng.uniform(-j, j)))

    def jitter(self, seconds: float) -> float:
        j = self.style.timing_jitter
        return seconds * (1.0 + float(self.rng.uniform(-j, j)))

    def move(self, step: Move, t: float) -> _Gesture:
        st = self.style
        block = self.world.block(step.block_id)
        pick = block.pose
        grip_z = self.table_z + block.height - PINCH_BELOW_TOP_M
        pick_g = np.array([pick.x, pick.y, grip_z])
        noise = self.rng.normal(0.0, 1.0, 3)
        placed = Pose2D(
            step.target.x + st.placement_sigma_m * float(noise[0]),
            step.target.y + st.placement_sigma_m * float(noise[1]),
            step.target.yaw + st.placement_yaw_sigma_rad * float(noise[2]),
        )
        place_g = np.array([placed.x, placed.y, grip_z])
        lift = np.array([0.0, 0.0, st.approach_m])
        carry_z = self.table_z + st.carry_lift_m + block.height - PINCH_BELOW_TOP_M
        keys: list[_Key] = []
        hold: tuple[float, float] | None = None

        def key(t: float, g: FloatArray, ap: float, yaw: float, phase: Phase) -> None:
            keys.append(_Key(t, _v3(g), ap, yaw, phase))

        def go(g: FloatArray, ap: float, yaw: float, phase: Phase, speed: float) -> float:
            t1 = keys[-1].t + self.duration(np.asarray(keys[-1].grip), g, speed)
            key(t1, g, ap, yaw, phase)
            return t1

        def wait(seconds: float, ap: float, yaw: float, phase: Phase) -> float:
            t1 = keys[-1].t + seconds
            key(t1, np.asarray(keys[-1].grip), ap, yaw, phase)
            return t1

        yaw0 = pick.yaw
        key(t, self.rest, 0.3, yaw0, "absent")
        above_pick = pick_g + lift
        if step.hesitate_s > 0 and step.hesitate_at == "reach":
            # Stop over the table short of the block: a person making up their mind.
            stop = above_pick + (self.rest - above_pick) * 0.35
            stop[2] = max(stop[2], above_pick[2] + 0.03)
            h0 = go(stop, 0.8, yaw0, "reach", st.reach_speed_m_s)
            hold = (h0, wait(step.hesitate_s, 0.8, yaw0, "hold"))
        go(above_pick, 1.0, yaw0, "reach", st.reach_speed_m_s)
        go(pick_g, 1.0, yaw0, "reach", st.fine_speed_m_s)
        grasp_t = wait(self.jitter(st.grasp_s), 0.0, yaw0, "grasp")
        lifted = np.array([pick.x, pick.y, carry_z])
        go(lifted, 0.0, yaw0, "carry", st.fine_speed_m_s)
        above_place = np.array([placed.x, placed.y, carry_z])
        if step.hesitate_s > 0 and step.hesitate_at == "carry":
            mid = (lifted + above_place) / 2
            mid[2] += 0.02
            yaw_mid = (yaw0 + placed.yaw) / 2
            h0 = go(mid, 0.0, yaw_mid, "carry", st.reach_speed_m_s)
            hold = (h0, wait(step.hesitate_s, 0.0, yaw_mid, "hold"))
        go(above_place, 0.0, placed.yaw, "carry", st.reach_speed_m_s)
        release_t = go(place_g, 0.0, placed.yaw, "place", st.fine_speed_m_s)
        wait(self.jitter(st.release_s), 1.0, placed.yaw, "release")
        go(place_g + lift, 1.0, placed.yaw, "retreat", st.fine_speed_m_s)
        end_t = go(self.rest, 0.3, placed.yaw, "retreat", st.reach_speed_m_s)

        self.world.move_block(step.block_id, placed)
        truth = ActionTruth(
            index=self.index,
            kind="move",
            start_t=t,
            end_t=end_t,
            visible_from_t=None,
            visible_until_t=None,
            block_id=step.block_id,
            symbol=block.symbol,
            grasp_t=grasp_t,
            release_t=release_t,
            hold=hold,
            pick=pick,
            target=step.target,
            placed=placed,
            world_changed=True,
        )
        self.index += 1
        return _Gesture(truth, keys, width=block.size)

    def hover(self, step: Hover, t: float) -> _Gesture:
        st = self.style
        p1 = np.array([step.at[0], step.at[1], self.table_z + step.height_m])
        angle = float(self.rng.uniform(0, 2 * math.pi))
        p2 = p1 + step.drift_m * np.array([math.cos(angle), math.sin(angle), 0.0])
        keys = [_Key(t, _v3(self.rest), 0.3, 0.0, "absent")]
        t1 = t + self.duration(self.rest, p1, st.reach_speed_m_s)
        keys.append(_Key(t1, _v3(p1), 0.6, 0.0, "hover"))
        t2 = t1 + step.hold_s
        keys.append(_Key(t2, _v3(p1), 0.6, 0.0, "hold"))
        t3 = t2 + self.duration(p1, p2, st.fine_speed_m_s)
        keys.append(_Key(t3, _v3(p2), 0.6, 0.0, "hover"))
        t4 = t3 + self.duration(p2, self.rest, st.reach_speed_m_s)
        keys.append(_Key(t4, _v3(self.rest), 0.3, 0.0, "retreat"))
        truth = ActionTruth(
            index=self.index,
            kind="hover",
            start_t=t,
            end_t=t4,
            visible_from_t=None,
            visible_until_t=None,
            hold=(t1, t2),
        )
        self.index += 1
        return _Gesture(truth, keys)


def _visible_span(
    timeline: HumanTimeline, view: ViewTest, t0: float, t1: float
) -> tuple[float, float] | None:
    """First and last instant in [t0, t1] at which the arm is in view (to 1 ms).

    A coarse scan finds a visible sample, bisection sharpens both ends. A gesture enters and
    leaves once (reaches are monotonic), so the span is one interval.
    """

    def seen(t: float) -> bool:
        return view.visible(timeline.primitives(timeline.state(t)))

    step = 0.04
    samples = np.arange(t0, t1 + step, step)
    hits = [float(t) for t in samples if t < t1 and seen(float(t))]
    if not hits:
        return None

    def edge(outside: float, inside: float) -> float:
        while abs(inside - outside) > 5e-4:
            mid = (inside + outside) / 2
            if seen(mid):
                inside = mid
            else:
                outside = mid
        return inside

    first = edge(max(hits[0] - step, t0), hits[0])
    last = edge(min(hits[-1] + step, t1), hits[-1])
    return first, last


def plan_human(
    world: World,
    steps: Sequence[Step],
    view: ViewTest,
    *,
    style: HumanStyle | None = None,
    seed: int | Sequence[int] = 0,
    start_t: float = 0.0,
    first_index: int = 0,
    scenario_id: str = "",
) -> HumanTimeline:
    """Plan ``steps`` against ``world`` (not modified) from ``start_t``; seeded.

    The first gesture starts after ``style.lead_in_s``, gestures are ``style.idle_s`` apart
    (plus any :class:`Pause`), and the timeline ends ``style.tail_s`` after the last one.
    Raises ValueError when the style's rest pose is in view or a step names a missing block.
    """
    style = style or HumanStyle()
    rng = np.random.default_rng([*_key(seed), 72])
    planner = _Planner(world, style, rng, view, first_index)
    rest_pose = HandPose(_v3(style.rest_point()), 0.3)
    if view.visible(arm_primitives(rest_pose, style, world.table_z)):
        raise ValueError(f"HumanStyle.rest {style.rest} is in the camera's view")
    t = start_t + style.lead_in_s
    gestures: list[_Gesture] = []
    for step in steps:
        if isinstance(step, Pause):
            t += step.seconds
            continue
        if gestures:
            t += float(rng.uniform(*style.idle_s))
        if isinstance(step, Move):
            if step.block_id not in planner.world.blocks:
                raise ValueError(f"Move: no block {step.block_id} in the world")
            gesture = planner.move(step, t)
        else:
            gesture = planner.hover(step, t)
        gestures.append(gesture)
        t = gesture.truth.end_t
    end_t = t + style.tail_s
    timeline = HumanTimeline(
        gestures, start_t, end_t, style, world.table_z, rng.uniform(0, 2 * math.pi, 3)
    )
    for g in gestures:
        span = _visible_span(timeline, view, g.truth.start_t, g.truth.end_t)
        g.truth = _with(
            g.truth,
            visible_from_t=None if span is None else span[0],
            visible_until_t=None if span is None else span[1],
            scenario_id=scenario_id,
        )
    return timeline


def _key(seed: int | Sequence[int]) -> list[int]:
    return [seed] if isinstance(seed, int) else list(seed)


def _with(truth: ActionTruth, **changes: object) -> ActionTruth:
    return replace(truth, **changes)  # type: ignore[arg-type]


def steps_for(
    actions: Sequence[tuple[int, Pose2D]],
    style: HumanStyle,
    seed: int | Sequence[int] = 0,
) -> list[Step]:
    """Moves for (block id, target) pairs; each hesitates with ``style.hesitation_prob``."""
    rng = np.random.default_rng([*_key(seed), 73])
    steps: list[Step] = []
    for block_id, target in actions:
        hesitate = 0.0
        where: Literal["reach", "carry"] = "carry"
        if rng.random() < style.hesitation_prob:
            hesitate = float(rng.uniform(*style.hesitation_s))
            where = "reach" if rng.random() < 0.5 else "carry"
        steps.append(Move(block_id, target, hesitate, where))
    return steps


# --- playing a timeline into a world --------------------------------------------------------


class HumanActor:
    """Applies a timeline's effect on the world, incrementally, as time advances."""

    def __init__(self, timeline: HumanTimeline) -> None:
        self.timeline = timeline
        self._t = -math.inf
        self._grasped: set[int] = set()
        self._done: set[int] = set()
        self.missed: list[int] = []
        """Indices of moves whose block was not where expected (the hand closed on air)."""

    def advance(self, world: World, t: float) -> HandState:
        """Bring ``world`` to time ``t`` (never backwards) and return the hand's state."""
        if t < self._t:
            raise ValueError(f"the human cannot go back in time ({t} < {self._t})")
        self._t = t
        for a in self.timeline.actions:
            if a.kind != "move" or a.index in self._done or a.grasp_t is None or t < a.grasp_t:
                continue
            assert a.block_id is not None and a.placed is not None and a.pick is not None
            block = world.blocks.get(a.block_id)
            if a.index not in self._grasped:
                self._grasped.add(a.index)
                if block is None or math.hypot(block.x - a.pick.x, block.y - a.pick.y) > (
                    _MISS_TOLERANCE_M
                ):
                    self.missed.append(a.index)
                    self._done.add(a.index)
                    continue
            if block is None:
                self._done.add(a.index)
                continue
            assert a.release_t is not None
            if t >= a.release_t:
                world.move_block(a.block_id, a.placed)
                self._done.add(a.index)
        state = self.timeline.state(t)
        if state.carrying is not None and state.action not in self._done:
            block = world.blocks.get(state.carrying)
            if block is not None:
                block.x, block.y, block.z, block.yaw = _carried_pose(state, block)
        return state
