"""Builds the FrameSource a config names; backends import their SDK only here."""

from __future__ import annotations

from typing import TYPE_CHECKING

from assistd.config import Config, RealSenseCamera, RecordingCamera, SimCamera
from assistd.errors import ConfigError
from assistd.sources.base import FrameSource

if TYPE_CHECKING:
    from assistd.geometry.calibration import Calibration


def open_source(config: Config, calibration: Calibration | None = None) -> FrameSource:
    """The configured camera; the simulated one renders at ``calibration`` (else the config's)."""
    camera = config.camera
    if isinstance(camera, RealSenseCamera | RecordingCamera):
        try:
            from assistd.sources.realsense import RealSenseSource
        except ImportError as exc:
            raise ConfigError(
                f"camera.kind = {camera.kind!r} needs pyrealsense2: "
                f"pip install 'assistd[realsense]' ({exc})"
            ) from exc
        return RealSenseSource(camera)
    if isinstance(camera, SimCamera):
        from assistd.geometry.calibration import load_for_run
        from assistd.sources.sim import SimSource

        # The simulator renders at the calibrated camera pose: the same files the robot uses.
        calibration = calibration or load_for_run(config)
        return SimSource(camera, calibration=calibration)
    raise ConfigError(f"camera.kind = {camera.kind!r} is not a known frame source")
