"""The calibration files in ``calibration/``: camera-to-base transform, workspace, intrinsics.

Three JSON files, each validated on load so that a bad file stops the daemon at start-up with
an error naming the file and the field, instead of sending the arm somewhere wrong later:

``camera_to_base.json``
    ``T_base_camera``: the 4×4 homogeneous transform that maps a point in the camera's colour
    optical frame (x right, y down, z forward, metres) to the robot base frame (metres), i.e.
    ``p_base = T_base_camera @ [p_cam, 1]``. With ``frames`` (parent ``base``, child
    ``camera_color_optical_frame``), ``units`` (``m``) and ``obtained`` (method, date, notes).
``workspace.json``
    ``table_z`` (the table surface in the base frame), the ``envelope`` the gripper may move
    in (an axis-aligned ``box`` or a ``polygon`` prism), and the named table ``regions``
    ``work_area`` and ``candidate_tray`` (axis-aligned rectangles on the table).
intrinsics override (optional, e.g. ``intrinsics.json``)
    The colour stream's intrinsics (pinhole, optionally with librealsense's distortion
    ``model`` and ``coeffs``), for when the device's own are not wanted (the simulator uses it;
    a live D435i reports its own).

Depth is RealSense z-depth (distance along the optical axis), not the length of the ray.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from assistd.errors import ConfigError
from assistd.logs import get_logger
from assistd.package_data import CALIBRATION_DIR
from assistd.types import DistortionModel, Intrinsics, implied_model

if TYPE_CHECKING:
    from assistd.config import CalibrationConfig, Config

FloatArray = npt.NDArray[np.float64]

ROTATION_TOLERANCE = 1e-3
"""Max |RᵀR − I| and |det R − 1|: loose enough for hand-copied 4-decimal matrices, tight
enough that a typo (or a transposed translation) is caught."""

D435I_COLOR_640X480 = Intrinsics(width=640, height=480, fx=615.4, fy=615.1, ppx=322.6, ppy=238.9)
"""Nominal D435i colour-stream intrinsics at 640×480 (a typical factory calibration)."""

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
_log = get_logger("assistd.calibration")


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


# --- the loaded calibration ---------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Calibration:
    """Everything the renderer and the grounding need to go between pixels and the base frame."""

    T_base_camera: FloatArray
    """4×4, re-orthonormalised on load so that inverse = transpose holds exactly."""
    workspace: WorkspaceFile
    intrinsics: Intrinsics | None
    """The override, or None where the frame source supplies intrinsics."""
    camera_file: CameraToBaseFile
    directory: Path

    @property
    def table_z(self) -> float:
        return self.workspace.table_z

    @property
    def T_camera_base(self) -> FloatArray:
        inverse = np.eye(4)
        rotation = self.T_base_camera[:3, :3]
        inverse[:3, :3] = rotation.T
        inverse[:3, 3] = -rotation.T @ self.T_base_camera[:3, 3]
        return inverse

    @property
    def camera_position(self) -> FloatArray:
        """The camera's optical centre in the base frame."""
        position: FloatArray = self.T_base_camera[:3, 3].copy()
        return position

    def camera_to_base(self, points: npt.ArrayLike) -> FloatArray:
        """Camera-frame points (…×3, metres) → base frame."""
        p = np.asarray(points, dtype=np.float64)
        result: FloatArray = p @ self.T_base_camera[:3, :3].T + self.T_base_camera[:3, 3]
        return result

    def base_to_camera(self, points: npt.ArrayLike) -> FloatArray:
        """Base-frame points (…×3, metres) → camera frame."""
        p = np.asarray(points, dtype=np.float64)
        rotation = self.T_base_camera[:3, :3]
        result: FloatArray = (p - self.T_base_camera[:3, 3]) @ rotation
        return result

    def resolve_intrinsics(self, intrinsics: Intrinsics | None = None) -> Intrinsics:
        """The given intrinsics, else the override; a frame's own intrinsics win over a file."""
        found = intrinsics or self.intrinsics
        if found is None:
            raise ConfigError(
                f"{self.directory}: no intrinsics: pass the frame's intrinsics or configure "
                "calibration.intrinsics_override"
            )
        return found

    def pixel_to_base(
        self,
        u: npt.ArrayLike,
        v: npt.ArrayLike,
        depth_m: npt.ArrayLike,
        intrinsics: Intrinsics | None = None,
    ) -> FloatArray:
        """Pixel(s) (u, v) with z-depth in metres → base-frame point(s), shape …×3."""
        k = self.resolve_intrinsics(intrinsics)
        return self.camera_to_base(k.deproject_pixels(u, v, depth_m))

    def base_to_pixel(
        self, points: npt.ArrayLike, intrinsics: Intrinsics | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Base-frame point(s) → (pixels …×2, z-depth …); depth ≤ 0 means behind the camera."""
        k = self.resolve_intrinsics(intrinsics)
        p = self.base_to_camera(points)
        return k.project_points(p), p[..., 2]

    def pixel_to_table(
        self,
        u: npt.ArrayLike,
        v: npt.ArrayLike,
        height: float = 0.0,
        intrinsics: Intrinsics | None = None,
    ) -> FloatArray:
        """Where the pixel ray meets the plane ``table_z + height`` (base frame, …×3).

        NaN where the ray points away from the plane (above the horizon).
        """
        k = self.resolve_intrinsics(intrinsics)
        dirs = k.rays(u, v) @ self.T_base_camera[:3, :3].T
        origin = self.T_base_camera[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.table_z + height - origin[2]) / dirs[..., 2]
        t = np.where(t > 0, t, np.nan)
        result: FloatArray = origin + dirs * t[..., None]
        return result

    def image_axes_on_table(
        self, at: tuple[float, float], intrinsics: Intrinsics | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Unit table-plane vectors (base xy) that point image-right and image-up at ``at``.

        Image-relative relations ("right of =") and reading order are defined in the camera's
        view; this is how base-frame code finds those directions.
        """
        (u0, v0), _ = self.base_to_pixel((at[0], at[1], self.table_z), intrinsics)
        pts = self.pixel_to_table(
            np.array([u0, u0 + 20.0, u0]), np.array([v0, v0, v0 - 20.0]), intrinsics=intrinsics
        )
        right = pts[1, :2] - pts[0, :2]
        up = pts[2, :2] - pts[0, :2]
        return right / np.linalg.norm(right), up / np.linalg.norm(up)


# --- loading ------------------------------------------------------------------------------


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        # A relative path means no config placed it (the built-in calibration.dir): say where
        # it was looked for and how to point elsewhere.
        where = "" if path.is_absolute() else f" (looked for in {Path.cwd()})"
        raise ConfigError(
            f"{path}: calibration file not found{where}; pass --config with calibration.dir "
            "set, or run `assistd calibrate`"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read calibration file: {exc}") from exc
    try:
        # json accepts NaN/Infinity literals; the models reject them with the field's name.
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from exc


def _field_name(loc: tuple[int | str, ...]) -> str:
    name = ""
    for part in loc:
        if isinstance(part, int):
            name += f"[{part}]"
        elif part in ("box", "polygon") and name == "envelope":
            continue  # the discriminated union's tag, not a key in the file
        else:
            name += f".{part}" if name else str(part)
    return name or "(top level)"


def _validate(model: type[BaseModel], data: Any, path: Path) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors(include_url=False):
            msg = str(err["msg"]).removeprefix("Value error, ")
            field = _field_name(tuple(err["loc"]))
            if field == "(top level)" and msg.startswith("regions."):
                field, _, msg = msg.partition(": ")
            elif field == "(top level)" and msg.startswith("table_z"):
                field = "table_z"
            lines.append(f"{path}: {field}: {msg}")
        raise ConfigError("\n".join(lines)) from exc


def _orthonormalise(matrix: FloatArray) -> FloatArray:
    """The nearest proper rotation (SVD), so files written to 4–9 decimals compose exactly."""
    u, _, vt = np.linalg.svd(matrix[:3, :3])
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:  # cannot happen after validation; kept as a guard
        u[:, -1] *= -1
        rotation = u @ vt
    result: FloatArray = matrix.copy()
    result[:3, :3] = rotation
    return result


def load_calibration(
    directory: Path | str,
    camera_to_base: str = "camera_to_base.json",
    workspace: str = "workspace.json",
    intrinsics_override: str | None = None,
) -> Calibration:
    """Load and validate the calibration files; ConfigError names the file and the field."""
    root = Path(directory)
    cam_path, ws_path = root / camera_to_base, root / workspace
    cam: CameraToBaseFile = _validate(CameraToBaseFile, _read_json(cam_path), cam_path)
    ws: WorkspaceFile = _validate(WorkspaceFile, _read_json(ws_path), ws_path)
    intrinsics = None
    if intrinsics_override is not None:
        k_path = root / intrinsics_override
        k_file: IntrinsicsFile = _validate(IntrinsicsFile, _read_json(k_path), k_path)
        intrinsics = k_file.to_intrinsics()
    transform = _orthonormalise(np.asarray(cam.T_base_camera, dtype=np.float64))
    if not math.isfinite(float(transform.sum())):  # pragma: no cover - models reject NaN
        raise ConfigError(f"{cam_path}: T_base_camera: not finite")
    calibration = Calibration(transform, ws, intrinsics, cam, root)
    camera_z = float(transform[2, 3])
    if camera_z <= ws.table_z:
        raise ConfigError(
            f"{cam_path}: T_base_camera: the camera (z = {camera_z:.3f} m) is not above the "
            f"table (table_z = {ws.table_z:.3f} m in {ws_path})"
        )
    _log.debug(
        "calibration loaded",
        directory=str(root),
        camera_position=[round(float(v), 4) for v in transform[:3, 3]],
        method=cam.obtained.method,
    )
    return calibration


def load_from_config(config: CalibrationConfig) -> Calibration:
    """Load the files a config's ``[calibration]`` section names."""
    return load_calibration(
        config.dir, config.camera_to_base, config.workspace, config.intrinsics_override
    )


def load_for_run(config: Config) -> Calibration:
    """The calibration of one run, read once and passed to every part that needs it: the
    config's files, and for the simulated camera the intrinsics it renders with
    (``intrinsics.json`` of the folder, unless ``intrinsics_override`` names another)."""
    section = config.calibration
    override = section.intrinsics_override
    if override is None and config.camera.kind == "sim":
        override = "intrinsics.json"
    return load_calibration(section.dir, section.camera_to_base, section.workspace, override)


DEFAULT_DIR = CALIBRATION_DIR
"""The shipped nominal calibration (the simulator's, and the config's default)."""


def load_default(intrinsics_override: str | None = "intrinsics.json") -> Calibration:
    """The repository's calibration, with the nominal D435i intrinsics the simulator uses."""
    return load_calibration(DEFAULT_DIR, intrinsics_override=intrinsics_override)
