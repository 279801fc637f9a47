"""Calibration files: the shipped ones load, bad ones fail naming file and field, and the
pixel ↔ base transforms invert each other."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assistd.config import CalibrationConfig
from assistd.errors import ConfigError
from assistd.geometry.calibration import (
    DEFAULT_DIR,
    Calibration,
    load_calibration,
    load_default,
    load_from_config,
)


@pytest.fixture
def cal_dir(tmp_path: Path) -> Path:
    target = tmp_path / "calibration"
    shutil.copytree(DEFAULT_DIR, target)
    return target


def _edit(path: Path, change: Any) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _expect_error(cal_dir: Path, file: str, field: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_calibration(cal_dir, intrinsics_override="intrinsics.json")
    message = str(info.value)
    assert str(cal_dir / file) in message, message
    assert field in message, message
    return message


def test_shipped_files_load_and_describe_the_rig() -> None:
    cal = load_default()
    assert cal.camera_file.frames.parent == "base"
    assert cal.camera_file.frames.child == "camera_color_optical_frame"
    assert cal.intrinsics is not None and (cal.intrinsics.width, cal.intrinsics.height) == (
        640,
        480,
    )
    rotation = cal.T_base_camera[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    # The camera looks down at the table from 0.5-0.7 m and sees both regions well inside.
    work = cal.workspace.regions.work_area
    tray = cal.workspace.regions.candidate_tray
    for rect in (work, tray):
        corners = np.column_stack((rect.corners(), np.full(4, cal.table_z)))
        uv, z = cal.base_to_pixel(corners)
        assert np.all((z > 0.5) & (z < 0.7)), z
        assert np.all((uv[:, 0] > 60) & (uv[:, 0] < 580) & (uv[:, 1] > 60) & (uv[:, 1] < 420)), uv
    # Inside the myCobot 280's reach from its base axis.
    reach = cal.workspace.arm_reach_m
    assert reach is not None and reach <= 0.28
    for rect in (work, tray):
        assert max(math.hypot(*c) for c in rect.corners()) < reach


def test_config_section_loads_the_same_files() -> None:
    cal = load_from_config(CalibrationConfig(dir=DEFAULT_DIR))
    np.testing.assert_allclose(cal.T_base_camera, load_default().T_base_camera)
    assert cal.intrinsics is None  # no override configured: the camera's own intrinsics win


def test_not_a_rotation_is_rejected(cal_dir: Path) -> None:
    def scale(data: dict[str, Any]) -> None:
        data["T_base_camera"][0][0] *= 1.1

    _edit(cal_dir / "camera_to_base.json", scale)
    assert "not a rotation" in _expect_error(cal_dir, "camera_to_base.json", "T_base_camera")


def test_reflection_is_rejected(cal_dir: Path) -> None:
    def flip(data: dict[str, Any]) -> None:
        for row in data["T_base_camera"][:3]:
            row[0] = -row[0]  # orthonormal, but det = -1

    _edit(cal_dir / "camera_to_base.json", flip)
    assert "determinant" in _expect_error(cal_dir, "camera_to_base.json", "T_base_camera")


def test_nan_is_rejected_with_its_position(cal_dir: Path) -> None:
    path = cal_dir / "camera_to_base.json"
    text = path.read_text().replace("0.067026323", "NaN", 1)
    assert "NaN" in text
    path.write_text(text)
    _expect_error(cal_dir, "camera_to_base.json", "T_base_camera[1][1]")


def test_nan_table_height_is_rejected(cal_dir: Path) -> None:
    path = cal_dir / "workspace.json"
    path.write_text(path.read_text().replace('"table_z": 0.0', '"table_z": NaN'))
    _expect_error(cal_dir, "workspace.json", "table_z")


def test_empty_box_envelope_is_rejected(cal_dir: Path) -> None:
    def empty(data: dict[str, Any]) -> None:
        data["envelope"]["max"][0] = data["envelope"]["min"][0]

    _edit(cal_dir / "workspace.json", empty)
    assert "empty envelope" in _expect_error(cal_dir, "workspace.json", "envelope")


def _polygon_envelope(cal_dir: Path, polygon: list[list[float]]) -> None:
    """Make workspace.json's envelope the prism over ``polygon`` (x, y in m), 0 to 0.3 m high."""

    def prism(data: dict[str, Any]) -> None:
        data["envelope"] = {"kind": "polygon", "polygon": polygon, "z_min": 0.0, "z_max": 0.3}

    _edit(cal_dir / "workspace.json", prism)


def test_empty_polygon_envelope_is_rejected(cal_dir: Path) -> None:
    _polygon_envelope(cal_dir, [[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])  # collinear
    assert "empty envelope" in _expect_error(cal_dir, "workspace.json", "envelope")


def test_polygon_envelope_is_accepted(cal_dir: Path) -> None:
    _polygon_envelope(cal_dir, [[0.05, -0.25], [0.3, -0.25], [0.3, 0.25], [0.05, 0.25]])
    cal = load_calibration(cal_dir)
    assert cal.workspace.contains((0.15, 0.0, 0.05))
    assert not cal.workspace.contains((0.15, 0.3, 0.05))
    assert not cal.workspace.contains((0.15, 0.0, 0.35))


def test_region_outside_envelope_is_rejected(cal_dir: Path) -> None:
    def far(data: dict[str, Any]) -> None:
        data["regions"]["candidate_tray"]["max"][0] = 0.5

    _edit(cal_dir / "workspace.json", far)
    _expect_error(cal_dir, "workspace.json", "regions.candidate_tray")


def test_empty_region_is_rejected(cal_dir: Path) -> None:
    def flat(data: dict[str, Any]) -> None:
        data["regions"]["work_area"]["max"][1] = data["regions"]["work_area"]["min"][1]

    _edit(cal_dir / "workspace.json", flat)
    _expect_error(cal_dir, "workspace.json", "regions.work_area")


def test_wrong_frame_name_and_units_are_rejected(cal_dir: Path) -> None:
    def ros_link(data: dict[str, Any]) -> None:
        data["frames"]["child"] = "camera_link"
        data["units"] = "mm"

    _edit(cal_dir / "camera_to_base.json", ros_link)
    message = _expect_error(cal_dir, "camera_to_base.json", "frames.child")
    assert "units" in message


def test_missing_file_and_bad_json_name_the_file(cal_dir: Path) -> None:
    (cal_dir / "workspace.json").write_text("{not json")
    _expect_error(cal_dir, "workspace.json", "not valid JSON")
    (cal_dir / "workspace.json").unlink()
    _expect_error(cal_dir, "workspace.json", "not found")


def test_intrinsics_override_is_validated(cal_dir: Path) -> None:
    def outside(data: dict[str, Any]) -> None:
        data["ppx"] = 700.0

    _edit(cal_dir / "intrinsics.json", outside)
    _expect_error(cal_dir, "intrinsics.json", "principal point")


def test_inverse_and_camera_position() -> None:
    cal = load_default()
    np.testing.assert_allclose(cal.T_base_camera @ cal.T_camera_base, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(cal.camera_to_base([0.0, 0.0, 0.0]), cal.camera_position)
    # The optical axis points down at the table.
    forward = cal.camera_to_base([0.0, 0.0, 1.0]) - cal.camera_position
    assert forward[2] < -0.7


_CAL: Calibration = load_default()


@settings(max_examples=300, deadline=None)
@given(
    u=st.floats(0, 639),
    v=st.floats(0, 479),
    depth=st.floats(0.3, 1.5),
)
def test_pixel_base_pixel_round_trip_under_1mm(u: float, v: float, depth: float) -> None:
    point = _CAL.pixel_to_base(u, v, depth)
    uv, z = _CAL.base_to_pixel(point)
    assert abs(float(z) - depth) < 1e-9
    # 1 mm in the scene at this depth, in pixels: the round trip must stay far below it.
    px_per_mm = _CAL.resolve_intrinsics().fx * 0.001 / depth
    assert math.hypot(float(uv[0]) - u, float(uv[1]) - v) < px_per_mm
    back = _CAL.pixel_to_base(uv[0], uv[1], z)
    assert float(np.linalg.norm(back - point)) < 1e-3


def test_pixel_to_table_lands_on_the_table_and_projects_back() -> None:
    cal = _CAL
    u = np.array([10.0, 320.0, 630.0, 100.0])
    v = np.array([470.0, 240.0, 20.0, 300.0])
    points = cal.pixel_to_table(u, v, height=0.03)
    np.testing.assert_allclose(points[:, 2], cal.table_z + 0.03, atol=1e-12)
    uv, _ = cal.base_to_pixel(points)
    np.testing.assert_allclose(uv, np.column_stack((u, v)), atol=1e-6)


def test_image_axes_match_the_rig() -> None:
    right, up = _CAL.image_axes_on_table(_CAL.workspace.regions.work_area.centre)
    # The camera stands behind the robot: image-right is roughly base -y, image-up base +x.
    assert right[1] < -0.95 and up[0] > 0.95
