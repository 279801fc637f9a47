"""The flat top faces of the foreground, cut apart where one object meets another.

Blocks of a written expression stand 0–3 mm apart and the height map joins them. What
separates them in the image is a thin line darker than both sides: the bevelled rims, the
shadowed slot. A relative black-hat (closing minus image, over the closing) finds such
*valleys* at any brightness. Three things look like valleys and are not cuts:

* **Printed ink.** A glyph is darker than its face *and* of another hue, where shading (a
  rim, a side face, a slot's shadow) scales the face's colour and keeps its chromaticity.
  Ink is recognised by that, whatever its position on the face.
* **Anything else enclosed by one face and dark enough to be ink** (a black glyph has no
  hue of its own): enclosed holes whose mean darkness is that of ink are filled again.
* **Noise**: enclosed holes of a few pixels are filled.

Depth adds its own cuts (occluding edges) and removes side faces (steep surfaces); where
depth is missing, a side is told by its shading: lit from above, a side is at most ~¾ as
bright as the top next to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from assistd.perception.arrays import F32, U8, BoolArray

VALLEY_KERNEL = 5
"""Black-hat window: lines up to 4 px wide (two rims and a slot at 0.6 m) are valleys; a
side face (~15 px) is not."""
VALLEY_DEPTH = 0.10
"""A pixel 10 % darker than its closing is in a valley (a rim is 10–20 % darker)."""
_INK_DARKNESS = 0.25
_INK_CHROMA = 0.05
"""Ink moves a pixel's chromaticity (each of b, g, r over their sum) by more than this; a
shaded face stays within ~0.03."""
_ENCLOSED_INK = 0.2
"""Mean darkness of an enclosed hole that is ink: glyph holes measure 0.25–0.4 (ink with
its anti-aliased border), rim lines 0.05–0.15."""
_SPECK_PX = 24
_DIM = 0.75
"""Without depth, a pixel under 75 % of the brightest surface within 12 px is a side."""

_KERNEL = cv2.getStructuringElement(cv2.MORPH_RECT, (VALLEY_KERNEL, VALLEY_KERNEL))
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_DISK5 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
_SQUARE2 = np.ones((2, 2), np.uint8)
_SQUARE25 = np.ones((25, 25), np.uint8)


@dataclass(frozen=True, slots=True, eq=False)
class Tops:
    """The flat, uncut top faces of a crop and the maps they were found with."""

    filled: U8
    """0/1: the foreground less valleys, cuts and sides, glyphs filled back in."""
    darkness: F32
    """How much darker each pixel is than its 5×5 closing, relative to it."""
    ink: BoolArray
    """Printed glyphs with their anti-aliased borders."""


def flat_tops(
    color: U8,
    mask: BoolArray,
    cuts: BoolArray | None = None,
    steep: BoolArray | None = None,
    unmeasured: BoolArray | None = None,
) -> Tops:
    """Cut ``mask`` at colour valleys and depth ``cuts``, less ``steep`` sides; where depth
    is ``unmeasured``, sides are told by their shading instead."""
    closed_bgr = cast(U8, cv2.morphologyEx(color, cv2.MORPH_CLOSE, _KERNEL))
    gray = cast(U8, cv2.cvtColor(color, cv2.COLOR_BGR2GRAY))
    closed = cast(U8, cv2.cvtColor(closed_bgr, cv2.COLOR_BGR2GRAY))
    darkness = cv2.subtract(closed, gray).astype(np.float32)
    darkness /= np.maximum(closed, np.uint8(16)).astype(np.float32)
    ink = _ink(color, closed_bgr, darkness)
    valley = (darkness > np.float32(VALLEY_DEPTH)) & ~ink
    if cuts is not None:
        valley |= cuts
    # Widen the cut by a pixel: a one-pixel diagonal line leaves the pieces 8-connected.
    widened = cv2.dilate(valley.view(np.uint8), _CROSS)
    cores = mask & ~widened.view(np.bool_)
    filled = _fill_enclosed_ink(cores.view(np.uint8), darkness)
    sides = np.zeros(mask.shape, np.bool_) if steep is None else steep.copy()
    if unmeasured is not None:
        sides |= unmeasured & shaded(gray) & ~ink
    # After the filling, so a side band along an outline opens no glyph; depth noise makes
    # isolated "steep" pixels on a flat top, which the opening removes.
    opened = cast(U8, cv2.morphologyEx(sides.view(np.uint8), cv2.MORPH_OPEN, _SQUARE2))
    filled &= 1 - opened
    return Tops(filled, darkness, ink)


def _ink(color: U8, closed: U8, darkness: F32) -> BoolArray:
    """Dark pixels whose chromaticity differs from the face's, grown over their border."""
    ys, xs = np.nonzero(darkness > np.float32(_INK_DARKNESS))
    core = np.zeros(darkness.shape, np.uint8)
    if ys.size:
        c = color[ys, xs].astype(np.float32) + np.float32(1.0)
        f = closed[ys, xs].astype(np.float32) + np.float32(1.0)
        shift = np.abs(c / c.sum(axis=1, keepdims=True) - f / f.sum(axis=1, keepdims=True))
        hue = shift.max(axis=1) > np.float32(_INK_CHROMA)
        core[ys[hue], xs[hue]] = 1
    return cast(BoolArray, cv2.dilate(core, _DISK5).view(np.bool_))


def _fill_enclosed_ink(cores: U8, darkness: F32) -> U8:
    """Fill enclosed holes that are ink-dark or tiny; keep those that are rim lines.

    The rim line between two touching blocks leaves an enclosed hole when it stops short
    of the outline at both ends; it is far less dark than ink.
    """
    contours, _ = cv2.findContours(cores, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    outline = np.zeros_like(cores)
    cv2.drawContours(outline, contours, -1, 1, thickness=cv2.FILLED)
    holes = outline & (1 - cores)
    count, found = cv2.connectedComponents(holes, connectivity=4)
    labels = np.asarray(found, np.int32)
    if count <= 1:
        return cores
    flat = labels.ravel()
    pixels = np.bincount(flat, minlength=count)
    total = np.bincount(flat, weights=darkness.ravel(), minlength=count)
    fill = (total / np.maximum(pixels, 1) > _ENCLOSED_INK) | (pixels < _SPECK_PX)
    fill[0] = False
    return cast(U8, cores | fill[labels].view(np.uint8))


def shaded(gray: U8) -> BoolArray:
    """Pixels much darker than the brightest surface within 12 px: side faces in light
    from above (a front face ~16 px tall still sees its top)."""
    brightest = cv2.dilate(gray, _SQUARE25)
    dim = gray.astype(np.float32) < np.float32(_DIM) * brightest.astype(np.float32)
    return cast(BoolArray, dim)
