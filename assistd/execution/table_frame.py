"""Objects of an object map on the table, in the robot base frame: where they are, what they
cover, and which way "left of" or "above" points.

Grounding and verification both need the same few conversions, done here once:

* a camera-frame point (``ObjectInstance.centroid_cam``, ``Grasp.point_cam``, metres) → base
  frame millimetres through the calibrated ``T_base_camera``;
* the grasp's *image* yaw → a yaw about the table normal in the base frame. The image yaw is
  the angle of the jaws' closing axis in the image, from +u towards +v (``atan2(dv, du)``),
  as the parser measures it on the mask; it is converted by back-projecting two pixels along
  it onto the plane of the object's top, so the camera's tilt is accounted for;
* an image-relative relation (``left``, ``right``, ``above``, ``below``: what the planner saw
  in the marked image) → a unit direction on the table at a point
  (:meth:`~assistd.geometry.calibration.Calibration.image_axes_on_table`);
* footprints as rectangles on the table, and their clearance (separating-axis test).

Units: millimetres and radians in the base frame; heights are above the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.types import Intrinsics, ObjectInstance, Relation

FloatArray = npt.NDArray[np.float64]

SQUARE_TOLERANCE = 0.15
"""A footprint whose sides differ by less than this fraction is square: it can be gripped
across either pair of faces, so its grasp axis is free modulo 90° (else modulo 180°)."""


def wrap_rad(angle: float) -> float:
    """An angle in (−π, π]."""
    wrapped = math.fmod(angle + math.pi, 2 * math.pi)
    if wrapped <= 0:
        wrapped += 2 * math.pi
    return wrapped - math.pi


def wrap_period(angle: float, period: float) -> float:
    """``angle`` moved by whole periods into (−period/2, period/2]."""
    return angle - period * math.ceil(angle / period - 0.5)


@dataclass(frozen=True, slots=True)
class Footprint:
    """A rectangle on the table: centre (mm), ``along`` mm along ``yaw``, ``across`` mm across."""

    x: float
    y: float
    yaw: float
    along: float
    across: float

    @property
    def centre(self) -> FloatArray:
        return np.array([self.x, self.y])

    def axes(self) -> tuple[FloatArray, FloatArray]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c, s]), np.array([-s, c])

    def corners(self) -> FloatArray:
        a, b = self.axes()
        ha, hb = a * self.along / 2, b * self.across / 2
        c = self.centre
        return np.array([c - ha - hb, c + ha - hb, c + ha + hb, c - ha + hb])

    def half_extent(self, direction: FloatArray) -> float:
        """How far the rectangle reaches from its centre along the unit ``direction``."""
        a, b = self.axes()
        return 0.5 * (
            self.along * abs(float(direction @ a)) + self.across * abs(float(direction @ b))
        )

    def moved(self, x: float, y: float, yaw: float | None = None) -> Footprint:
        return Footprint(x, y, self.yaw if yaw is None else yaw, self.along, self.across)

    @property
    def square(self) -> bool:
        big = max(self.along, self.across)
        return big <= 0 or abs(self.along - self.across) / big < SQUARE_TOLERANCE


def clearance_mm(a: FloatArray, b: FloatArray) -> float:
    """Gap between two convex polygons (N×2, mm): positive when apart (the largest gap along
    any edge normal, a lower bound of the true distance), negative when they overlap (minus
    the penetration depth)."""
    best = -math.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack((edges[:, 1], -edges[:, 0]))
        lengths = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals / np.where(lengths > 0, lengths, 1.0)
        for n in normals:
            pa, pb = a @ n, b @ n
            gap = max(float(pb.min() - pa.max()), float(pa.min() - pb.max()))
            best = max(best, gap)
    return best


@dataclass(frozen=True, slots=True)
class TableObject:
    """One object of a map, located on the table in the base frame."""

    id: int
    footprint: Footprint
    """Centred on the top-surface centroid; ``along`` the grasp axis (the short side)."""
    height_mm: float
    """Height of its top above the table."""
    grasp_xy: tuple[float, float]
    """The grasp proposal's point (mm, base frame)."""
    grasp_width_mm: float
    """Width between the jaws when they close on it."""
    symbol: str | None = None

    @property
    def xy(self) -> tuple[float, float]:
        return (self.footprint.x, self.footprint.y)


class TableGeometry:
    """The conversions of the module docstring, for one calibration and one camera."""

    def __init__(self, calibration: Calibration, intrinsics: Intrinsics | None = None) -> None:
        self.calibration = calibration
        self.intrinsics = calibration.resolve_intrinsics(intrinsics)
        self.table_z_mm = calibration.table_z * 1000.0

    # --- points -----------------------------------------------------------------------

    def cam_to_base_mm(self, point_cam: tuple[float, float, float]) -> FloatArray:
        """A camera-frame point (metres) → base frame, millimetres."""
        result: FloatArray = self.calibration.camera_to_base(np.asarray(point_cam)) * 1000.0
        return result

    def pixel_to_base_mm(self, u: float, v: float, depth_m: float) -> FloatArray:
        """A pixel with its z-depth (metres) → base frame, millimetres."""
        point = self.calibration.pixel_to_base(u, v, depth_m, self.intrinsics)
        result: FloatArray = np.asarray(point, dtype=np.float64) * 1000.0
        return result

    def base_mm_to_pixel(self, point_mm: npt.ArrayLike) -> tuple[tuple[float, float], float]:
        """A base-frame point (mm) → its pixel (u, v) and z-depth (metres)."""
        uv, z = self.calibration.base_to_pixel(
            np.asarray(point_mm, dtype=np.float64) / 1000.0, self.intrinsics
        )
        return (float(uv[0]), float(uv[1])), float(z)

    # --- directions -------------------------------------------------------------------

    def image_yaw_to_base(self, point_cam: tuple[float, float, float], image_yaw: float) -> float:
        """The base-frame yaw of a line through ``point_cam`` drawn at ``image_yaw`` in the
        image, on the horizontal plane through the point."""
        k = self.intrinsics
        u0, v0 = k.project(*point_cam)
        step = 10.0  # pixels: long enough for precision, short enough to stay on the object
        u1, v1 = u0 + step * math.cos(image_yaw), v0 + step * math.sin(image_yaw)
        height = float(self.cam_to_base_mm(point_cam)[2]) / 1000.0 - self.calibration.table_z
        ends = self.calibration.pixel_to_table(
            np.array([u0, u1]), np.array([v0, v1]), height=height, intrinsics=k
        )
        d = ends[1, :2] - ends[0, :2]
        return math.atan2(float(d[1]), float(d[0]))

    def base_yaw_to_image(self, point_mm: npt.ArrayLike, yaw: float) -> float:
        """Inverse of :meth:`image_yaw_to_base`: the image angle of a base-frame direction."""
        p = np.asarray(point_mm, dtype=np.float64)
        q = p + 10.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        (u0, v0), _ = self.base_mm_to_pixel(p)
        (u1, v1), _ = self.base_mm_to_pixel(q)
        return math.atan2(v1 - v0, u1 - u0)

    def relation_direction(self, relation: Relation, at_mm: tuple[float, float]) -> FloatArray:
        """The unit table direction (base xy) that ``relation`` names in the image at ``at``."""
        right, up = self.calibration.image_axes_on_table(
            (at_mm[0] / 1000.0, at_mm[1] / 1000.0), self.intrinsics
        )
        direction = {"right": right, "left": -right, "above": up, "below": -up}[relation]
        result: FloatArray = np.asarray(direction, dtype=np.float64)
        return result

    # --- objects ----------------------------------------------------------------------

    def locate(self, obj: ObjectInstance) -> TableObject:
        """An object of the map on the table: footprint, height and grasp in the base frame."""
        centre = self.cam_to_base_mm(obj.centroid_cam)
        grasp = self.cam_to_base_mm(obj.grasp.point_cam)
        yaw = self.image_yaw_to_base(obj.grasp.point_cam, obj.grasp.yaw)
        length_mm, width_mm = obj.size_m[0] * 1000.0, obj.size_m[1] * 1000.0
        short, long = min(length_mm, width_mm), max(length_mm, width_mm)
        footprint = Footprint(float(centre[0]), float(centre[1]), yaw, short, long)
        return TableObject(
            id=obj.id,
            footprint=footprint,
            height_mm=obj.size_m[2] * 1000.0,
            grasp_xy=(float(grasp[0]), float(grasp[1])),
            grasp_width_mm=max(obj.grasp.opening_m * 1000.0, short),
            symbol=obj.symbol,
        )
