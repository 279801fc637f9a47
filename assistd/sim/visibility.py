"""Whether renderer primitives can show in the camera image: a conservative projection test.

"Not visible" guarantees that drawing them changes no pixel, so a frame in which the person's
arm is out of view equals the hand-free render, noise included; the scene also culls what
cannot show before rendering. See docs/simulator.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.sim.faces import CUBE_CORNERS, box_corners
from assistd.sim.primitives import Box, Cylinder, Polygon, Primitive, Sphere
from assistd.sim.render import NEAR_M
from assistd.types import Intrinsics

FloatArray = npt.NDArray[np.float64]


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
            out[i] = box_corners(prim)
        elif isinstance(prim, Polygon):  # its (flat) bounding box bounds it
            verts = np.asarray(prim.vertices, dtype=np.float64)
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            out[i] = lo + (CUBE_CORNERS + 1) / 2 * (hi - lo)
    return out
