"""The camera's imperfections: what a D435i adds to a perfect render, and how it is drawn.

:class:`NoiseModel` holds the parameters (a D435i at 0.5–0.7 m; :meth:`NoiseModel.none` is a
perfect camera); :class:`SensorNoise` draws a renderer's noise banks once and applies colour
noise, gain, blur and the stereo depth failures to each frame. See docs/simulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar, cast

import cv2
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]
_G = TypeVar("_G", bound=np.generic)


@dataclass(frozen=True, slots=True)
class NoiseModel:
    """The camera's imperfections; :meth:`none` gives a perfect camera (for geometry tests)."""

    color_sigma: float = 2.0
    """σ of additive colour noise, digital numbers (8-bit)."""
    gain: float = 1.0
    """Default exposure gain (a frame's ``gain`` argument overrides it)."""
    gain_jitter: float = 0.0
    """σ of a random per-frame gain change (auto-exposure flicker), e.g. 0.01."""
    blur_sigma: float = 0.6
    """Optical blur of the colour image, pixels (0 disables)."""
    depth_subpixel: float = 0.08
    """Stereo matching error, pixels RMS (Intel quotes ~0.08 for textured scenes)."""
    depth_focal_px: float = 385.0
    """Depth imager focal length at 640×480."""
    stereo_baseline_m: float = 0.050
    """D435i infrared baseline."""
    min_range_m: float = 0.20
    occlusion_shadows: bool = True
    edge_dropout: float = 0.3
    """Probability that a pixel on a depth discontinuity has no depth."""
    sparse_holes: float = 0.002
    """Fraction of pixels with no depth, scattered."""
    blobs_per_frame: float = 1.0
    """Mean number of small hole blobs (IR-dark or specular spots) per frame."""

    @classmethod
    def none(cls) -> NoiseModel:
        return cls(
            color_sigma=0.0,
            blur_sigma=0.0,
            depth_subpixel=0.0,
            min_range_m=0.0,
            occlusion_shadows=False,
            edge_dropout=0.0,
            sparse_holes=0.0,
            blobs_per_frame=0.0,
        )

    def depth_sigma(self, z: npt.ArrayLike) -> FloatArray:
        """σ of the depth error (metres) at z-depth ``z`` (metres): s·z²/(f·B)."""
        zz = np.asarray(z, dtype=np.float64)
        result: FloatArray = (
            self.depth_subpixel * zz * zz / (self.depth_focal_px * self.stereo_baseline_m)
        )
        return result


class SensorNoise:
    """A renderer's noise banks, drawn once and windowed at a random offset per frame (no
    full-frame random numbers are drawn per frame), and the sensor effects applied with them."""

    def __init__(self, noise: NoiseModel, seed: int, width: int, height: int, fx: float) -> None:
        self.noise = noise
        self._w, self._h, self._fx = width, height, fx
        rng = np.random.default_rng([seed, 2])
        pad = 64
        self._pad = pad
        shape = (self._h + pad, self._w + pad)
        self._color_bank = np.rint(
            rng.standard_normal((*shape, 3)) * self.noise.color_sigma
        ).astype(np.int16)
        nm = self.noise
        sigma_per_z2 = nm.depth_subpixel / (nm.depth_focal_px * nm.stereo_baseline_m)
        self._depth_bank = (rng.standard_normal(shape) * sigma_per_z2).astype(np.float32)
        self._uniform_bank = rng.integers(0, 65536, shape, dtype=np.uint16)

    def _window(self, bank: npt.NDArray[_G], rng: np.random.Generator) -> npt.NDArray[_G]:
        """A frame-sized view of a noise bank at a random offset (no copy, no new draws)."""
        dy, dx = (int(v) for v in rng.integers(0, self._pad, 2))
        return bank[dy : dy + self._h, dx : dx + self._w]

    def finish_color(
        self, color: npt.NDArray[np.uint8], rng: np.random.Generator, gain: float | None
    ) -> npt.NDArray[np.uint8]:
        nm = self.noise
        if nm.blur_sigma > 0:
            color = cast(U8, cv2.GaussianBlur(color, (3, 3), nm.blur_sigma))
        g = nm.gain if gain is None else gain
        if nm.gain_jitter > 0:
            g *= 1.0 + nm.gain_jitter * float(rng.standard_normal())
        if nm.color_sigma > 0:
            noise = self._window(self._color_bank, rng)
            return cast(U8, cv2.addWeighted(color, g, noise, 1.0, 0.0, dtype=cv2.CV_8U))
        if g != 1.0:
            return cast(U8, cv2.convertScaleAbs(color, alpha=g))
        return color

    def finish_depth(
        self, zbuf: F32, row_lo: int, row_hi: int, rng: np.random.Generator
    ) -> npt.NDArray[np.uint16]:
        """Millimetre depth from the z-buffer; ``row_lo``/``row_hi`` bound the rows drawn on."""
        nm = self.noise
        z = zbuf
        # inf (nothing hit) becomes 60 m, never a valid reading, so the arithmetic stays finite.
        zc = np.minimum(z, np.float32(60.0))
        invalid = zc >= np.float32(59.0)
        if nm.min_range_m > 0:
            invalid |= zc < np.float32(nm.min_range_m)
        # Millimetres: 1000·z + σ(z)·N with σ = s·z²/(f·B); the bank is pre-scaled by s/(f·B).
        if nm.depth_subpixel > 0:
            mm = zc * zc
            mm *= self._window(self._depth_bank, rng)
            mm += zc
        else:
            mm = zc.copy()
        mm *= np.float32(1000.0)
        mm += np.float32(0.5)
        np.maximum(mm, np.float32(0.0), out=mm)
        depth = mm.astype(np.uint16)
        lo, hi = max(row_lo - 1, 0), min(row_hi + 1, self._h)
        if hi > lo and (nm.occlusion_shadows or nm.edge_dropout > 0):
            # Geometry, not noise, decides where stereo fails: use the noise-free depth.
            band = zc[lo:hi]
            disparity = np.float32(self._fx * nm.stereo_baseline_m) / band
            if nm.occlusion_shadows:
                invalid[lo:hi] |= _occluded(disparity)
            if nm.edge_dropout > 0:
                edge = np.zeros(band.shape, np.uint8)
                edge[:, 1:] |= np.abs(np.diff(disparity, axis=1)) > 0.4
                edge[1:, :] |= np.abs(np.diff(disparity, axis=0)) > 0.4
                edge = cv2.dilate(edge, np.ones((2, 2), np.uint8))
                u = self._window(self._uniform_bank, rng)[lo:hi]
                invalid[lo:hi] |= edge.view(np.bool_) & (u < int(nm.edge_dropout * 65536))
        if nm.sparse_holes > 0:
            invalid |= self._window(self._uniform_bank, rng) < int(nm.sparse_holes * 65536)
        if nm.blobs_per_frame > 0:
            blob_mask = invalid.view(np.uint8)
            for _ in range(int(rng.poisson(nm.blobs_per_frame))):
                centre = (int(rng.integers(0, self._w)), int(rng.integers(0, self._h)))
                axes = (int(rng.integers(2, 7)), int(rng.integers(2, 5)))
                angle = float(rng.uniform(0, 180))
                cv2.ellipse(blob_mask, centre, axes, angle, 0, 360, 1, -1)
        np.copyto(depth, np.uint16(0), where=invalid)
        return cast(npt.NDArray[np.uint16], depth)


def _occluded(disparity: F32) -> npt.NDArray[np.bool_]:
    """Pixels the right infrared imager cannot see: the band left of a nearer surface.

    A pixel x is hidden when some pixel x+k (k ≥ 1) has disparity ≥ d(x) + k. The maximum of
    d(x+k) − k over k = 1..64 is built by doubling in 6 whole-image steps instead of a scan.
    """
    h, w = disparity.shape
    reach = np.full((h, w), -np.inf, np.float32)
    reach[:, :-1] = disparity[:, 1:] - 1.0  # k = 1
    span = 1
    while span < 64:
        shifted = np.full((h, w), -np.inf, np.float32)
        shifted[:, :-span] = reach[:, span:] - np.float32(span)
        np.maximum(reach, shifted, out=reach)
        span *= 2
    hidden: npt.NDArray[np.bool_] = (reach > disparity + 0.3) & (disparity > 0)
    return hidden
