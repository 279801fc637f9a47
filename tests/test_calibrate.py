"""Hand-eye calibration (``assistd calibrate``): the simulator end to end, and rejections.

The end-to-end tests drive the firmware emulator through the real ``pymycobot.MyCobot280``
(accelerated 20×) and find the marker in frames rendered with the simulator's full colour and
depth noise. The camera the scene renders with is the truth; it is moved away from the
repository's nominal calibration (the prior the poses are planned with), and the marker's true
mount differs from the configured one, so neither can simply be echoed back.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from assistd.arms.base import OBSERVATION_ANGLES, Pose
from assistd.calibrate.handeye.camera import Camera
from assistd.calibrate.handeye.marker import MarkerSpec
from assistd.calibrate.handeye.poses import PosePlan, generate_poses, load_poses
from assistd.calibrate.handeye.result import write_camera_to_base
from assistd.calibrate.handeye.routine import calibrate, pose_matrix_m
from assistd.calibrate.handeye.sim import SimRig, open_sim_rig
from assistd.calibrate.handeye.solve import Sample, check_samples, compare, invert, solve
from assistd.cli import app
from assistd.config import Config, HandEyeConfig, SafetyConfig
from assistd.errors import CalibrationError, ConfigError
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import DEFAULT_DIR, load_calibration, load_default
from assistd.types import Frame, Intrinsics

NOMINAL = load_default()
CONFIG = Config()
MARKER = MarkerSpec.from_config(CONFIG.handeye.marker)
LIMITS = SafetyLimits.from_workspace(NOMINAL.workspace, SafetyConfig())
FAST = CONFIG.handeye.model_copy(update={"settle_s": 0.0})


def offset(x: float, y: float, z: float, rx: float, ry: float, rz: float) -> np.ndarray:
    """A small rigid motion: millimetres and degrees in, metres out."""
    t = Pose(x, y, z, rx, ry, rz).matrix()
    t[:3, 3] /= 1000.0
    return t


# The simulator's truth: the camera 16 mm and ~2° away from the nominal calibration, the
# marker mounted 5 mm / ~3° off what the config says.
TRUE_CAMERA = NOMINAL.T_base_camera @ offset(12.0, -8.0, 6.0, 1.2, -0.8, 1.5)
TRUE_MOUNT = MARKER.T_tcp_marker @ offset(3.0, -2.0, 4.0, 2.0, -1.5, 1.0)


def plan_poses(count: int, intrinsics: Intrinsics) -> list[Pose]:
    h = CONFIG.handeye
    plan = PosePlan(count, h.height_mm, h.tilt_deg, h.yaw_deg, seed_angles=OBSERVATION_ANGLES)
    return generate_poses(plan, LIMITS, MARKER, NOMINAL, intrinsics, reach_mm=280.0)


async def open_rig() -> SimRig:
    truth = replace(NOMINAL, T_base_camera=TRUE_CAMERA)
    rig = open_sim_rig(truth, MARKER, speed=20.0, true_mount=TRUE_MOUNT)
    await rig.arm.connect()
    return rig


# --- the simulator, end to end --------------------------------------------------------------


async def test_sim_calibration_recovers_the_true_camera(tmp_path: Path) -> None:
    start_mm, start_deg = compare(NOMINAL.T_base_camera, TRUE_CAMERA)
    assert start_mm > 10.0 and start_deg > 1.5  # the prior alone would fail the tolerance
    rig = await open_rig()
    try:
        assert rig.scene.renderer.noise.color_sigma > 0  # the sim's noise is on
        assert rig.scene.renderer.noise.depth_subpixel > 0
        poses = plan_poses(14, rig.scene.intrinsics)
        report = await calibrate(rig.arm, rig.camera, poses, MARKER, FAST, prior=NOMINAL)
    finally:
        await rig.close()
    error_mm, error_deg = compare(report.solution.T_base_camera, TRUE_CAMERA)
    assert error_mm < 3.0, report
    assert error_deg < 0.5, report
    mount_mm, mount_deg = compare(report.solution.T_tcp_marker, TRUE_MOUNT)
    assert mount_mm < 3.0 and mount_deg < 1.0, report
    assert report.used >= 12  # an outlier or two may be dropped, never a detection
    assert not [d for d in report.collection.dropped if "detection" in d.reason]
    rms_mm, rms_deg = report.solution.rms()
    assert rms_mm < 2.0 and rms_deg < 1.0

    # The written file is what the daemon loads, with its provenance.
    shutil.copy(DEFAULT_DIR / "workspace.json", tmp_path / "workspace.json")
    path = write_camera_to_base(tmp_path / "camera_to_base.json", report)
    loaded = load_calibration(tmp_path)
    assert compare(loaded.T_base_camera, report.solution.T_base_camera)[0] < 1e-3
    obtained = loaded.camera_file.obtained
    assert "calibrateRobotWorldHandEye" in obtained.method
    assert "14 poses used of 14 visited" in obtained.notes
    assert "residual RMS" in obtained.notes
    assert json.loads(path.read_text())["frames"]["child"] == "camera_color_optical_frame"


class CoveredAt:
    """The rig's camera, with the marker covered while the frames of some poses are taken."""

    def __init__(self, rig: SimRig, covered: set[int]) -> None:
        self.rig = rig
        self.covered = covered
        self.calls = 0

    async def frames(self, count: int) -> list[Frame]:
        self.rig.marker.enabled = self.calls not in self.covered
        try:
            return await self.rig.camera.frames(count)
        finally:
            self.rig.marker.enabled = True
            self.calls += 1


async def test_failed_detections_are_dropped_and_reported() -> None:
    rig = await open_rig()
    try:
        poses = plan_poses(12, rig.scene.intrinsics)
        camera: Camera = CoveredAt(rig, {2, 7})
        report = await calibrate(rig.arm, camera, poses, MARKER, FAST)
    finally:
        await rig.close()
    detections = [d for d in report.collection.dropped if "detection failed" in d.reason]
    assert [d.index for d in detections] == [2, 7]
    assert all("not found in 3 of 3 frames" in d.reason for d in detections)
    used = {r.index for r in report.solution.residuals}
    assert not used & {2, 7}
    assert report.used == 12 - len(report.collection.dropped)
    text = str(report)
    assert "dropped pose  2" in text and "dropped pose  7" in text
    dropped = len(report.collection.dropped)
    assert f"{12 - dropped} poses used of 12 visited ({dropped} dropped)" in report.summary()
    assert compare(report.solution.T_base_camera, TRUE_CAMERA)[0] < 3.0


def test_cli_calibrates_the_simulator_and_verifies(tmp_path: Path) -> None:
    config = tmp_path / "sim.toml"
    config.write_text(
        "[camera]\nkind = 'sim'\nscenario = 'demo'\nspeed = 20.0\n"
        "[arm]\nkind = 'sim'\n"
        f"[calibration]\ndir = '{DEFAULT_DIR}'\n"
        "[handeye]\nsettle_s = 0.1\n"
        "[logging]\nlevel = 'warning'\n"
    )
    out = tmp_path / "cal" / "camera_to_base.json"
    result = CliRunner().invoke(
        app, ["calibrate", "--config", str(config), "--poses", "12", "--out", str(out), "--verify"]
    )
    assert result.exit_code == 0, result.output
    assert "12 poses used of 12 visited" in result.output
    assert "error against the simulator's true camera" in result.output
    assert "verification ok" in result.output
    shutil.copy(DEFAULT_DIR / "workspace.json", out.parent / "workspace.json")
    loaded = load_calibration(out.parent)
    error_mm, error_deg = compare(loaded.T_base_camera, NOMINAL.T_base_camera)
    assert error_mm < 3.0 and error_deg < 0.5


def test_cli_refuses_what_cannot_calibrate(tmp_path: Path) -> None:
    config = tmp_path / "none.toml"
    config.write_text(f"[arm]\nkind = 'none'\n[calibration]\ndir = '{DEFAULT_DIR}'\n")
    result = CliRunner().invoke(app, ["calibrate", "--config", str(config)])
    assert result.exit_code == 2
    assert "needs an arm that moves" in result.output
    config.write_text(f"[arm]\nkind = 'sim'\n[calibration]\ndir = '{DEFAULT_DIR}'\n")
    result = CliRunner().invoke(app, ["calibrate", "--config", str(config), "--poses", "5"])
    assert result.exit_code == 2
    assert "--poses 5 is fewer than handeye.min_poses (8)" in result.output


# --- rejected pose sets (no simulator: exact synthetic observations) ------------------------


def synthetic(poses: list[Pose]) -> list[Sample]:
    """Exact marker poses a camera at TRUE_CAMERA would see with the marker at TRUE_MOUNT."""
    cam_base = invert(TRUE_CAMERA)
    return [
        Sample(i, pose_matrix_m(p), cam_base @ pose_matrix_m(p) @ TRUE_MOUNT)
        for i, p in enumerate(poses)
    ]


def spread_poses(count: int = 10) -> list[Pose]:
    rng = np.random.default_rng(3)
    return [
        Pose(
            float(rng.uniform(120, 240)),
            float(rng.uniform(-120, 120)),
            float(rng.uniform(100, 200)),
            180.0 + float(rng.uniform(-20, 20)),
            float(rng.uniform(-20, 20)),
            float(rng.uniform(-35, 35)),
        )
        for _ in range(count)
    ]


@pytest.mark.parametrize("method", ["shah", "li", "park", "tsai", "daniilidis"])
def test_exact_observations_give_the_exact_transform(method: str) -> None:
    samples = synthetic(spread_poses())
    check_samples(samples, 8, 10.0)
    solution = solve(samples, method, MARKER.object_points())  # type: ignore[arg-type]
    error_mm, error_deg = compare(solution.T_base_camera, TRUE_CAMERA)
    assert error_mm < 0.01 and error_deg < 0.01
    assert compare(solution.T_tcp_marker, TRUE_MOUNT)[0] < 0.01
    assert max(r.translation_mm for r in solution.residuals) < 0.01


def corrupt(samples: list[Sample], i: int, *, robot: np.ndarray) -> list[Sample]:
    out = list(samples)
    out[i] = replace(samples[i], T_base_tcp=robot)
    return out


def test_a_pose_with_nan_is_rejected() -> None:
    samples = synthetic(spread_poses())
    bad = samples[3].T_base_tcp.copy()
    bad[0, 3] = math.nan
    with pytest.raises(CalibrationError, match=r"corrupted pose set: pose 3: .* not finite"):
        check_samples(corrupt(samples, 3, robot=bad), 8, 10.0)


def test_a_pose_that_is_not_a_rotation_is_rejected() -> None:
    samples = synthetic(spread_poses())
    scaled = samples[5].T_base_tcp.copy()
    scaled[:3, :3] *= 1.1
    with pytest.raises(CalibrationError, match=r"pose 5: robot pose T_base_tcp is not a rotation"):
        check_samples(corrupt(samples, 5, robot=scaled), 8, 10.0)
    mirrored = samples[5].T_base_tcp.copy()
    mirrored[:3, 0] *= -1
    with pytest.raises(CalibrationError, match=r"determinant -1.0000: a reflection"):
        check_samples(corrupt(samples, 5, robot=mirrored), 8, 10.0)
    marker = samples[1].T_cam_marker.copy()
    marker[3] = (0.0, 0.0, 1.0, 1.0)
    out = list(samples)
    out[1] = replace(samples[1], T_cam_marker=marker)
    with pytest.raises(CalibrationError, match=r"pose 1: marker pose is last row"):
        check_samples(out, 8, 10.0)


def test_duplicate_poses_are_rejected() -> None:
    samples = synthetic(spread_poses())
    with pytest.raises(CalibrationError, match=r"poses 2 and 6 are duplicates"):
        check_samples(corrupt(samples, 6, robot=samples[2].T_base_tcp.copy()), 8, 10.0)


def test_rotations_about_one_axis_only_are_degenerate() -> None:
    # Positions spread, but the gripper only ever turns about the vertical.
    poses = [Pose(p.x, p.y, p.z, 180.0, 0.0, p.rz) for p in spread_poses()]
    with pytest.raises(CalibrationError, match=r"degenerate motion: .* about their two main"):
        check_samples(synthetic(poses), 8, 10.0)


def test_too_few_poses_are_rejected() -> None:
    with pytest.raises(CalibrationError, match=r"only 5 valid poses, at least 8 are needed"):
        check_samples(synthetic(spread_poses(5)), 8, 10.0)


def test_a_poses_file_is_checked_before_anything_moves(tmp_path: Path) -> None:
    path = tmp_path / "poses.json"
    good = [[150.0, 0.0, 150.0, 180.0, 0.0, 0.0], [180.0, 40.0, 120.0, 170.0, 10.0, 20.0]]
    path.write_text(json.dumps({"poses": good}))
    assert [p.as_list() for p in load_poses(path, LIMITS)] == good
    path.write_text('{"poses": [[150, 0, 150, 180, 0, 0], [150, 0, NaN, 180, 0, 0]]}')
    with pytest.raises(ConfigError, match=r"pose 1: .* is not finite"):
        load_poses(path, LIMITS)
    path.write_text(json.dumps({"poses": [good[0], good[1], good[0]]}))
    with pytest.raises(ConfigError, match=r"pose 2 duplicates pose 0"):
        load_poses(path, LIMITS)
    path.write_text(json.dumps({"poses": [[150, 0, 5, 180, 0, 0]]}))
    with pytest.raises(ConfigError, match=r"pose 0: .* below the minimum height"):
        load_poses(path, LIMITS)
    path.write_text(json.dumps({"poses": [[150, 0, 150, 180, 0]]}))
    with pytest.raises(ConfigError, match=r"pose 0: expected 6 numbers"):
        load_poses(path, LIMITS)


def test_handeye_config_is_validated() -> None:
    with pytest.raises(ValueError, match="not an OpenCV ArUco dictionary"):
        HandEyeConfig.model_validate({"marker": {"dictionary": "DICT_9X9_1"}})
    with pytest.raises(ValueError, match=r"min_poses \(8\) exceeds poses \(5\)"):
        HandEyeConfig(poses=5)
    with pytest.raises(CalibrationError, match="has ids 0–49"):
        MarkerSpec.from_config(CONFIG.handeye.marker.model_copy(update={"id": 60}))


# --- the renderer's textured quad -----------------------------------------------------------


def test_textured_quad_is_drawn_with_its_texture_and_depth() -> None:
    from assistd.sim.primitives import TexturedQuad
    from assistd.sim.render import Renderer
    from assistd.sim.sensor_noise import NoiseModel
    from assistd.sim.world import World

    renderer = Renderer(NOMINAL, noise=NoiseModel.none())
    k = renderer.intrinsics
    centre = NOMINAL.pixel_to_table(k.ppx, k.ppy, height=0.1)
    # A 60 mm square facing the camera: its axes are the camera's x and -y (so it reads
    # upright in the image), a black left half and a white right half.
    right = NOMINAL.T_base_camera[:3, 0] * 0.03
    up = -NOMINAL.T_base_camera[:3, 1] * 0.03
    tl, tr = centre - right + up, centre + right + up
    br, bl = centre + right - up, centre - right - up
    texture = np.full((64, 64), 255, np.uint8)
    texture[:, :32] = 0
    corners = tuple(tuple(float(v) for v in c) for c in (tl, tr, br, bl))
    front = TexturedQuad(corners, texture)  # type: ignore[arg-type]
    frame = renderer.render(World.from_calibration(NOMINAL), [front])
    (u, v), z = NOMINAL.base_to_pixel(centre, k)
    row = frame.color[round(v), :, 1].astype(int)
    left, right_px = row[round(u) - 12], row[round(u) + 12]
    assert left < 20 < 120 < right_px  # black on the left, lit white on the right
    assert abs(int(frame.depth[round(v), round(u)]) - float(z) * 1000) <= 1
    back = TexturedQuad(tuple(reversed(corners)), texture, back_color=(90, 90, 90))  # type: ignore[arg-type]
    seen = renderer.render(World.from_calibration(NOMINAL), [back]).color
    patch = seen[round(v) - 12 : round(v) + 12, round(u) - 12 : round(u) + 12].astype(int)
    assert np.ptp(patch) <= 1 and 30 < patch.mean() < 90  # a plain, shaded grey plate
