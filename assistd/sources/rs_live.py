"""The live D435i: found by serial number, opened for colour + depth, or recorded to a .db3."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

from assistd.config import RealSenseCamera
from assistd.errors import CameraError, RecordingError
from assistd.logs import get_logger
from assistd.sources.rs_sdk import rs
from assistd.sources.rs_stream import StartedStream, describe

log = get_logger(__name__)


def open_live(config: RealSenseCamera) -> StartedStream:
    serial = _find_camera(config.serial)
    rs_config = _live_config(config, serial)
    pipeline = rs.pipeline()
    try:
        profile = pipeline.start(rs_config)
    except RuntimeError as exc:
        raise CameraError(
            f"RealSense {serial}: cannot stream colour+depth {config.width}x{config.height} @ "
            f"{config.fps} fps: {exc}"
        ) from exc
    try:
        return describe(pipeline, profile, serial, playback=None)
    except RuntimeError as exc:
        with contextlib.suppress(RuntimeError):
            pipeline.stop()
        raise CameraError(f"RealSense {serial}: cannot read stream parameters: {exc}") from exc


def _live_config(config: RealSenseCamera, serial: str) -> Any:
    rs_config = rs.config()
    rs_config.enable_device(serial)
    w, h, fps = config.width, config.height, config.fps
    rs_config.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
    rs_config.enable_stream(rs.stream.color, w, h, rs.format.bgr8, fps)
    return rs_config


def _find_camera(serial: str | None) -> str:
    """The serial to open. Checked up front: ``pipeline.start`` without a device waits ~15 s."""
    try:
        found = _list_cameras()
    except RuntimeError as exc:
        raise CameraError(f"cannot enumerate RealSense devices: {exc}") from exc
    if not found:
        raise CameraError(
            f"no RealSense camera found (librealsense {rs.__version__}); check the USB cable "
            "(USB 3), the udev rules and that the user is in the video group"
        )
    if serial is None:
        return next(iter(found))
    if serial not in found:
        listing = ", ".join(f"{name} {s}" for s, name in found.items())
        raise CameraError(f"RealSense {serial} not found; found: {listing}")
    return serial


def _list_cameras() -> dict[str, str]:
    """Serial number → device name of every connected RealSense device."""
    cameras: dict[str, str] = {}
    for device in rs.context().query_devices():
        if device.supports(rs.camera_info.serial_number):
            serial = str(device.get_info(rs.camera_info.serial_number))
            cameras[serial] = str(device.get_info(rs.camera_info.name))
    return cameras


def device_present(serial: str) -> bool:
    try:
        return serial in _list_cameras()
    except RuntimeError:
        return False


# --- recording the live camera ------------------------------------------------------------


def record_live(config: RealSenseCamera, out: Path, duration_s: float) -> int:
    """Record the live camera's colour + depth to ``out`` (.db3) for ``duration_s``; blocking.

    Returns the number of framesets received while recording. CameraError when no camera (or
    not the configured one) is present; RecordingError for an unusable output path.
    """
    out = Path(out)
    if out.suffix.lower() != ".db3":
        raise RecordingError(f"{out}: recordings are written as .db3 (pyrealsense2 2.58+)")
    if not out.parent.is_dir():
        raise RecordingError(f"{out}: folder {out.parent} does not exist")
    if not duration_s > 0:
        raise RecordingError(f"{out}: duration must be positive (got {duration_s})")
    serial = _find_camera(config.serial)
    rs_config = _live_config(config, serial)
    rs_config.enable_record_to_file(str(out))
    pipeline = rs.pipeline()
    try:
        pipeline.start(rs_config)
    except RuntimeError as exc:
        raise CameraError(f"RealSense {serial}: cannot start recording to {out}: {exc}") from exc
    log.info("record.started", serial=serial, out=str(out), duration_s=duration_s)
    try:
        count = _count_frames(pipeline, serial, time.monotonic() + duration_s, config)
    finally:
        # Stopping the pipeline closes the recorder, which completes the file.
        with contextlib.suppress(RuntimeError):
            pipeline.stop()
    log.info("record.done", serial=serial, out=str(out), frames=count)
    return count


def _count_frames(pipeline: Any, serial: str, until: float, config: RealSenseCamera) -> int:
    count = 0
    timeout_ms = int(config.frame_timeout_s * 1000)
    while time.monotonic() < until:
        try:
            ok, _ = pipeline.try_wait_for_frames(timeout_ms)
        except RuntimeError as exc:
            raise CameraError(f"RealSense {serial}: lost while recording: {exc}") from exc
        if ok:
            count += 1
        else:
            log.warning("record.frame_timeout", serial=serial, timeout_s=config.frame_timeout_s)
    return count
