"""The camera's own disturbances in a simulated scene, independent of the person.

An :class:`ExposureStep` that stays, a one- or two-frame brightness spike (:class:`Flicker`),
frames with extra missing depth (:class:`Dropout`); :class:`CameraEvents` says, per frame
number, which apply and how strongly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np


@dataclass(frozen=True, slots=True)
class ExposureStep:
    """From ``at_s`` on, the exposure gain is multiplied by ``gain`` (auto-exposure settling)."""

    at_s: float
    gain: float = 1.12


@dataclass(frozen=True, slots=True)
class Flicker:
    """``frames`` frames from ``at_s`` whose brightness is multiplied by ``gain``."""

    at_s: float
    frames: int = 2
    gain: float = 1.6


@dataclass(frozen=True, slots=True)
class Dropout:
    """``frames`` frames from ``at_s`` losing about ``fraction`` of their depth, in blobs."""

    at_s: float
    frames: int = 1
    fraction: float = 0.5


SceneEvent = ExposureStep | Flicker | Dropout


def event_json(event: SceneEvent) -> dict[str, Any]:
    return {"kind": type(event).__name__, **asdict(event)}


def first_frame_at(t: float, fps: int) -> int:
    """The first frame at or after simulated time ``t``."""
    return max(0, math.ceil(t * fps - 1e-9))


class CameraEvents:
    """A scene's camera disturbances, answered per frame number (frame ``k`` at ``k / fps``)."""

    def __init__(self, events: Sequence[SceneEvent], fps: int, seed: int) -> None:
        self.events = tuple(events)
        self.fps = fps
        self.seed = seed
        self._gain_steps = sorted(
            (self._frame_at(e.at_s), e.gain) for e in self.events if isinstance(e, ExposureStep)
        )

    def _frame_at(self, t: float) -> int:
        return first_frame_at(t, self.fps)

    def gain(self, frame: int) -> tuple[float, bool]:
        """The exposure gain relative to the noise model's, and whether a flicker is on."""
        gain = 1.0
        for k, g in self._gain_steps:
            if frame >= k:
                gain *= g
        flicker = False
        for e in self.events:
            if isinstance(e, Flicker) and 0 <= frame - self._frame_at(e.at_s) < e.frames:
                gain *= e.gain
                flicker = True
        return gain, flicker

    def dropout(self, frame: int) -> float:
        """The fraction of the depth a dropout takes from this frame (0: none)."""
        fraction = 0.0
        for e in self.events:
            if isinstance(e, Dropout) and 0 <= frame - self._frame_at(e.at_s) < e.frames:
                fraction = max(fraction, e.fraction)
        return fraction

    def dropout_mask(
        self, frame: int, fraction: float, width: int, height: int
    ) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """Blob-shaped holes covering about ``fraction`` of the image (an IR-dark frame)."""
        rng = np.random.default_rng([self.seed, 75, frame])
        coarse = rng.standard_normal((6, 8)).astype(np.float32)
        smooth = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
        if fraction >= 1.0:
            return np.ones((height, width), np.bool_)
        threshold = float(np.quantile(smooth, fraction))
        mask: np.ndarray[Any, np.dtype[np.bool_]] = smooth < threshold
        return mask
