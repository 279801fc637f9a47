"""The table plane and heights above it, from one aligned RGB-D frame.

Everything the segmenters and the object map need from depth is computed here once per frame:
the table plane fitted by RANSAC on back-projected depth and refined by least squares, the
height of every pixel above it, and the conversions between pixels, the camera frame and
coordinates on the plane.

The plane is written ``n·p + d = 0`` in the camera frame (metres) with the unit normal ``n``
pointing towards the camera, so ``d > 0`` is the camera's height above the table and
``n·p + d`` is the height of a point ``p``. The calibration's table plane is the *prior*: a
hypothesis tilted more than ``max_tilt_deg`` from it is not the table (a block's top or a box
face), and where too little depth is valid to fit anything the prior is used as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger
from assistd.perception.arrays import F32, F64, BoolArray
from assistd.types import Frame, Intrinsics

_log = get_logger("assistd.perception.geometry")

_SAMPLE_STRIDE = 8
"""Every 8th pixel in each direction feeds the fit: ~4 800 points at 640×480, plenty for a
plane that covers most of the image."""
_SCORE_POINTS = 768
"""Hypotheses are scored on a random subset (the table is most of the image, so its inlier
share is estimated well from a few hundred points); the refinement uses all samples."""
_MIN_POINTS = 200


@dataclass(frozen=True, slots=True)
class TablePlane:
    """``n·p + d = 0`` in the camera frame; ``n`` unit, towards the camera (``d > 0``)."""

    normal: tuple[float, float, float]
    offset: float
    inlier_rms_m: float = 0.0
    source: str = "ransac"
    """``ransac`` (fitted on this frame) or ``prior`` (the calibration's, too little depth)."""

    @classmethod
    def from_calibration(cls, calibration: Calibration) -> TablePlane:
        """The calibrated table (base z = ``table_z``) expressed in the camera frame."""
        rotation = calibration.T_base_camera[:3, :3]
        normal = rotation.T @ np.array([0.0, 0.0, 1.0])  # base +z seen from the camera
        on_table = calibration.base_to_camera((0.0, 0.0, calibration.table_z))
        offset = -float(normal @ on_table)
        return cls._oriented(normal, offset, 0.0, "prior")

    @classmethod
    def _oriented(cls, normal: F64, offset: float, rms: float, source: str) -> TablePlane:
        n = normal / np.linalg.norm(normal)
        if offset < 0:  # the camera must be on the positive side
            n, offset = -n, -offset
        return cls((float(n[0]), float(n[1]), float(n[2])), float(offset), float(rms), source)

    @property
    def n(self) -> F64:
        return np.asarray(self.normal, dtype=np.float64)

    def height(self, points_cam: npt.ArrayLike) -> F64:
        """Height above the table (metres) of camera-frame points (…×3)."""
        p = np.asarray(points_cam, dtype=np.float64)
        result: F64 = p @ self.n + self.offset
        return result

    def tilt_deg(self, other: TablePlane) -> float:
        cos = float(np.clip(abs(self.n @ other.n), -1.0, 1.0))
        return math.degrees(math.acos(cos))

    def basis(self) -> tuple[F64, F64, F64]:
        """An orthonormal frame on the plane: origin (the camera's foot), e1, e2.

        ``e1`` is the camera's x axis projected onto the plane, so plane coordinates keep the
        image's left-right sense; ``e2 = n × e1``.
        """
        return _basis(self.normal, self.offset)

    def to_plane(self, points_cam: npt.ArrayLike) -> F64:
        """Camera-frame points (…×3) → plane coordinates (…×2, metres)."""
        origin, e1, e2 = self.basis()
        p = np.asarray(points_cam, dtype=np.float64) - origin
        return np.stack((p @ e1, p @ e2), axis=-1)

    def from_plane(self, uv: npt.ArrayLike, height: npt.ArrayLike = 0.0) -> F64:
        """Plane coordinates (…×2) at ``height`` above the table → camera-frame points (…×3)."""
        origin, e1, e2 = self.basis()
        q = np.asarray(uv, dtype=np.float64)
        h = np.asarray(height, dtype=np.float64)[..., None]
        result: F64 = origin + q[..., :1] * e1 + q[..., 1:2] * e2 + h * self.n
        return result


@lru_cache(maxsize=16)
def _basis(normal: tuple[float, float, float], offset: float) -> tuple[F64, F64, F64]:
    n = np.asarray(normal, dtype=np.float64)
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    origin = -offset * n
    for v in (origin, e1, e2):
        v.setflags(write=False)  # shared by every caller of the cache
    return origin, e1, e2


@lru_cache(maxsize=8)
def pixel_rays(intrinsics: Intrinsics) -> tuple[F32, F32]:
    """Per-column x/z and per-row y/z of the pinhole rays (cached per intrinsics)."""
    k = intrinsics
    rx = ((np.arange(k.width, dtype=np.float64) - k.ppx) / k.fx).astype(np.float32)
    ry = ((np.arange(k.height, dtype=np.float64) - k.ppy) / k.fy).astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


@lru_cache(maxsize=4)
def pixel_ray_grid(intrinsics: Intrinsics) -> F32:
    """H×W×3 rays (z = 1) of every pixel through the lens' distortion (cached per intrinsics):
    a distorted camera's rays do not split into a column and a row part."""
    k = intrinsics
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    grid = k.rays(u, v).astype(np.float32)
    grid.setflags(write=False)
    return grid


def backproject(
    intrinsics: Intrinsics, u: npt.ArrayLike, v: npt.ArrayLike, z: npt.ArrayLike
) -> F64:
    """Pixels (u, v) with z-depth ``z`` (metres) → camera-frame points (…×3), through the
    lens' distortion (:meth:`Intrinsics.deproject_pixels`)."""
    return intrinsics.deproject_pixels(u, v, z)


def intersect_plane(
    intrinsics: Intrinsics,
    plane: TablePlane,
    u: npt.ArrayLike,
    v: npt.ArrayLike,
    height: npt.ArrayLike,
) -> F64:
    """Where the rays through pixels (u, v) meet the plane ``height`` above the table (…×3;
    one height for all, or one per pixel: then a pixel's measured height gives its point).

    This needs no depth, so a region whose depth dropped out can still be placed in 3D once
    its height is known.
    """
    n = plane.n
    rays = intrinsics.rays(u, v)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (np.asarray(height, dtype=np.float64) - plane.offset) / denom
    return backproject(intrinsics, u, v, np.where(z > 0, z, np.nan))


def fit_table_plane(
    frame: Frame,
    prior: TablePlane,
    *,
    inlier_m: float = 0.005,
    iterations: int = 64,
    max_tilt_deg: float = 12.0,
    seed: int = 0,
) -> TablePlane:
    """RANSAC on a regular subsample of the back-projected depth, then least squares.

    The best hypothesis is the one with most inliers among those within ``max_tilt_deg`` of
    the prior; it is refined twice by a total-least-squares fit (SVD) of its inliers with a
    shrinking threshold. Seeded, so the same frame gives the same plane.
    """
    s = _SAMPLE_STRIDE
    depth = frame.depth[s // 2 :: s, s // 2 :: s]
    vv, uu = np.nonzero(depth)
    if vv.size < _MIN_POINTS:
        _log.debug("too little depth for a table fit; using the calibrated plane", n=vv.size)
        return prior
    z = depth[vv, uu].astype(np.float64) * frame.depth_scale
    points = backproject(frame.intrinsics, uu * s + s // 2, vv * s + s // 2, z)

    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(points), size=(iterations, 3))
    scoring = points[rng.integers(0, len(points), size=min(_SCORE_POINTS, len(points)))]
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals[ok] /= norms[ok, None]
    tilt_ok = np.abs(normals @ prior.n) >= math.cos(math.radians(max_tilt_deg))
    ok &= tilt_ok
    if not ok.any():
        return prior
    normals, a = normals[ok], a[ok]
    offsets = -np.einsum("ij,ij->i", normals, a)
    # Inlier counts of every hypothesis at once: points × hypotheses distances.
    counts = (np.abs(scoring @ normals.T + offsets) < inlier_m).sum(axis=0)
    best = int(np.argmax(counts))
    normal, offset = normals[best], float(offsets[best])
    inliers = np.abs(points @ normal + offset) < inlier_m
    for threshold in (inlier_m, inlier_m * 0.6):
        if inliers.sum() < _MIN_POINTS // 2:
            break
        normal, offset = _least_squares(points[inliers])
        inliers = np.abs(points @ normal + offset) < threshold
    residual = points[inliers] @ normal + offset
    rms = float(np.sqrt(np.mean(residual**2))) if residual.size else 0.0
    plane = TablePlane._oriented(normal, offset, rms, "ransac")
    if plane.tilt_deg(prior) > max_tilt_deg:  # the refinement drifted onto something else
        return prior
    return plane


def _least_squares(points: F64) -> tuple[F64, float]:
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal: F64 = vt[2]
    return normal, -float(normal @ centroid)


@dataclass(frozen=True, slots=True, eq=False)
class SceneGeometry:
    """One frame's table plane and per-pixel height above it."""

    plane: TablePlane
    height_m: F32
    """H×W height above the table, metres; NaN where depth is missing."""
    valid: BoolArray
    """H×W: the pixel has depth."""
    intrinsics: Intrinsics

    @classmethod
    def measure(cls, frame: Frame, plane: TablePlane) -> SceneGeometry:
        """Heights of every pixel: h = z·(n·ray) + d, from two cached ray vectors."""
        n = plane.normal
        if frame.intrinsics.distorted:
            n_dot_ray = pixel_ray_grid(frame.intrinsics) @ np.asarray(n, np.float32)
        else:
            rx, ry = pixel_rays(frame.intrinsics)
            column = np.float32(n[0]) * rx
            row = np.float32(n[1]) * ry + np.float32(n[2])
            n_dot_ray = column[None, :] + row[:, None]
        valid = frame.depth > 0
        height = frame.depth_m()
        height *= n_dot_ray
        height += np.float32(plane.offset)
        np.copyto(height, np.float32(np.nan), where=~valid)
        return cls(plane, height, valid, frame.intrinsics)


def measure_scene(
    frame: Frame, prior: TablePlane, inlier_m: float, max_tilt_deg: float
) -> SceneGeometry:
    """Fit the frame's table plane and measure every pixel's height above it."""
    plane = fit_table_plane(frame, prior, inlier_m=inlier_m, max_tilt_deg=max_tilt_deg)
    return SceneGeometry.measure(frame, plane)
