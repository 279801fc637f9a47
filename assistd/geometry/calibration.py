"""The calibration in ``calibration/``: camera-to-base transform, workspace and intrinsics, read
and validated (:mod:`~assistd.geometry.calibration_schema`; the files: docs/calibration.md) into
one :class:`Calibration` that converts between pixels and the base frame.

Depth is RealSense z-depth (distance along the optical axis), not the length of the ray.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ValidationError

from assistd.errors import ConfigError
from assistd.geometry.calibration_schema import (
    CameraToBaseFile,
    FloatArray,
    IntrinsicsFile,
    WorkspaceFile,
)
from assistd.logs import get_logger
from assistd.package_data import CALIBRATION_DIR
from assistd.types import Intrinsics

if TYPE_CHECKING:
    from assistd.config import CalibrationConfig, Config

D435I_COLOR_640X480 = Intrinsics(width=640, height=480, fx=615.4, fy=615.1, ppx=322.6, ppy=238.9)
"""Nominal D435i colour-stream intrinsics at 640×480 (a typical factory calibration)."""

_log = get_logger("assistd.calibration")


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
