"""The activity signal ρ(t) and the depth cues the event monitor decides on.

Per frame, on a grayscale image downscaled to ``flow_width`` (160 px by default):

* **ρ(t)** — the percentage of the workspace region of interest that moves faster than
  ``flow_min_px`` pixels per frame, from DIS optical flow (OpenCV, ultrafast preset). Each frame
  is first scaled to a fixed mean brightness, so an exposure step or slow lighting drift is not
  motion; the moving mask is opened with a 3×3 kernel, so isolated noisy flow vectors do not
  count. A percentage of area is robust to sensor noise in a way a mean magnitude is not.
* **intrusion** — the percentage of valid depth pixels, over the *whole* image, that stand more
  than ``intrusion_mm`` above the baseline (the last stable scene). A hand or forearm is far
  above the blocks, so this sees the first sliver of a hand at the image edge, and a hand that
  holds still over the table, where motion alone cannot. Missing depth (0) never counts.

:func:`scene_changed` compares two stable frames (I⁻ and I⁺) to tell a real change of the
workspace from a hand waved over it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from assistd.types import Frame, Intrinsics

_MEAN_BRIGHTNESS = 128.0
_OPEN = np.ones((3, 3), np.uint8)

Roi = tuple[int, int, int, int]
"""x0, y0, x1, y1 in full-resolution colour pixels (x1, y1 exclusive)."""
RoiSource = Roi | Callable[[Intrinsics], Roi] | None
"""A fixed ROI, one computed from the first frame's intrinsics, or None for the whole image."""


@dataclass(frozen=True, slots=True)
class ActivityParams:
    flow: Literal["dis", "farneback"] = "dis"
    """DIS (ultrafast) is the monitor's; Farneback is the benchmark's straightforward baseline."""
    flow_width: int = 160
    flow_min_px: float = 0.5
    """Flow (pixels per frame at ``flow_width``) above which a pixel counts as moving."""
    intrusion_mm: float = 40.0
    """Height above the baseline at which something is an intruder (blocks are 30 mm)."""
    change_mm: float = 12.0
    change_gray: float = 40.0
    min_change_px: int = 12
    """Changed pixels (at ``flow_width``) for two stable frames to differ: ~1/5 of a block."""


@dataclass(frozen=True, slots=True)
class ActivitySample:
    rho: float
    """Percent of the ROI in motion."""
    intrusion: float
    """Percent of valid depth pixels above the baseline by more than ``intrusion_mm``."""
    frame_number: int
    t: float


@dataclass(slots=True)
class _Small:
    """A frame reduced to what the monitor needs, at flow resolution."""

    gray: npt.NDArray[np.uint8]
    depth_mm: npt.NDArray[np.float32]


class ActivityMeter:
    """Stateful, for one thread: the previous image for flow, the baseline depth for intrusion."""

    def __init__(self, params: ActivityParams, roi: RoiSource = None) -> None:
        self.params = params
        self._roi_source = roi
        self.roi: Roi | None = None
        self._dis = cv2.DISOpticalFlow.create(cv2.DISOpticalFlow_PRESET_ULTRAFAST)
        self._prev: npt.NDArray[np.uint8] | None = None
        self._baseline: npt.NDArray[np.float32] | None = None
        self._size: tuple[int, int] | None = None
        self._roi_small: tuple[slice, slice] = (slice(None), slice(None))
        self._gray_full: npt.NDArray[np.uint8] | None = None
        """Full-size grayscale, reused every frame (300 KB: glibc would map and unmap it)."""

    def _configure(self, frame: Frame) -> tuple[int, int]:
        height, width = frame.depth.shape
        scale = self.params.flow_width / width
        size = (self.params.flow_width, max(8, round(height * scale)))
        source = self._roi_source
        self.roi = source(frame.intrinsics) if callable(source) else source
        if self.roi is not None:
            x0, y0, x1, y1 = (round(c * scale) for c in self.roi)
            # At least 8×8: DIS needs a few patches to work with.
            rows = slice(max(0, y0), max(y0 + 8, y1))
            cols = slice(max(0, x0), max(x0 + 8, x1))
            self._roi_small = (rows, cols)
        return size

    def reduce(self, frame: Frame) -> _Small:
        """Grayscale at a fixed mean brightness, and median-filtered depth in mm."""
        if self._size is None:
            self._size = self._configure(frame)
        full = self._gray_full
        if full is None or full.shape != frame.color.shape[:2]:
            full = self._gray_full = np.empty(frame.color.shape[:2], np.uint8)
        cv2.cvtColor(frame.color, cv2.COLOR_BGR2GRAY, dst=full)
        gray = cv2.resize(full, self._size, interpolation=cv2.INTER_AREA)
        mean = float(gray[self._roi_small].mean()) or 1.0
        normalised = np.asarray(cv2.convertScaleAbs(gray, alpha=_MEAN_BRIGHTNESS / mean), np.uint8)
        depth = cv2.medianBlur(
            cv2.resize(frame.depth, self._size, interpolation=cv2.INTER_NEAREST), 3
        )
        depth_mm = depth.astype(np.float32) * np.float32(frame.depth_scale * 1000.0)
        return _Small(normalised, depth_mm)

    def rebaseline(self, frame: Frame) -> None:
        """Take ``frame`` as the stable scene: intrusion is measured against it from now on."""
        self._baseline = self.reduce(frame).depth_mm

    def reset_motion(self) -> None:
        """Forget the previous image (after a gap, e.g. while the robot acted)."""
        self._prev = None

    def update(self, frame: Frame) -> ActivitySample:
        small = self.reduce(frame)
        rho = self._motion(small.gray)
        intrusion = self._intrusion(small.depth_mm)
        if self._baseline is None:
            self._baseline = small.depth_mm
        return ActivitySample(rho, intrusion, frame.frame_number, frame.timestamp)

    def _motion(self, gray: npt.NDArray[np.uint8]) -> float:
        roi = np.ascontiguousarray(gray[self._roi_small])  # DIS needs contiguous images
        prev, self._prev = self._prev, roi
        if prev is None:
            return 0.0
        if self.params.flow == "farneback":
            # OpenCV's documented example parameters: the straightforward baseline.
            flow = cv2.calcOpticalFlowFarneback(prev, roi, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        else:
            flow = self._dis.calc(prev, roi, None)  # type: ignore[call-overload]  # stubs lack None
        magnitude = cv2.magnitude(flow[..., 0], flow[..., 1])
        moving = cv2.morphologyEx(
            (magnitude > self.params.flow_min_px).astype(np.uint8), cv2.MORPH_OPEN, _OPEN
        )
        return 100.0 * float(np.count_nonzero(moving)) / moving.size

    def _intrusion(self, depth_mm: npt.NDArray[np.float32]) -> float:
        if self._baseline is None:
            return 0.0
        valid = (depth_mm > 0) & (self._baseline > 0)
        above = valid & (self._baseline - depth_mm > self.params.intrusion_mm)
        opened = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, _OPEN)
        count = int(np.count_nonzero(valid))
        return 100.0 * float(np.count_nonzero(opened)) / count if count else 0.0

    def changed_pixels(self, a: Frame, b: Frame) -> int:
        """Pixels of the ROI (at flow resolution) that differ between two stable frames."""
        sa, sb = self.reduce(a), self.reduce(b)
        da, db = sa.depth_mm[self._roi_small], sb.depth_mm[self._roi_small]
        valid = (da > 0) & (db > 0)
        depth_change = valid & (np.abs(da - db) > self.params.change_mm)
        gray_change = (
            cv2.absdiff(sa.gray[self._roi_small], sb.gray[self._roi_small])
            > self.params.change_gray
        )
        changed = cv2.morphologyEx(
            (depth_change | gray_change).astype(np.uint8), cv2.MORPH_OPEN, _OPEN
        )
        return int(np.count_nonzero(changed))

    def scene_changed(self, a: Frame, b: Frame) -> bool:
        return self.changed_pixels(a, b) >= self.params.min_change_px
