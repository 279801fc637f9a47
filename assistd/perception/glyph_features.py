"""A block's top face → the feature rows the symbol network reads.

The top face is rectified (its footprint rectangle, projected, warped to a square:
:func:`rectify_top`), so the glyph appears at one scale and at a multiple of 90° whatever the
block's yaw and distance. The ink is separated from the face, cropped to its bounding box and
scaled into a fixed box (:func:`glyph_image`); each of its four quarter turns is described by
HOG and coarse pixels (:func:`turn_features`). Apart from the reader
(:mod:`assistd.perception.symbols`) because training (``tools/train_symbol_reader.py``)
computes the same features without reading anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.perception.arrays import F32, F64, U8

CROP_PX = 40
"""Rectified top face size; the glyph is 16–28 px tall in it."""
MARGIN_PX = 4
"""The outer band of the crop (rims, a sliver of the side) is not read."""
_BORDER_PX = 2
_BAR_MARGIN_PX = 2
"""Ink mostly within this band of the read region is a rim or a side, not the glyph."""
GLYPH_PX = 24
"""The glyph's normalised box; its longer side is scaled to :data:`_FIT_PX`."""
_FIT_PX = 20
_MIN_CONTRAST = 24.0
"""Grey levels between the face and its darkest ink below which the face is blank."""
_CELL_PX, _BINS = 6, 8
"""HOG: 6 px cells (4 × 4 over the glyph box), 8 unsigned orientation bins (so that 90° is a
whole number of bins), 2 × 2-cell blocks."""
_CELLS = GLYPH_PX // _CELL_PX
_CELL_OF = (
    np.arange(GLYPH_PX)[:, None] // _CELL_PX * _CELLS + np.arange(GLYPH_PX)[None, :] // _CELL_PX
).ravel()
FEATURE_VERSION = 2
"""Bumped whenever :func:`turn_features` changes; the weights file records the version it was
trained with, and the reader refuses a mismatch."""


@dataclass(frozen=True, slots=True)
class Glyph:
    """The ink of one face, cropped and scaled into a ``GLYPH_PX`` box (1 = ink)."""

    image: F32
    height: float
    """The ink's bounding box, as a share of the read region."""
    width: float
    parts: int
    """Connected pieces of ink (``=`` has two, ``÷`` three)."""


def glyph_image(crop: U8) -> Glyph | None:
    """The glyph on a rectified top, or None when the face is blank (nothing to read).

    Ink is whatever differs from the face's median grey, on the side (darker or lighter) with
    the stronger tail; pieces lying along the border (a rim, a sliver of a side) are dropped.
    """
    found = _ink_pieces(crop, MARGIN_PX)
    if found is None:
        return None
    ink, keep, parts = found
    side = ink.shape[0]
    ys, xs = np.nonzero(keep)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    # Ink of the kept pieces only (with its anti-aliased edge), not of dropped ones.
    grown = cv2.dilate(keep.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    box = np.where(grown, ink, 0.0)[y0:y1, x0:x1]
    h, w = box.shape
    scale = _FIT_PX / max(h, w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    resized = cv2.resize(
        box, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    )
    image = np.zeros((GLYPH_PX, GLYPH_PX), np.float32)
    oy, ox = (GLYPH_PX - nh) // 2, (GLYPH_PX - nw) // 2
    image[oy : oy + nh, ox : ox + nw] = resized
    return Glyph(image, h / side, w / side, parts)


def _ink_pieces(crop: U8, margin: int) -> tuple[F32, npt.NDArray[np.bool_], int] | None:
    """Ink strength (0–1) inside ``margin``, the pieces kept as glyph, and their count."""
    gray = to_gray(crop)
    if gray.shape != (CROP_PX, CROP_PX):
        gray = cast(U8, cv2.resize(gray, (CROP_PX, CROP_PX), interpolation=cv2.INTER_AREA))
    region = gray[margin : CROP_PX - margin, margin : CROP_PX - margin].astype(np.float32)
    background = float(np.median(region))
    dark = background - region
    light = region - background
    d99, l99 = float(np.percentile(dark, 99)), float(np.percentile(light, 99))
    ink, contrast = (light, l99) if l99 > 1.25 * d99 else (dark, d99)
    if contrast < _MIN_CONTRAST:
        return None
    ink = np.clip(ink / contrast, 0.0, 1.0)
    mask = (ink > 0.45).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    band = np.zeros_like(mask, dtype=bool)
    b = _BORDER_PX
    band[:b, :], band[-b:, :], band[:, :b], band[:, -b:] = True, True, True, True
    keep = np.zeros_like(mask, dtype=bool)
    parts = 0
    for label in range(1, count):
        if int(stats[label, cv2.CC_STAT_AREA]) < 3:
            continue
        piece = labels == label
        if float(band[piece].mean()) > 0.5:
            continue
        keep |= piece
        parts += 1
    return (ink, keep, parts) if parts else None


def underline_offset(crop: U8) -> tuple[float, float] | None:
    """Where a thin bar apart from the rest of the ink lies (the underline number blocks
    print under 6 and 9): its offset (rows, columns) from the rest's centre, or None.

    Looked for closer to the edge than the glyph is read (an underline can sit low)."""
    found = _ink_pieces(crop, _BAR_MARGIN_PX)
    if found is None or found[2] < 2:
        return None
    _, keep, _ = found
    count, labels, stats, _ = cv2.connectedComponentsWithStats(keep.astype(np.uint8))
    ys, xs = np.nonzero(keep)
    extent = max(int(ys.max() - ys.min()), int(xs.max() - xs.min())) + 1
    for label in range(1, count):
        x, y, w, h, _ = (int(v) for v in stats[label])
        long, short = max(w, h), min(w, h)
        if long < 0.25 * extent or long < 2.5 * short:
            continue
        rest = keep & (labels != label)
        if not rest.any():
            continue
        ry, rx = np.nonzero(rest)
        below, above = y >= ry.max(), y + h <= ry.min()
        right, left = x >= rx.max(), x + w <= rx.min()
        if (w >= h and (below or above)) or (h > w and (left or right)):
            return (y + h / 2 - float(ry.mean()), x + w / 2 - float(rx.mean()))
    return None


def turn_features(glyph: Glyph) -> F32:
    """One feature row per quarter turn (0–3, counter-clockwise): HOG of the glyph box,
    its coarse pixels and its proportions (which a normalised box loses).

    The gradients are histogrammed once; a quarter turn of the image is a quarter turn of
    the cell grid and a shift of the orientation bins by 90°, so the turns cost no more
    gradients (equal to computing each turn's own, which a test checks)."""
    cells = _cell_histograms(glyph.image)
    coarse = cv2.resize(glyph.image, (12, 12), interpolation=cv2.INTER_AREA)
    rows = []
    for turn in range(4):
        turned = np.roll(np.rot90(cells, turn, axes=(0, 1)), turn * _BINS // 2, axis=2)
        h, w = (glyph.height, glyph.width) if turn % 2 == 0 else (glyph.width, glyph.height)
        shape = np.array(
            [np.log(max(h, 1e-3) / max(w, 1e-3)), max(h, w), glyph.parts / 3.0], np.float32
        )
        rows.append(np.concatenate([_blocks(turned), np.rot90(coarse, turn).ravel(), shape]))
    return np.stack(rows)


def _cell_histograms(image: F32) -> npt.NDArray[np.float64]:
    """Histograms of oriented gradients (Dalal and Triggs) per cell, unsigned orientation,
    votes split linearly between the two nearest bins.

    Written here because OpenCV 5 dropped ``cv2.HOGDescriptor`` from its main modules."""
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1)
    magnitude, angle = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    position = (angle.ravel() % 180.0) / (180.0 / _BINS)
    low = np.floor(position).astype(np.int64)
    upper = position - low
    mag = magnitude.ravel()
    n = _CELLS * _CELLS * _BINS
    hist = np.bincount(_CELL_OF * _BINS + low % _BINS, mag * (1 - upper), n)
    hist += np.bincount(_CELL_OF * _BINS + (low + 1) % _BINS, mag * upper, n)
    cells: npt.NDArray[np.float64] = hist.astype(np.float64).reshape(_CELLS, _CELLS, _BINS)
    return cells


def _blocks(cells: npt.NDArray[np.float64]) -> F32:
    """2 × 2-cell blocks, L2-Hys normalised, flattened."""
    blocks = np.concatenate(
        [cells[:-1, :-1], cells[:-1, 1:], cells[1:, :-1], cells[1:, 1:]], axis=2
    ).reshape(-1, 4 * _BINS)
    blocks = blocks / np.sqrt((blocks**2).sum(axis=1, keepdims=True) + 1e-6)
    blocks = np.minimum(blocks, 0.2)
    blocks = blocks / np.sqrt((blocks**2).sum(axis=1, keepdims=True) + 1e-6)
    features: F32 = blocks.ravel().astype(np.float32)
    return features


def rectify_top(color: U8, corners_px: F64, size: int = CROP_PX) -> U8:
    """Warp the quadrilateral ``corners_px`` (clockwise from the top-left) to a square."""
    dst = np.array([[0, 0], [size - 1, 0], [size - 1, size - 1], [0, size - 1]], np.float32)
    homography = cv2.getPerspectiveTransform(corners_px.astype(np.float32), dst)
    warped = cv2.warpPerspective(
        color, homography, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return cast(U8, warped)


def to_gray(image: U8) -> U8:
    if image.ndim == 3:
        return cast(U8, cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    return image
