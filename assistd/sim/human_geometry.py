"""The person's hand, forearm and upper arm as renderer primitives, for one hand pose.

A palm with rounded knuckles and heel, four fingers and a thumb pinching the block's side
faces from behind (so the camera in front still sees the block), a wrist, a forearm and a
sleeved upper arm whose elbow comes from two-bone IK off a shoulder out of view; about 30
primitives. See docs/simulator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from assistd.sim.human import HumanStyle
from assistd.sim.primitives import Box, Cylinder, Primitive, Sphere, Vec3

FloatArray = npt.NDArray[np.float64]

PINCH_BELOW_TOP_M = 0.012
"""The fingertips pinch a block this far below its top face."""
_OPEN_EXTRA_M = 0.035
"""How much wider than the object the fingertips are with the hand fully open."""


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


def vec3(p: FloatArray) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def _rows(m: FloatArray) -> tuple[Vec3, Vec3, Vec3]:
    return (vec3(m[0]), vec3(m[1]), vec3(m[2]))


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
        Box(vec3(palm), (0.080 * k, 0.078 * k, 0.026 * k), skin, rotation=_rows(rotation))
    ]
    # Rounded knuckles and heel, so the palm does not read as a box.
    for along in (0.040, -0.040):
        c = palm + fp * (along * k)
        half_w = left * (0.039 * k)
        prims.append(Cylinder(vec3(c - half_w), vec3(c + half_w), 0.0125 * k, skin, sides=8))

    def finger(base: FloatArray, mid: FloatArray, tip: FloatArray, r: float) -> None:
        prims.append(Cylinder(vec3(base), vec3(mid), r, skin, sides=6))
        prims.append(Cylinder(vec3(mid), vec3(tip), r * 0.92, skin, sides=6))
        prims.append(Sphere(vec3(mid), r, skin))
        prims.append(Sphere(vec3(tip), r * 0.92, skin))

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
        Sphere(vec3(wrist), 0.020 * k, skin),
        Cylinder(vec3(wrist), vec3(fore_mid), 0.023 * k, skin, sides=10),
        Cylinder(vec3(fore_mid), vec3(cuff), 0.032 * k, skin, sides=10),
        Cylinder(vec3(cuff), vec3(elbow), 0.040 * k, sleeve, sides=10),
        Sphere(vec3(elbow), 0.040 * k, sleeve),
        Cylinder(vec3(elbow), vec3(shoulder), 0.046 * k, sleeve, sides=10),
    ]
    return prims
