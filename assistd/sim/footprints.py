"""Rectangles and convex polygons on the table, as N×2 corner arrays in the base frame.

Block and finger footprints are rectangles; :func:`separation` is the separating-axis
overlap test the world uses to push blocks apart and settle dropped ones.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def rect_corners(x: float, y: float, yaw: float, length: float, width: float) -> FloatArray:
    """Corners of a rectangle ``length`` along ``yaw`` and ``width`` across, CCW from above."""
    c, s = math.cos(yaw), math.sin(yaw)
    along = np.array([c, s]) * (length / 2)
    across = np.array([-s, c]) * (width / 2)
    centre = np.array([x, y])
    return np.array(
        [
            centre - along - across,
            centre + along - across,
            centre + along + across,
            centre - along + across,
        ]
    )


def separation(a: FloatArray, b: FloatArray) -> FloatArray | None:
    """Minimum translation that moves convex polygon ``a`` out of ``b`` (None if disjoint).

    Separating-axis test over both polygons' edge normals.
    """
    best: FloatArray | None = None
    best_depth = math.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack((edges[:, 1], -edges[:, 0]))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        for n in normals:
            pa, pb = a @ n, b @ n
            forward = float(pb.max() - pa.min())  # move a along +n by this much
            backward = float(pa.max() - pb.min())  # or along -n by this much
            if forward <= 0 or backward <= 0:
                return None  # a separating axis: no overlap
            depth, sign = (forward, 1.0) if forward <= backward else (backward, -1.0)
            if depth < best_depth:
                best_depth, best = depth, n * depth * sign
    return best
