"""Extra geometry the renderer draws beside the table and blocks: boxes, cylinders, spheres,
polygons and textured quads, in the base frame.

The scripted hand, the arm and the hand-eye marker are built from these; they share the
renderer's z-buffer with the table and the blocks (see :mod:`assistd.sim.render`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

BGR = tuple[int, int, int]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Box:
    """An oriented box, base frame. ``rotation`` (3×3, columns = box axes) wins over ``yaw``."""

    centre: Vec3
    size: Vec3
    color: BGR
    yaw: float = 0.0
    rotation: tuple[Vec3, Vec3, Vec3] | None = None


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A cylinder between two end points (rendered as a ``sides``-gon prism with caps)."""

    p0: Vec3
    p1: Vec3
    radius: float
    color: BGR
    sides: int = 14


@dataclass(frozen=True, slots=True)
class Sphere:
    """A sphere, shaded per pixel (fingertips, knuckles, joints)."""

    centre: Vec3
    radius: float
    color: BGR


@dataclass(frozen=True, slots=True)
class Polygon:
    """A planar convex polygon, visible from both sides (a palm, a sheet)."""

    vertices: tuple[Vec3, ...]
    color: BGR


@dataclass(frozen=True, slots=True, eq=False)
class TexturedQuad:
    """A planar quadrilateral with an image on its front (a printed marker, a label).

    ``corners`` are the texture's top-left, top-right, bottom-right and bottom-left corners
    in the base frame; the front is the side from which they run clockwise (the texture reads
    upright). It is mapped by the exact plane-to-image homography (``cv2.warpPerspective``,
    area-downsampled first so its edges are anti-aliased), with per-pixel depth from its plane;
    seen from behind it is a plain ``back_color`` plate (None: invisible from behind).
    """

    corners: tuple[Vec3, Vec3, Vec3, Vec3]
    texture: npt.NDArray[np.uint8]
    """H×W×3 BGR or H×W grey, uint8, unlit (shading is applied per face)."""
    back_color: BGR | None = (96, 96, 96)


Primitive = Box | Cylinder | Sphere | Polygon | TexturedQuad
