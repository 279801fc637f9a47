"""Writing a calibration result as ``camera_to_base.json`` (the validated format).

The file is built through :class:`~assistd.geometry.calibration_schema.CameraToBaseFile`, so what is
written is exactly what the daemon's loader accepts; it is written to a temporary file beside
the target and renamed, so a crash never leaves half a calibration. The provenance records the
method (solver, refinement, marker), the date, and in ``notes`` the number of poses used and
dropped, the residuals, and the estimated marker mount.
"""

from __future__ import annotations

import json
import os
import re
from datetime import date
from pathlib import Path

from assistd.arms.base import Pose
from assistd.calibrate.handeye.routine import CalibrationReport
from assistd.calibrate.handeye.solve import HAND_EYE_METHODS
from assistd.errors import ConfigError
from assistd.geometry.calibration_schema import CameraToBaseFile, FrameNames, Provenance

_OPENCV_NAMES = {
    "shah": "cv2.calibrateRobotWorldHandEye (SHAH)",
    "li": "cv2.calibrateRobotWorldHandEye (LI)",
}


def method_text(report: CalibrationReport) -> str:
    s = report.solution
    if s.method in HAND_EYE_METHODS:
        solver = f"cv2.calibrateHandEye ({s.method.upper()}) on inverted robot poses"
    else:
        solver = _OPENCV_NAMES.get(s.method, s.method)
    refine = " + corner reprojection refinement" if s.refined else ""
    return f"hand-eye calibration (eye-to-hand), {solver}{refine}; ArUco marker {report.marker}"


def camera_file(report: CalibrationReport, when: date | None = None) -> CameraToBaseFile:
    mount = Pose.from_matrix(report.solution.T_tcp_marker)
    dropped = "; ".join(str(d) for d in report.collection.dropped)
    notes = (
        f"{report.summary()}. Estimated marker mount in the TCP frame: offset "
        f"({mount.x * 1000:.1f}, {mount.y * 1000:.1f}, {mount.z * 1000:.1f}) mm, rotation "
        f"({mount.rx:.2f}, {mount.ry:.2f}, {mount.rz:.2f}) deg."
        + (f" Dropped: {dropped}." if dropped else "")
    )
    rows = [tuple(round(float(v), 9) for v in row) for row in report.solution.T_base_camera]
    data = {
        "T_base_camera": rows,
        "frames": FrameNames(parent="base", child="camera_color_optical_frame"),
        "units": "m",
        "obtained": Provenance(method=method_text(report), date=when or date.today(), notes=notes),
    }
    return CameraToBaseFile.model_validate(data)


def _one_line(match: re.Match[str]) -> str:
    return "[" + ", ".join(v.strip() for v in match.group(1).split(",")) + "]"


def write_camera_to_base(path: Path, report: CalibrationReport, when: date | None = None) -> Path:
    """Write the result (atomically); ConfigError if the folder cannot be written."""
    content = camera_file(report, when)
    text = json.dumps(json.loads(content.model_dump_json()), indent=2)
    # One matrix row per line, as the hand-written files have them.
    text = re.sub(r"\[\s+([-+0-9.eE,\s]+?)\s+\]", _one_line, text) + "\n"
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write the calibration: {exc}") from exc
    return path
