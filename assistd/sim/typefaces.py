"""How the simulator prints block tops: a scenario's print, and the drawing of one top.

The faces are real TrueType/OpenType fonts (:mod:`assistd.fonts`, the shipped catalogue). Each
scenario prints all its blocks in one :class:`BlockPrint`: a face from the :func:`rotation`,
a glyph height and the forms of ×, ÷ and − (:func:`choose_print`, seeded). The symbol reader
is trained on other families, so these are held out from it.

A top (:func:`print_top`) is drawn with Pillow at 4× and area-averaged down: the glyph centred
on its ink bounding box, the digits' (median) height a given fraction of the face, operators
at the same font size (their own proportions), 6 and 9 underlined as real number blocks are,
and a slightly darker rim, the bevelled edge of a wooden block. Pillow is imported only here,
when a top is first drawn (extra ``sim``).
"""

from __future__ import annotations

import functools
import random
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.errors import ConfigError
from assistd.fonts import Typeface, rotation, typeface

if TYPE_CHECKING:
    from PIL import ImageFont

BGR = tuple[int, int, int]
U8 = npt.NDArray[np.uint8]

DEFAULT_TYPEFACE = "Liberation Sans Regular"
"""The face of a world made without a scenario (:class:`BlockPrint`'s default)."""
HEIGHT_RANGE = (0.5, 0.68)
"""The digits' height, as a fraction of the face, that :func:`choose_print` draws from."""
MULTIPLY_FORMS = ("×", "*")
DIVIDE_FORMS = ("÷", "/")
MINUS_FORMS = ("\u2212", "-")
"""The minus sign U+2212 or the hyphen-minus."""

_INK_DIGIT: BGR = (70, 38, 22)  # dark navy
_INK_OPERATOR: BGR = (38, 32, 160)  # deep red: operators stand out from digits
_SUPERSAMPLE = 4
_REF_PX = 400
"""Font size at which a face's proportions are measured (they scale with the size)."""
_MAX_EXTENT = 0.86
"""No symbol (6 and 9 with their underline) is taller or wider than this fraction of the face."""
_UNDERLINE_GAP = 0.10
"""Gap between a 6 or 9 and its underline, in digit heights."""
_UNDERLINE_WIDTH = 0.7
"""Underline length, in the digit's ink width."""


# --- a scenario's print ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BlockPrint:
    """How a set of blocks is printed: the face, the digits' height and the operators' forms.

    Plain values (a face by name), so a world carrying it pickles to the render process."""

    typeface: str = DEFAULT_TYPEFACE
    height: float = 0.6
    """The digits' (median) ink height as a fraction of the face's edge."""
    multiply: str = "×"
    divide: str = "÷"
    minus: str = "\u2212"

    def __post_init__(self) -> None:
        typeface(self.typeface)
        if not 0.2 <= self.height <= 0.75:
            raise ValueError(f"glyph height {self.height} is outside 0.2–0.75 of the face")
        for value, forms in (
            (self.multiply, MULTIPLY_FORMS),
            (self.divide, DIVIDE_FORMS),
            (self.minus, MINUS_FORMS),
        ):
            if value not in forms:
                raise ValueError(f"operator form {value!r} is not one of {' '.join(forms)}")

    @property
    def face(self) -> Typeface:
        return typeface(self.typeface)

    def printed(self, symbol: str) -> str:
        """The character printed for an internal symbol (``"*"`` → ``"×"``); the ASCII form
        where the face lacks the chosen one."""
        form = {"*": self.multiply, "/": self.divide, "-": self.minus}.get(symbol, symbol)
        return form if self.face.has(form) else symbol


def choose_print(seed: int, typeface: str | None = None) -> BlockPrint:
    """The print of a scenario with this seed: a face from the :func:`rotation` (or the one
    named), a height in :data:`HEIGHT_RANGE` and operator forms; the same seed, the same
    print (a forced face keeps the seed's height and forms)."""
    rng = random.Random(f"assistd-block-print:{seed}")
    faces = rotation()
    face = faces[rng.randrange(len(faces))]
    lo, hi = HEIGHT_RANGE
    height = round(rng.uniform(lo, hi), 3)
    multiply = MULTIPLY_FORMS[0] if rng.random() < 0.7 else MULTIPLY_FORMS[1]
    divide = DIVIDE_FORMS[0] if rng.random() < 0.7 else DIVIDE_FORMS[1]
    minus = MINUS_FORMS[0] if rng.random() < 0.5 else MINUS_FORMS[1]
    return BlockPrint(
        typeface=face.name if typeface is None else typeface,
        height=height,
        multiply=multiply,
        divide=divide,
        minus=minus,
    )


# --- drawing --------------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _font(path: Path, px: int) -> ImageFont.FreeTypeFont:
    try:
        from PIL import ImageFont
    except ImportError:
        raise ConfigError(
            "the simulator prints its blocks with Pillow: pip install 'assistd[sim]'"
        ) from None
    return ImageFont.truetype(str(path), px, layout_engine=ImageFont.Layout.BASIC)


def _ink(char: str, font: ImageFont.FreeTypeFont) -> U8:
    """The glyph's coverage (0–255), cropped to its ink bounding box."""
    from PIL import Image, ImageDraw

    left, top, right, bottom = font.getbbox(char)
    pad = 4
    w, h = int(right - left) + 2 * pad, int(bottom - top) + 2 * pad
    canvas = Image.new("L", (max(w, 1), max(h, 1)), 0)
    ImageDraw.Draw(canvas).text((pad - left, pad - top), char, font=font, fill=255)
    box = canvas.getbbox()
    if box is None:
        raise ValueError(f"the face draws no ink for {char!r}")
    return np.asarray(canvas.crop(box), dtype=np.uint8)


@dataclass(frozen=True, slots=True)
class _Metrics:
    digit_height: float
    """Median ink height of the digits at :data:`_REF_PX`."""
    underline: float
    """Underline thickness at :data:`_REF_PX` (the hyphen's: the face's stroke weight)."""
    extent: float
    """The largest ink height or width of any symbol of the print, 6 and 9 underlined."""


@functools.cache
def _metrics(block_print: BlockPrint) -> _Metrics:
    face = block_print.face
    font = _font(face.path, _REF_PX)
    digit_h = statistics.median(_ink(d, font).shape[0] for d in "0123456789")
    underline = 0.8 * _ink("-", font).shape[0]
    extent = 0.0
    for symbol in (*"0123456789", "+", "-", "*", "/", "="):
        h, w = _ink(block_print.printed(symbol), font).shape
        if symbol in "69":
            h += _UNDERLINE_GAP * digit_h + underline
        extent = max(extent, h, w)
    return _Metrics(float(digit_h), float(underline), float(extent))


def print_top(
    symbol: str, face_colour: BGR, block_print: BlockPrint | None = None, size: int = 64
) -> U8:
    """The printed top face of a block, ``size``×``size`` BGR: the symbol upright, reading
    left→right, in ``block_print`` (default :class:`BlockPrint`) on ``face_colour``."""
    if symbol not in "0123456789+-*/=" or len(symbol) != 1:
        raise ValueError(f"no glyph for symbol {symbol!r}")
    bp = block_print if block_print is not None else BlockPrint()
    big = size * _SUPERSAMPLE
    m = _metrics(bp)
    scale = min(bp.height * big / m.digit_height, _MAX_EXTENT * big / m.extent)
    font = _font(bp.face.path, max(round(_REF_PX * scale), 1))
    glyph = _ink(bp.printed(symbol), font).astype(np.float32)
    if symbol in "69":
        gh, gw = glyph.shape
        gap = round(_UNDERLINE_GAP * m.digit_height * scale)
        thick = max(round(m.underline * scale), 2)
        width = max(round(_UNDERLINE_WIDTH * gw), thick)
        shape = (gh + gap + thick, max(gw, width))
        ink = np.zeros(shape, np.float32)
        x0 = (shape[1] - gw) // 2
        ink[:gh, x0 : x0 + gw] = glyph
        u0 = (shape[1] - width) // 2
        ink[gh + gap :, u0 : u0 + width] = 255.0
        glyph = ink
    alpha = np.zeros((big, big), np.float32)
    gh, gw = glyph.shape
    y0, x0 = (big - gh) // 2, (big - gw) // 2
    alpha[y0 : y0 + gh, x0 : x0 + gw] = glyph / 255.0
    ink_bgr = np.array(_INK_DIGIT if symbol.isdigit() else _INK_OPERATOR, np.float32)
    face = np.array(face_colour, np.float32)
    img = face + alpha[..., None] * (ink_bgr - face)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    # A slightly darker rim: the bevelled edge of a wooden block.
    rim = tuple(int(v * 0.82) for v in face_colour)
    cv2.rectangle(img, (0, 0), (big - 1, big - 1), rim, big // 20)
    return cast(U8, cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA))
