"""The schemas of the calibration files: ``camera_to_base.json``, ``workspace.json`` and the
optional intrinsics override.

Strict pydantic models, so that a bad file stops the daemon at start-up with an error naming the
file and the field instead of sending the arm somewhere wrong later. The files' contents are
described in docs/calibration.md.
"""

from __future__ import annotations

from datetime import date
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from assistd.types import DistortionModel, Intrinsics, implied_model

FloatArray = npt.NDArray[np.float64]

ROTATION_TOLERANCE = 1e-3
"""Max |RᵀR − I| and |det R − 1|: loose enough for hand-copied 4-decimal matrices, tight
enough that a typo (or a transposed translation) is caught."""

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


# --- camera_to_base.json ------------------------------------------------------------------


class FrameNames(BaseModel):
    model_config = _STRICT
    parent: Literal["base"]
    # Only the colour optical frame: depth is aligned to colour, and a ROS ``camera_link``
    # (x forward) matrix silently used as an optical frame would rotate every target by 90°.
    child: Literal["camera_color_optical_frame"]


class Provenance(BaseModel):
    model_config = _STRICT
    method: str = Field(min_length=1)
    date: date
    notes: str = ""


Row4 = tuple[float, float, float, float]


class CameraToBaseFile(BaseModel):
    """The schema of ``camera_to_base.json``."""

    model_config = _STRICT
    T_base_camera: tuple[Row4, Row4, Row4, Row4]
    frames: FrameNames
    units: Literal["m"]
    obtained: Provenance

    @field_validator("T_base_camera")
    @classmethod
    def _rigid(cls, value: tuple[Row4, Row4, Row4, Row4]) -> tuple[Row4, Row4, Row4, Row4]:
        matrix = np.asarray(value, dtype=np.float64)
        if not np.allclose(matrix[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
            raise ValueError(f"last row must be [0, 0, 0, 1], got {matrix[3].tolist()}")
        rotation = matrix[:3, :3]
        error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
        if error > ROTATION_TOLERANCE:
            raise ValueError(
                f"the upper-left 3×3 is not a rotation: max |RᵀR − I| = {error:.3g} "
                f"(tolerance {ROTATION_TOLERANCE:g})"
            )
        det = float(np.linalg.det(rotation))
        if abs(det - 1.0) > ROTATION_TOLERANCE:
            raise ValueError(
                f"the upper-left 3×3 has determinant {det:.4f}, not +1 (a reflection, "
                "e.g. one axis flipped)"
            )
        if float(np.linalg.norm(matrix[:3, 3])) > 5.0:
            raise ValueError("translation is over 5 m: units must be metres, not millimetres")
        return value


# --- workspace.json -----------------------------------------------------------------------


class Rect(BaseModel):
    """An axis-aligned rectangle on the table, base-frame metres."""

    model_config = _STRICT
    min: tuple[float, float]
    max: tuple[float, float]

    @model_validator(mode="after")
    def _not_empty(self) -> Rect:
        if not (self.min[0] < self.max[0] and self.min[1] < self.max[1]):
            raise ValueError(f"empty rectangle: min {self.min} must be < max {self.max} on x and y")
        return self

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.min[0] + self.max[0]) / 2, (self.min[1] + self.max[1]) / 2)

    @property
    def size(self) -> tuple[float, float]:
        return (self.max[0] - self.min[0], self.max[1] - self.min[1])

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True when (x, y) is inside, at least ``margin`` metres from every edge."""
        return (
            self.min[0] + margin <= x <= self.max[0] - margin
            and self.min[1] + margin <= y <= self.max[1] - margin
        )

    def corners(self) -> FloatArray:
        """The four corners, counter-clockwise seen from above, as a 4×2 array."""
        (x0, y0), (x1, y1) = self.min, self.max
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


class BoxEnvelope(BaseModel):
    """An axis-aligned box in the base frame."""

    model_config = _STRICT
    kind: Literal["box"]
    min: tuple[float, float, float]
    max: tuple[float, float, float]

    @model_validator(mode="after")
    def _not_empty(self) -> BoxEnvelope:
        if not all(lo < hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"empty envelope: min {self.min} must be < max {self.max} on x, y, z")
        return self

    @property
    def z_range(self) -> tuple[float, float]:
        return (self.min[2], self.max[2])

    def contains_xy(self, x: float, y: float) -> bool:
        return self.min[0] <= x <= self.max[0] and self.min[1] <= y <= self.max[1]

    def bounds_xy(self) -> Rect:
        """The envelope's extent on the table."""
        return Rect(min=(self.min[0], self.min[1]), max=(self.max[0], self.max[1]))


class PolygonEnvelope(BaseModel):
    """A vertical prism: a simple polygon on the table between ``z_min`` and ``z_max``."""

    model_config = _STRICT
    kind: Literal["polygon"]
    polygon: list[tuple[float, float]] = Field(min_length=3)
    z_min: float
    z_max: float

    @model_validator(mode="after")
    def _not_empty(self) -> PolygonEnvelope:
        pts = np.asarray(self.polygon, dtype=np.float64)
        area = 0.5 * float(
            np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1))
        )
        if abs(area) < 1e-6:
            raise ValueError(f"empty envelope: the polygon's area is {abs(area):.2g} m²")
        if not self.z_min < self.z_max:
            raise ValueError(f"empty envelope: z_min {self.z_min} must be < z_max {self.z_max}")
        return self

    @property
    def z_range(self) -> tuple[float, float]:
        return (self.z_min, self.z_max)

    def bounds_xy(self) -> Rect:
        """The bounding rectangle of the polygon on the table."""
        xs, ys = zip(*self.polygon, strict=True)
        return Rect(min=(min(xs), min(ys)), max=(max(xs), max(ys)))

    def contains_xy(self, x: float, y: float) -> bool:
        # Even-odd ray casting; the polygon is small, so a loop over its edges is fine.
        inside = False
        pts = self.polygon
        for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True):
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
        return inside


Envelope = Annotated[BoxEnvelope | PolygonEnvelope, Field(discriminator="kind")]


class Regions(BaseModel):
    model_config = _STRICT
    work_area: Rect
    """Where the person builds the expression (and the robot completes it)."""
    candidate_tray: Rect
    """Where the candidate blocks wait."""


class WorkspaceFile(BaseModel):
    """The schema of ``workspace.json``."""

    model_config = _STRICT
    frame: Literal["base"]
    units: Literal["m"]
    table_z: float
    envelope: Envelope
    regions: Regions
    arm_reach_m: float | None = Field(default=None, gt=0)
    """Horizontal reach of the arm from the base axis, when the envelope alone overstates it."""

    @model_validator(mode="after")
    def _consistent(self) -> WorkspaceFile:
        z_lo, z_hi = self.envelope.z_range
        if not z_lo <= self.table_z < z_hi:
            raise ValueError(
                f"table_z {self.table_z} is outside the envelope's z range {z_lo}..{z_hi}"
            )
        for name in ("work_area", "candidate_tray"):
            rect: Rect = getattr(self.regions, name)
            outside = [c for c in rect.corners() if not self.envelope.contains_xy(*c)]
            if outside:
                raise ValueError(
                    f"regions.{name}: corner {tuple(round(v, 4) for v in outside[0])} lies "
                    "outside the envelope"
                )
        return self

    def contains(self, point: tuple[float, float, float]) -> bool:
        """True when a base-frame point is inside the envelope."""
        x, y, z = point
        z_lo, z_hi = self.envelope.z_range
        return z_lo <= z <= z_hi and self.envelope.contains_xy(x, y)

    def region(self, name: str) -> Rect:
        rect: Rect = getattr(self.regions, name)
        return rect


# --- intrinsics override ------------------------------------------------------------------


class IntrinsicsFile(BaseModel):
    """The schema of the optional intrinsics override (colour stream, depth aligned to it)."""

    model_config = _STRICT
    stream: Literal["color"] = "color"
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    ppx: float
    ppy: float
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    model: DistortionModel | None = None
    """librealsense's distortion model (see :class:`~assistd.types.Intrinsics`). Files written
    before it was recorded have none: their coefficients are Brown-Conrady (OpenCV's)."""

    @model_validator(mode="after")
    def _principal_point_inside(self) -> IntrinsicsFile:
        if not (0 <= self.ppx <= self.width and 0 <= self.ppy <= self.height):
            raise ValueError(f"principal point ({self.ppx}, {self.ppy}) is outside the image")
        return self

    def to_intrinsics(self) -> Intrinsics:
        model = self.model if self.model is not None else implied_model(self.coeffs)
        return Intrinsics(
            self.width, self.height, self.fx, self.fy, self.ppx, self.ppy, self.coeffs, model
        )
