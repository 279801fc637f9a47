"""Lens distortion: Intrinsics keep librealsense's model and coefficients, and project and
deproject as the SDK does.

The outside reference is pyrealsense2 itself: recordings whose colour stream reports each
distortion model (with realistic non-zero coefficients) are written with rs.software_device,
played back through the project's RealSense source (a real rs.pipeline), and the Frame's
intrinsics are compared with ``rs.rs2_project_point_to_pixel`` / ``rs2_deproject_pixel_to_point``
on the SDK's own ``rs.intrinsics`` for the same file.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest

from assistd.calibrate.handeye.marker import MarkerDetector, MarkerSpec, _undistort_maps, project
from assistd.config import Config, RecordingCamera
from assistd.geometry.calibration import load_default
from assistd.geometry.calibration_schema import IntrinsicsFile
from assistd.session.event_dir import read_event_dir, write_event_dir
from assistd.sources.realsense import RealSenseSource
from assistd.sources.rs_sdk import rs
from assistd.sources.rs_stream import from_rs_intrinsics
from assistd.sources.rs_writer import write_recording
from assistd.types import DISTORTION_MODELS, DistortionModel, Frame, Intrinsics
from tests.fake_vlm import make_request
from tests.rs_helpers import read_all

FPS = 30
WIDTH, HEIGHT = 320, 240
COEFFS = (0.1, -0.05, 0.001, -0.001, 0.01)
"""k1, k2, p1, p2, k3: small, realistic Brown-Conrady values (KB4 reads the first four, F-theta
the first)."""
PX_TOL = 1e-3
M_TOL = 1e-6
DEPTHS_M = (0.3, 1.0, 2.0)

SDK_MODELS = list(rs.distortion.__members__)
"""Every model pyrealsense2 can express."""
SDK_INVERTS = ("none", "brown_conrady", "inverse_brown_conrady", "kannala_brandt4")
"""Models whose SDK deprojection is the inverse of its projection. For the other two it is not
(``modified_brown_conrady`` is not undistorted at all; ``ftheta``'s formula is off), and
Intrinsics inverts the SDK's projection instead (see its docstring)."""


def camera(model: DistortionModel = "brown_conrady") -> Intrinsics:
    """A D435i colour stream at 320×240 (its 640×480 calibration halved), distorted."""
    return Intrinsics(WIDTH, HEIGHT, 307.7, 307.55, 161.05, 119.2, COEFFS, model)


def frames(k: Intrinsics, count: int = 3) -> list[Frame]:
    rng = np.random.default_rng(3)
    return [
        Frame(
            color=rng.integers(0, 256, (k.height, k.width, 3), dtype=np.uint8),
            depth=np.full((k.height, k.width), 1000, np.uint16),
            depth_scale=0.001,
            intrinsics=k,
            timestamp=10.0 + i / FPS,
            frame_number=1 + i,
            device_time_ms=10_000.0 + i * 1000.0 / FPS,
        )
        for i in range(count)
    ]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One short recording per model pyrealsense2 can express."""
    folder = tmp_path_factory.mktemp("distortion")
    out = {}
    for model in SDK_MODELS:
        path = folder / f"{model}.db3"
        write_recording(path, frames(camera(model)), FPS)
        out[model] = path
    return out


@pytest.fixture(scope="module")
def played(recordings: dict[str, Path]) -> dict[str, list[Frame]]:
    """Each recording read back through the project's source (a real rs.pipeline)."""

    async def read(path: Path) -> list[Frame]:
        return await read_all(RealSenseSource(RecordingCamera(path=path, frame_timeout_s=5.0)))

    return {model: asyncio.run(read(path)) for model, path in recordings.items()}


def sdk_intrinsics(path: Path) -> Any:
    """The colour stream's ``rs.intrinsics`` as the SDK reads it from the file."""
    ctx = rs.context()
    device = ctx.load_device(str(path))
    try:
        for sensor in device.query_sensors():
            for profile in sensor.get_stream_profiles():
                if profile.stream_type() == rs.stream.color:
                    return profile.as_video_stream_profile().get_intrinsics()
    finally:
        ctx.unload_device(str(path))
    raise AssertionError(f"{path}: no colour stream")


def pixel_grid(k: Intrinsics, step: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Pixels across the whole image, its edges and corners included."""
    us = np.unique(np.r_[np.arange(0, k.width, step), -0.5, k.width - 0.5])
    vs = np.unique(np.r_[np.arange(0, k.height, step), -0.5, k.height - 0.5])
    uu, vv = np.meshgrid(us, vs)
    return uu.ravel(), vv.ravel()


def sdk_project(intr: Any, points: np.ndarray) -> np.ndarray:
    return np.array([rs.rs2_project_point_to_pixel(intr, [float(c) for c in p]) for p in points])


def sdk_deproject(intr: Any, u: np.ndarray, v: np.ndarray, z: float) -> np.ndarray:
    return np.array(
        [
            rs.rs2_deproject_pixel_to_point(intr, [float(a), float(b)], z)
            for a, b in zip(u, v, strict=True)
        ]
    )


# --- what the recording carries ------------------------------------------------------------


def test_every_sdk_model_has_a_name() -> None:
    assert set(SDK_MODELS) == set(DISTORTION_MODELS)


@pytest.mark.parametrize("model", SDK_MODELS)
def test_playback_keeps_model_and_coefficients(
    model: str, recordings: dict[str, Path], played: dict[str, list[Frame]]
) -> None:
    intr = sdk_intrinsics(recordings[model])
    assert intr.model == getattr(rs.distortion, model)
    np.testing.assert_allclose(list(intr.coeffs), COEFFS, rtol=1e-6)  # float32 in the file
    got = played[model]
    assert [f.frame_number for f in got] == [1, 2, 3]
    for frame in got:
        assert frame.intrinsics == camera(model)  # exact: model and coefficients kept
        assert frame.intrinsics.model == model and frame.intrinsics.coeffs == COEFFS


# --- projection and deprojection against the SDK -------------------------------------------


@pytest.mark.parametrize("model", SDK_MODELS)
def test_projection_matches_the_sdk(model: str, recordings: dict[str, Path], played: Any) -> None:
    intr = sdk_intrinsics(recordings[model])
    k: Intrinsics = played[model][0].intrinsics
    u, v = pixel_grid(k)
    ideal = k.undistorted()
    for z in DEPTHS_M:
        points = ideal.deproject_pixels(u, v, z)  # rays spread over the field of view
        want = sdk_project(intr, points)
        got = k.project_points(points)
        assert np.abs(got - want).max() < PX_TOL
        scalar = np.array([k.project(*p) for p in points])
        np.testing.assert_allclose(scalar, got, rtol=1e-12, atol=1e-9)  # one implementation


@pytest.mark.parametrize("model", SDK_INVERTS)
def test_deprojection_matches_the_sdk(model: str, recordings: dict[str, Path], played: Any) -> None:
    intr = sdk_intrinsics(recordings[model])
    k: Intrinsics = played[model][0].intrinsics
    u, v = pixel_grid(k)
    for z in DEPTHS_M:
        want = sdk_deproject(intr, u, v, z)
        got = k.deproject_pixels(u, v, z)
        assert np.abs(got - want).max() < M_TOL
        scalar = np.array([k.deproject(a, b, z) for a, b in zip(u, v, strict=True)])
        np.testing.assert_allclose(scalar, got, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("model", sorted(set(DISTORTION_MODELS) - set(SDK_INVERTS)))
def test_deprojection_inverts_the_sdk_projection_where_the_sdk_does_not(
    model: str, recordings: dict[str, Path], played: Any
) -> None:
    intr = sdk_intrinsics(recordings[model])
    k: Intrinsics = played[model][0].intrinsics
    u, v = pixel_grid(k)
    pixels = np.stack((u, v), axis=-1)
    sdk_round_trip = sdk_project(intr, sdk_deproject(intr, u, v, 1.0))
    # Why Intrinsics departs from the SDK here; should an SDK fix it, follow the SDK again.
    assert np.abs(sdk_round_trip - pixels).max() > 0.1
    for z in DEPTHS_M:
        back = sdk_project(intr, k.deproject_pixels(u, v, z))
        assert np.abs(back - pixels).max() < PX_TOL


@pytest.mark.parametrize("model", DISTORTION_MODELS)
def test_round_trip(model: DistortionModel) -> None:
    k = camera(model)
    u, v = pixel_grid(k, step=4)
    pixels = np.stack((u, v), axis=-1)
    for z in DEPTHS_M:
        points = k.deproject_pixels(u, v, z)
        np.testing.assert_array_equal(points[:, 2], z)
        assert np.abs(k.project_points(points) - pixels).max() < PX_TOL
        back = k.deproject_pixels(*k.project_points(points).T, points[:, 2])
        assert np.abs(back - points).max() < M_TOL


def test_projection_honours_coefficients() -> None:
    """Fails before the model was kept: the corners move by pixels, not by nothing."""
    k = camera("brown_conrady")
    corner = k.undistorted().deproject(0.0, 0.0, 1.0)
    u, v = k.project(*corner)
    assert u < -3 and v < -3  # k1 > 0 (pincushion) pushes the corner outwards
    assert k.distorted and not k.undistorted().distorted


@pytest.mark.parametrize("model", ["none", "brown_conrady", "inverse_brown_conrady"])
def test_zero_coefficients_are_exactly_the_pinhole(model: DistortionModel) -> None:
    k = Intrinsics(640, 480, 615.4, 615.1, 322.6, 238.9, model=model)
    assert not k.distorted
    u, v = pixel_grid(k, step=8)
    points = k.deproject_pixels(u, v, 0.7)
    np.testing.assert_array_equal(points[:, 0], (u - k.ppx) / k.fx * 0.7)
    np.testing.assert_array_equal(points[:, 1], (v - k.ppy) / k.fy * 0.7)
    uv = k.project_points(points)
    np.testing.assert_array_equal(uv[:, 0], points[:, 0] / points[:, 2] * k.fx + k.ppx)
    np.testing.assert_array_equal(uv[:, 1], points[:, 1] / points[:, 2] * k.fy + k.ppy)


def test_unknown_model_is_refused() -> None:
    with pytest.raises(ValueError, match="distortion model"):
        Intrinsics(8, 6, 10.0, 10.0, 4.0, 3.0, model="fisheye")  # type: ignore[arg-type]


# --- OpenCV, where it can express the model ------------------------------------------------


def test_brown_conrady_is_opencvs_model() -> None:
    """The marker finder's undistortion maps equal OpenCV's for plumb-bob coefficients."""
    k = camera("brown_conrady")
    ours_x, ours_y = _undistort_maps(k)
    cv_x, cv_y = cv2.initUndistortRectifyMap(
        k.matrix(), np.array(COEFFS), None, k.matrix(), (k.width, k.height), cv2.CV_32FC1
    )
    assert max(np.abs(ours_x - cv_x).max(), np.abs(ours_y - cv_y).max()) < PX_TOL


def test_kannala_brandt4_is_opencvs_fisheye_model() -> None:
    k = camera("kannala_brandt4")
    ours_x, ours_y = _undistort_maps(k)
    cv_x, cv_y = cv2.fisheye.initUndistortRectifyMap(
        k.matrix(), np.array(COEFFS[:4]), np.eye(3), k.matrix(), (k.width, k.height), cv2.CV_32FC1
    )
    assert max(np.abs(ours_x - cv_x).max(), np.abs(ours_y - cv_y).max()) < PX_TOL


# --- the other homes of intrinsics ---------------------------------------------------------


def test_calibration_projects_through_the_distortion() -> None:
    cal = load_default()
    k = camera("brown_conrady")
    u, v = pixel_grid(k)
    on_table = cal.pixel_to_table(u, v, intrinsics=k)
    uv, z = cal.base_to_pixel(on_table, k)
    assert np.all(z > 0)
    assert np.abs(uv - np.stack((u, v), axis=-1)).max() < PX_TOL
    depth = cal.base_to_camera(on_table)[:, 2]
    np.testing.assert_allclose(cal.pixel_to_base(u, v, depth, k), on_table, atol=M_TOL)


def test_intrinsics_file_keeps_the_model_and_reads_old_files() -> None:
    base = {"width": 640, "height": 480, "fx": 615.4, "fy": 615.1, "ppx": 322.6, "ppy": 238.9}
    assert IntrinsicsFile.model_validate(base).to_intrinsics().model == "none"
    old = IntrinsicsFile.model_validate({**base, "coeffs": list(COEFFS)}).to_intrinsics()
    assert old.model == "brown_conrady" and old.coeffs == COEFFS  # the documented meaning
    new = {**base, "coeffs": list(COEFFS), "model": "inverse_brown_conrady"}
    assert IntrinsicsFile.model_validate(new).to_intrinsics().model == "inverse_brown_conrady"
    with pytest.raises(ValueError):
        IntrinsicsFile.model_validate({**base, "model": "fisheye"})


def test_event_dir_keeps_the_model_and_reads_old_dirs(tmp_path: Path) -> None:
    request = make_request()
    k = dataclasses.replace(request.event.snapshot.post.intrinsics, coeffs=COEFFS)
    k = dataclasses.replace(k, model="kannala_brandt4")
    snap = request.event.snapshot
    snap = dataclasses.replace(snap, post=dataclasses.replace(snap.post, intrinsics=k))
    event = dataclasses.replace(request.event, snapshot=snap)
    path = write_event_dir(tmp_path / "e1", event, request.payload)
    assert read_event_dir(path).event.snapshot.post.intrinsics == k
    meta = json.loads((path / "event.json").read_text())
    del meta["intrinsics"]["model"]  # as written before the model was recorded
    (path / "event.json").write_text(json.dumps(meta))
    old = read_event_dir(path).event.snapshot.post.intrinsics
    assert old == dataclasses.replace(k, model="brown_conrady")


def marker_frame(k: Intrinsics, spec: MarkerSpec, T_cam_marker: np.ndarray) -> Frame:
    """The printed marker as camera ``k`` sees it: drawn through the ideal pinhole camera (a
    homography), then resampled into ``k``'s distorted image by ``k``'s own projection."""
    ideal = k.undistorted()
    texture = spec.image(16).astype(np.float32)
    n, h = texture.shape[0], spec.plate_m / 2
    plate = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    dst = ideal.project_points(plate @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3])
    src = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]])
    homography = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    size = (k.width, k.height)
    pinhole = cv2.warpPerspective(texture, homography, size, flags=cv2.INTER_AREA, borderValue=90)
    uu, vv = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height))
    where = ideal.project_points(k.rays(uu, vv)).astype(np.float32)
    seen = cv2.remap(pinhole, where[..., 0], where[..., 1], cv2.INTER_LINEAR)
    color = cv2.cvtColor(np.clip(seen, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    return Frame(color, np.zeros((k.height, k.width), np.uint16), 0.001, k, 0.0, 1)


@pytest.mark.parametrize("model", ["brown_conrady", "inverse_brown_conrady", "kannala_brandt4"])
def test_marker_is_found_and_posed_in_a_distorted_image(model: DistortionModel) -> None:
    spec = MarkerSpec.from_config(Config().handeye.marker)
    tilt = math.radians(20.0)
    T = np.eye(4)  # facing the camera, tilted, towards the image's lower right corner
    T[:3, :3] = np.array(
        [[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]]
    ) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (0.12, 0.08, 0.45)
    k = Intrinsics(640, 480, 615.4, 615.1, 322.6, 238.9, COEFFS, model)
    truth = project(T, spec.object_points(), k)
    detector = MarkerDetector(spec)
    # The synthetic drawing itself costs ~0.2 px: measure it on the undistorted camera.
    baseline = np.abs(detector.observe([marker_frame(k.undistorted(), spec, T)]).corners - truth)
    frame = marker_frame(k, spec, T)
    seen = detector.observe([frame])
    assert np.abs(seen.corners - truth).max() < baseline.max() + 0.05
    assert np.abs(seen.T_cam_marker[:3, 3] - T[:3, 3]).max() < 0.5e-3
    ignored = detector.observe([dataclasses.replace(frame, intrinsics=k.undistorted())])
    assert np.abs(ignored.corners - truth).max() > 1.0  # the distortion matters here


def test_a_model_newer_than_assistd_is_refused() -> None:
    """As an SDK failure, which the source reports naming the camera or file."""
    future = SimpleNamespace(
        width=8, height=6, fx=10.0, fy=10.0, ppx=4.0, ppy=3.0, coeffs=[0.0] * 5
    )
    future.model = SimpleNamespace(name="brown_conrady_2030")
    with pytest.raises(RuntimeError, match="brown_conrady_2030"):
        from_rs_intrinsics(future)
