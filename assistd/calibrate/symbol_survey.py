"""What the camera sees, for ``assistd calibrate symbols``: the frame the reader is taught from.

One frame from the configured camera, after a warm-up; its parsed blocks numbered in image
order, and the table and marked image the person labels them from.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.config import Config
from assistd.errors import EndOfStream, SourceError
from assistd.geometry.calibration import Calibration
from assistd.perception.glyph_features import rectify_top
from assistd.perception.object_measure import MeasuredObject
from assistd.perception.symbols import Reading
from assistd.types import Frame

U8 = npt.NDArray[np.uint8]

FACE_PX = 64
"""Stored face size (the matcher resizes it to the crop it reads; 64 px is for people)."""
WARMUP_FRAMES = 10
"""Frames read and dropped before the one taught from (auto-exposure, the first frames)."""


@dataclass(frozen=True)
class SeenBlock:
    """One block of the frame, numbered as the table and the marked image show it."""

    number: int
    obj: MeasuredObject
    reading: Reading
    position_mm: tuple[float, float]
    """Top-face centre on the table, base frame."""
    crop: U8
    """The rectified top as the reader reads it (``CROP_PX``)."""
    face: U8
    """The rectified top as stored (``FACE_PX``)."""
    contrast: float
    """Grey levels between the face and its ink (1st to 99th percentile inside the rim)."""

    @property
    def read(self) -> str:
        return self.reading.symbol or "?"


async def capture(config: Config, warmup: int = WARMUP_FRAMES) -> Frame:
    """One frame from the configured camera, after ``warmup`` frames (SourceError, naming
    the camera, when it does not open or gives nothing)."""
    from assistd.sources.factory import open_source

    source = open_source(config)
    frame: Frame | None = None
    try:
        await source.start()
        for _ in range(warmup + 1):
            try:
                frame = await source.read()
            except EndOfStream:
                break  # a recording shorter than the warm-up: its last frame
    finally:
        await source.stop()
        close = getattr(source, "close", None)  # the simulator's render process
        if close is not None:
            await asyncio.to_thread(close)
    if frame is None:
        raise SourceError(f"{source}: no frame")
    return frame


def survey(
    frame: Frame, objects: list[MeasuredObject], readings: list[Reading], calibration: Calibration
) -> list[SeenBlock]:
    """The parsed blocks, numbered in image order (rows top to bottom, left to right)."""
    blocks = []
    for number, i in enumerate(_image_order(objects), start=1):
        obj = objects[i]
        x, y, _ = calibration.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
        crop = rectify_top(frame.color, obj.top_corners_px)
        blocks.append(
            SeenBlock(
                number,
                obj,
                readings[i],
                (float(x) * 1000.0, float(y) * 1000.0),
                crop,
                rectify_top(frame.color, obj.top_corners_px, FACE_PX),
                _contrast(crop),
            )
        )
    return blocks


def _image_order(objects: list[MeasuredObject]) -> list[int]:
    """Indices in reading order of the image: top to bottom, a new row where a top's centre
    lies more than half a (median) top's height below the one above it (a row seen at a
    slant stays one row), each row left to right."""
    if not objects:
        return []
    heights = [float(np.ptp(o.top_corners_px[:, 1])) for o in objects]
    gap = 0.5 * float(np.median(heights))
    by_v = sorted(range(len(objects)), key=lambda i: objects[i].centre_px[1])
    rows: list[list[int]] = []
    for i in by_v:
        if rows and objects[i].centre_px[1] - objects[rows[-1][-1]].centre_px[1] <= gap:
            rows[-1].append(i)
        else:
            rows.append([i])
    return [i for row in rows for i in sorted(row, key=lambda j: objects[j].centre_px[0])]


def _contrast(crop: U8) -> float:
    gray = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if crop.ndim == 3 else crop
    m = 4
    inner = gray[m:-m, m:-m]
    return float(np.percentile(inner, 99) - np.percentile(inner, 1))


def table(blocks: list[SeenBlock]) -> list[str]:
    """The numbered table the person answers from."""
    lines = ["   #    x mm    y mm  read  conf"]
    for b in blocks:
        x, y = b.position_mm
        lines.append(f"{b.number:4d}  {x:6.1f}  {y:6.1f}  {b.read:>4}  {b.reading.confidence:4.2f}")
    return lines


def marked_image(frame: Frame, blocks: list[SeenBlock]) -> U8:
    """The frame with each top outlined and labelled ``#n symbol`` (``?``: not read)."""
    image = frame.color.copy()
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.5
    for b in blocks:
        corners = np.round(b.obj.top_corners_px).astype(np.int32)
        colour = (60, 200, 60) if b.reading.symbol is not None else (40, 140, 255)
        cv2.polylines(image, [corners.reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA)
        text = f"#{b.number} {b.read}"
        (w, h), _ = cv2.getTextSize(text, font, scale, 1)
        cx = round(float(corners[:, 0].mean())) - w // 2
        top = int(corners[:, 1].min()) - 4
        org = (max(0, cx), top if top - h >= 0 else int(corners[:, 1].max()) + h + 4)
        cv2.putText(image, text, org, font, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(image, text, org, font, scale, colour, 1, cv2.LINE_AA)
    return cast(U8, image)
