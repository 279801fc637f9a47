"""Primitives as the renderer fills them: convex planar faces with outward normals.

A box is its six quads, a cylinder a prism of ``sides`` quads with two caps; the renderer
culls back faces and rasterises the rest (see :mod:`assistd.sim.render`).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

from assistd.sim.primitives import Box, Cylinder

FloatArray = npt.NDArray[np.float64]

Face = tuple[FloatArray, FloatArray]
"""Vertices (N×3, base frame) and the outward unit normal."""


CUBE_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
"""The corners of the cube [-1, 1]³; index bits: 4 = +x, 2 = +y, 1 = +z."""


def box_axes(box: Box) -> FloatArray:
    """3×3: the box's own axes (``rotation`` when given, else turned ``yaw`` about z)."""
    if box.rotation is not None:
        return np.asarray(box.rotation, dtype=np.float64)
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_corners(box: Box, axes: FloatArray | None = None) -> FloatArray:
    """8×3: the box's corners, base frame, indexed as :data:`CUBE_CORNERS` in its own ``axes``."""
    if axes is None:
        axes = box_axes(box)
    half = np.asarray(box.size, dtype=np.float64) / 2
    corners: FloatArray = np.asarray(box.centre) + (CUBE_CORNERS * half) @ axes.T
    return corners


def box_faces(box: Box) -> list[Face]:
    axes = box_axes(box)
    corners = box_corners(box, axes)
    # Corner index bits: 4 = +x, 2 = +y, 1 = +z (in the box's own axes).
    quads = [
        ((0, 1, 3, 2), -axes[:, 0]),
        ((4, 5, 7, 6), axes[:, 0]),
        ((0, 1, 5, 4), -axes[:, 1]),
        ((2, 3, 7, 6), axes[:, 1]),
        ((0, 2, 6, 4), -axes[:, 2]),
        ((1, 3, 7, 5), axes[:, 2]),
    ]
    return [(corners[list(q)], n) for q, n in quads]


def cylinder_faces(cyl: Cylinder) -> list[Face]:
    p0, p1 = np.asarray(cyl.p0, dtype=np.float64), np.asarray(cyl.p1, dtype=np.float64)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return []
    axis /= length
    helper = (1.0, 0.0, 0.0) if abs(axis[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = _cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = _cross(axis, e1)
    cos_t, sin_t, cos_m, sin_m = _ring(max(cyl.sides, 3))
    ring = cyl.radius * (np.outer(cos_t, e1) + np.outer(sin_t, e2))
    radial = np.outer(cos_m, e1) + np.outer(sin_m, e2)
    bottom, top = p0 + ring, p1 + ring
    # Side i: bottom i, bottom i+1, top i+1, top i (n×4×3 in one go: the arm has ~7 a frame).
    quads = np.stack((bottom, np.roll(bottom, -1, 0), np.roll(top, -1, 0), top), axis=1)
    faces: list[Face] = list(zip(quads, radial, strict=True))
    faces.append((bottom, -axis))
    faces.append((top, axis))
    return faces


@functools.cache
def _ring(n: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """cos and sin of a ``n``-gon's vertex angles and of its sides' mid-angles."""
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    mid = theta + np.pi / n
    return np.cos(theta), np.sin(theta), np.cos(mid), np.sin(mid)


def _cross(a: FloatArray, b: FloatArray | tuple[float, float, float]) -> FloatArray:
    """``np.cross`` of two 3-vectors, the same products and differences without its
    per-call overhead (the arm's cylinders call it twice each, every frame)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def newell_normal(verts: FloatArray) -> FloatArray:
    """Unit normal of a planar polygon, right-handed in the vertex order."""
    nxt = np.roll(verts, -1, axis=0)
    n = np.array(
        [
            np.sum((verts[:, 1] - nxt[:, 1]) * (verts[:, 2] + nxt[:, 2])),
            np.sum((verts[:, 2] - nxt[:, 2]) * (verts[:, 0] + nxt[:, 0])),
            np.sum((verts[:, 0] - nxt[:, 0]) * (verts[:, 1] + nxt[:, 1])),
        ]
    )
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0 else n
