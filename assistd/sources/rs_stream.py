"""The SDK steps a live camera and a recording share once their ``rs.pipeline`` has started:
intrinsics, depth scale and whether depth needs aligning read from the stream, and each frameset
turned into an owned :class:`~assistd.types.Frame` (copied out of the SDK's frame pool)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from assistd.errors import RecordingError
from assistd.frame_pool import FramePool
from assistd.sources.rs_sdk import rs
from assistd.types import (
    DISTORTION_MODELS,
    ColorImage,
    DepthImage,
    Frame,
    Intrinsics,
)


@dataclass(slots=True)
class StartedStream:
    """One started pipeline and what was read from it when it started."""

    pipeline: Any
    align: Any | None
    """``rs.align`` to colour, or None when depth is already aligned (same intrinsics, identity
    extrinsics): the SDK's aligner is not an identity then, it splats each depth pixel over a
    2×2 block, keeps the nearest and drops the last row and column."""
    intrinsics: Intrinsics
    depth_scale: float
    serial: str
    to_bgr: Callable[[Any, ColorImage], None]
    playback: Any | None
    recorded_frames: int | None = None
    """Colour frames the recording holds (a .db3's own index), None when unknown."""


def describe(pipeline: Any, profile: Any, serial: str, playback: Any | None) -> StartedStream:
    """Read intrinsics, depth scale and alignment needs of a started pipeline."""
    color = profile.get_stream(rs.stream.color).as_video_stream_profile()
    depth = profile.get_stream(rs.stream.depth).as_video_stream_profile()
    color_intr = color.get_intrinsics()
    needs_align = not _same_view(depth.get_intrinsics(), color_intr, depth, color)
    depth_scale = _decimal(profile.get_device().first_depth_sensor().get_depth_scale())
    return StartedStream(
        pipeline=pipeline,
        align=rs.align(rs.stream.color) if needs_align else None,
        intrinsics=from_rs_intrinsics(color_intr),
        depth_scale=depth_scale,
        serial=serial,
        to_bgr=_bgr_converter(color.format(), serial),
        playback=playback,
    )


def _same_view(depth_intr: Any, color_intr: Any, depth: Any, color: Any) -> bool:
    """True when depth pixels already are colour pixels (no alignment needed)."""
    same_intr = (
        depth_intr.width == color_intr.width
        and depth_intr.height == color_intr.height
        and (depth_intr.fx, depth_intr.fy, depth_intr.ppx, depth_intr.ppy)
        == (color_intr.fx, color_intr.fy, color_intr.ppx, color_intr.ppy)
        and list(depth_intr.coeffs) == list(color_intr.coeffs)
        and depth_intr.model == color_intr.model
    )
    if not same_intr:
        return False
    try:
        extrinsics = depth.get_extrinsics_to(color)
    except RuntimeError:
        return False
    identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    return bool(list(extrinsics.rotation) == identity and list(extrinsics.translation) == [0.0] * 3)


def _bgr_converter(fmt: Any, source: str) -> Callable[[Any, ColorImage], None]:
    """A function that copies a colour frame, as BGR, into an array of its size."""
    conversions = {
        rs.format.rgb8: cv2.COLOR_RGB2BGR,
        rs.format.bgra8: cv2.COLOR_BGRA2BGR,
        rs.format.rgba8: cv2.COLOR_RGBA2BGR,
    }
    if fmt == rs.format.bgr8:
        return lambda color_frame, out: np.copyto(out, np.asanyarray(color_frame.get_data()))
    code = conversions.get(fmt)
    if code is None:
        raise RecordingError(
            f"{source}: colour format {fmt} is not supported (bgr8, rgb8, bgra8 or rgba8 are)"
        )

    def convert(color_frame: Any, out: ColorImage) -> None:
        # OpenCV's swap is ~100x numpy's strided copy of a[..., ::-1] (2.9 ms at 640x480).
        cv2.cvtColor(np.asanyarray(color_frame.get_data()), code, dst=out)

    return convert


def to_frame(stream: StartedStream, frameset: Any, arrived: float, pool: FramePool) -> Frame:
    """An owned Frame. Its timestamp is the arrival time for a live camera and the recorded
    time for playback, so the event monitor times a replay the same at any speed."""
    if stream.align is not None:
        frameset = stream.align.process(frameset)
    color = frameset.get_color_frame()
    depth = frameset.get_depth_frame()
    # The copies detach the pixels from the SDK's pool (it starves after ~32 held framesets)
    # into buffers of ours, reused once no stage holds them (assistd/frame_pool.py).
    depth_in = np.asanyarray(depth.get_data())
    depth_pixels: DepthImage = pool.take(depth_in.shape, np.uint16)
    np.copyto(depth_pixels, depth_in)
    color_pixels: ColorImage = pool.take((color.get_height(), color.get_width(), 3), np.uint8)
    stream.to_bgr(color, color_pixels)
    return Frame(
        color=color_pixels,
        depth=depth_pixels,
        depth_scale=stream.depth_scale,
        intrinsics=stream.intrinsics,
        timestamp=arrived,
        frame_number=int(color.get_frame_number()),
        device_time_ms=float(color.get_timestamp()),
    )


def playback_finished(playback: Any | None) -> bool:
    return playback is not None and bool(playback.current_status() == rs.playback_status.stopped)


def _decimal(value: float) -> float:
    """An SDK float32 as the shortest decimal it stands for (0.00025, not 0.00025000001)."""
    return float(str(np.float32(value)))


def from_rs_intrinsics(intr: Any) -> Intrinsics:
    """``rs.intrinsics`` as :class:`Intrinsics`, distortion model and coefficients included
    (projection then matches the SDK's). RuntimeError, as the SDK's own failures, for a model
    newer than assistd (the callers name the camera or file)."""
    c = [_decimal(x) for x in intr.coeffs]
    model = str(intr.model.name)
    if model not in DISTORTION_MODELS:
        raise RuntimeError(f"distortion model {intr.model} is not supported")
    return Intrinsics(
        width=int(intr.width),
        height=int(intr.height),
        fx=_decimal(intr.fx),
        fy=_decimal(intr.fy),
        ppx=_decimal(intr.ppx),
        ppy=_decimal(intr.ppy),
        coeffs=(c[0], c[1], c[2], c[3], c[4]),
        model=model,
    )
