"""The calibration marker on the gripper: its geometry, its printed image, finding it in frames.

Conventions (OpenCV's): the marker frame has x to the right of the printed marker, y up and z
out of the printed face, origin at its centre; corners are listed top-left, top-right,
bottom-right, bottom-left, as ``cv2.aruco`` reports them and ``cv2.SOLVEPNP_IPPE_SQUARE``
wants them. Lengths are metres, pixels have their centres at integer coordinates.

Finding the marker: ``cv2.aruco.ArucoDetector`` finds it and its id; the corners are then
refined by fitting a straight line to each outer edge of the black square (where the image
crosses halfway between the black border and the white margin around it) and intersecting
neighbouring lines. Measured on the simulator's blurred, noisy 640×480 frames of a 40 mm
marker at 0.4–0.5 m, OpenCV's own refinements are biased: ``CORNER_REFINE_SUBPIX`` puts the
corners ~0.2 px inside the square (the marker looks 0.5 % smaller: ~2 mm too far away), and
``CORNER_REFINE_APRILTAG`` ~0.45 px down and right; the edge fit is unbiased under any
symmetric blur, since a blurred straight step still crosses its half level on the edge.
The edges are straight lines only for an undistorted image: frames whose intrinsics distort
(any librealsense model, see :class:`~assistd.types.Intrinsics`; the D435i colour stream's
coefficients are zero) are first resampled into the ideal pinhole camera with the same camera
matrix, through the intrinsics' own projection rather than OpenCV's distortion models (which
cannot express librealsense's modified/inverse Brown-Conrady or F-theta ones).

Several frames per pose are combined by averaging their refined corners (the arm stands
still), which lowers the image noise; the pose is ``cv2.solvePnP`` (IPPE_SQUARE) on the
averaged corners with the frame's intrinsics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.arms.base import Pose
from assistd.config import MarkerConfig
from assistd.errors import CalibrationError
from assistd.types import Frame, Intrinsics

Matrix = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

_MARGIN_CELLS = 1
"""White margin printed around the marker, in marker cells (the edge fit looks into it)."""
_EDGE_SPAN = (0.15, 0.85)
"""Part of each side sampled for the edge fit: the blur rounds the corners themselves."""
_MIN_CONTRAST = 25.0
"""Grey levels between the black border and the white margin for an edge sample to count."""


class MarkerNotFound(CalibrationError):
    """The marker was not seen (or not clearly enough) in the frames of one pose."""


@dataclass(frozen=True, eq=False)
class MarkerSpec:
    """Which marker, how big, and where it sits on the gripper."""

    dictionary: str
    marker_id: int
    size_m: float
    """Edge of the black square."""
    T_tcp_marker: Matrix
    """4×4, metres: the marker frame in the TCP frame (the configured mount, a prior)."""

    @classmethod
    def from_config(cls, config: MarkerConfig) -> MarkerSpec:
        mount = Pose(*config.offset_mm, *config.rotation_deg).matrix()
        mount[:3, 3] /= 1000.0
        spec = cls(config.dictionary, config.id, config.size_mm / 1000.0, mount)
        spec.aruco_dictionary()  # fail now on an id the dictionary lacks
        return spec

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        count = int(dictionary.bytesList.shape[0])
        if not 0 <= self.marker_id < count:
            raise CalibrationError(
                f"handeye.marker.id {self.marker_id}: {self.dictionary} has ids 0–{count - 1}"
            )
        return dictionary

    @property
    def cells(self) -> int:
        """Cells across the marker, its black border included."""
        return int(self.aruco_dictionary().markerSize) + 2

    @property
    def plate_m(self) -> float:
        """Edge of the printed square: the marker and its white margin."""
        return self.size_m * (self.cells + 2 * _MARGIN_CELLS) / self.cells

    def object_points(self) -> Matrix:
        """The 4 corners in the marker frame (4×3, metres), in detection order."""
        h = self.size_m / 2
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def image(self, px_per_cell: int = 32) -> U8:
        """The printed square (grey, white margin included), ``px_per_cell`` per cell."""
        inner = cv2.aruco.generateImageMarker(
            self.aruco_dictionary(), self.marker_id, self.cells * px_per_cell
        )
        pad = _MARGIN_CELLS * px_per_cell
        padded = cv2.copyMakeBorder(inner, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        return cast(U8, padded)

    def __str__(self) -> str:
        return f"{self.dictionary} id {self.marker_id} ({self.size_m * 1000:.1f} mm)"


@dataclass(frozen=True, eq=False)
class MarkerObservation:
    """The marker's pose in the camera frame at one robot pose."""

    T_cam_marker: Matrix
    """4×4, metres."""
    corners: Matrix
    """4×2 pixels (refined, averaged over the frames), undistorted."""
    reprojection_px: float
    """RMS distance between the corners and the solved pose's projection of them."""
    frames: int
    """Frames the marker was found in (and averaged over)."""
    intrinsics: Intrinsics


class MarkerDetector:
    """Finds one configured marker in frames and estimates its pose."""

    def __init__(self, spec: MarkerSpec) -> None:
        self.spec = spec
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(spec.aruco_dictionary(), params)

    def corners(self, frame: Frame) -> Matrix:
        """The refined corners (4×2, undistorted pixels) in one frame; MarkerNotFound if the
        marker is not there, is there twice, or its edges cannot be fitted."""
        gray = cast(U8, cv2.cvtColor(frame.color, cv2.COLOR_BGR2GRAY))
        k = frame.intrinsics
        if k.distorted:
            map_x, map_y = _undistort_maps(k)
            gray = cast(U8, cv2.remap(gray, map_x, map_y, cv2.INTER_LINEAR))
        found, ids, _rejected = self._detector.detectMarkers(gray)
        seen = [] if ids is None else [int(i) for i in np.asarray(ids).ravel()]
        hits = [
            np.asarray(c, np.float64).reshape(4, 2)
            for c, i in zip(found, seen, strict=True)
            if i == self.spec.marker_id
        ]
        if not hits:
            others = f" (other ids seen: {sorted(set(seen))})" if seen else ""
            raise MarkerNotFound(f"marker {self.spec} not found{others}")
        if len(hits) > 1:
            raise MarkerNotFound(f"marker id {self.spec.marker_id} seen {len(hits)} times")
        refined = refine_corners(gray, hits[0], self.spec.cells)
        if refined is None:
            raise MarkerNotFound(f"marker {self.spec}: its edges could not be fitted")
        return refined

    def observe(self, frames: Sequence[Frame]) -> MarkerObservation:
        """The marker's pose from the frames of one robot pose (corners averaged).

        The marker must be found in at least half of the frames; otherwise MarkerNotFound
        with the reason of the first miss."""
        if not frames:
            raise MarkerNotFound("no frames")
        found: list[Matrix] = []
        misses: list[str] = []
        for frame in frames:
            try:
                found.append(self.corners(frame))
            except MarkerNotFound as exc:
                misses.append(str(exc))
        if len(found) * 2 < len(frames):
            raise MarkerNotFound(f"{misses[0]} in {len(misses)} of {len(frames)} frames")
        corners = np.mean(found, axis=0)
        k = frames[0].intrinsics
        return self.solve(corners, k, len(found))

    def solve(self, corners: Matrix, intrinsics: Intrinsics, frames: int = 1) -> MarkerObservation:
        """``cv2.solvePnP`` (IPPE_SQUARE) on undistorted corners."""
        obj = self.spec.object_points()
        camera = intrinsics.matrix()
        ok, rvec, tvec = cv2.solvePnP(
            obj, corners.reshape(4, 1, 2), camera, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        if not ok:
            raise MarkerNotFound(f"marker {self.spec}: solvePnP found no pose")
        pose = transform_from_rvec(rvec, tvec)
        if pose[2, 3] <= 0:
            raise MarkerNotFound(f"marker {self.spec}: solved pose is behind the camera")
        projected = project(pose, obj, intrinsics)
        rms = float(np.sqrt(np.mean(np.sum((projected - corners) ** 2, axis=1))))
        return MarkerObservation(pose, corners, rms, frames, intrinsics)


def transform_from_rvec(rvec: Any, tvec: Any) -> Matrix:
    """A 4×4 transform from OpenCV's Rodrigues vector and translation."""
    rotation, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return t


def project(T_cam_obj: Matrix, points: Matrix, intrinsics: Intrinsics) -> Matrix:
    """Object-frame points (N×3) → undistorted pixels (N×2): the pinhole with the frame's K,
    which is where :meth:`MarkerDetector.corners` puts corners."""
    cam = points @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    return intrinsics.undistorted().project_points(cam)


@lru_cache(maxsize=4)
def _undistort_maps(k: Intrinsics) -> tuple[F32, F32]:
    """``cv2.remap`` maps from the ideal pinhole image (same K) to the frame's distorted one:
    each ideal pixel's ray, projected through the distortion (cached: one camera per run)."""
    uu, vv = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height))
    src = k.project_points(k.undistorted().rays(uu, vv)).astype(np.float32)
    return np.ascontiguousarray(src[..., 0]), np.ascontiguousarray(src[..., 1])


def refine_corners(gray: U8, corners: Matrix, cells: int) -> Matrix | None:
    """Corners where the fitted outer edges of the black square meet (see module doc).

    Each side is sampled across its middle 70 %; at each sample a profile along the side's
    normal, reaching half a cell either way (into the black border and into the white
    margin, no further), gives the half-level crossing. None when a side has too few
    contrasted samples or a corner moves more than a cell (not a clean marker)."""
    image = gray.astype(np.float32)
    lengths = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    cell_px = float(lengths.min()) / cells
    if cell_px < 2.0:
        return None  # too small to fit edges within one cell
    reach = min(0.5 * cell_px, 6.0)
    offsets = np.arange(-reach, reach + 1e-9, 0.25, dtype=np.float64)
    lines: list[tuple[Matrix, Matrix]] = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        side = b - a
        length = float(np.linalg.norm(side))
        tangent = side / length
        normal = np.array([-tangent[1], tangent[0]])
        count = max(int(length * (_EDGE_SPAN[1] - _EDGE_SPAN[0]) / 1.5), 6)
        along = np.linspace(*_EDGE_SPAN, count)
        base = a + np.outer(along, side)  # count×2
        pts = base[:, None, :] + offsets[None, :, None] * normal  # count×K×2
        profiles = cv2.remap(
            image,
            pts[..., 0].astype(np.float32),
            pts[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float64)
        edge_points = []
        for j in range(count):
            shift = _crossing(profiles[j], offsets)
            if shift is not None:
                edge_points.append(base[j] + shift * normal)
        if len(edge_points) < max(4, count // 2):
            return None
        lines.append(_fit_line(np.asarray(edge_points)))
    refined = np.empty((4, 2))
    for k in range(4):
        point = _intersect(lines[k - 1], lines[k])
        if point is None or float(np.linalg.norm(point - corners[k])) > cell_px:
            return None
        refined[k] = point
    return refined


def _crossing(profile: Matrix, offsets: Matrix) -> float | None:
    """Where a step profile crosses halfway between its two plateaus (nearest the middle)."""
    n = len(profile)
    quarter = max(n // 4, 1)
    lo_end, hi_end = float(np.mean(profile[:quarter])), float(np.mean(profile[-quarter:]))
    if abs(hi_end - lo_end) < _MIN_CONTRAST:
        return None
    level = (lo_end + hi_end) / 2
    above = profile > level
    flips = np.flatnonzero(above[1:] != above[:-1])
    if flips.size == 0:
        return None
    i = int(flips[np.argmin(np.abs(flips - (n - 1) / 2))])
    p0, p1 = profile[i], profile[i + 1]
    frac = (level - p0) / (p1 - p0) if p1 != p0 else 0.5
    return float(offsets[i] + frac * (offsets[i + 1] - offsets[i]))


def _fit_line(points: Matrix) -> tuple[Matrix, Matrix]:
    """Total least squares line through points: (a point on it, unit direction)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    return centre, vt[0]


def _intersect(l1: tuple[Matrix, Matrix], l2: tuple[Matrix, Matrix]) -> Matrix | None:
    (p1, d1), (p2, d2) = l1, l2
    m = np.column_stack((d1, -d2))
    if abs(float(np.linalg.det(m))) < 1e-9:
        return None
    s, _ = np.linalg.solve(m, p2 - p1)
    result: Matrix = p1 + s * d1
    return result
