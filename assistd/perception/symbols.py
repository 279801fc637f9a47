"""Reading the symbol printed on a block's top, for the rules planner.

The glyph on the rectified top (:mod:`assistd.perception.glyph_features`: rectification, ink,
the features of its four quarter turns) is classified by a small network (:class:`SymbolModel`,
weights in ``assistd/data/symbols/reader.npz``) into the fifteen symbols or *reject*. The
network was trained by ``tools/train_symbol_reader.py`` on glyphs printed from font families
the simulator never prints with; a turned glyph that is not a symbol upright (a 7 on its side,
an underlined 6 upside down) is a *reject* in training, so the turn that reads is the upright
one.

It abstains rather than guesses (``symbol = None``): below ``symbol_min_confidence``, when two
turns read as different symbols (an un-underlined 6 is a 9 upside down) and the upright one is
not preferred, or when part of the face is hidden. Blocks a user taught with
``assistd calibrate symbols`` (``perception.symbol_templates``) are matched first by
normalised cross-correlation with their own photographed faces (:class:`TemplateMatcher`).

Symbols are the planner's internal ASCII: ``0``–``9``, ``+``, ``-``, ``*`` (×), ``/`` (÷), ``=``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import cast

import cv2
import numpy as np

from assistd.errors import ConfigError
from assistd.package_data import data_dir
from assistd.perception.arrays import F32, U8
from assistd.perception.glyph_features import (
    CROP_PX,
    FEATURE_VERSION,
    MARGIN_PX,
    Glyph,
    glyph_image,
    to_gray,
    turn_features,
    underline_offset,
)
from assistd.symbols import SYMBOLS as SYMBOLS  # the alphabet it reads, re-exported

REJECT = "reject"
"""The network's sixteenth class: not a symbol as it lies (blank, a letter, a turned digit)."""
FILE_NAMES: dict[str, str] = {s: s for s in "0123456789"} | {
    "+": "plus",
    "-": "minus",
    "*": "times",
    "/": "divide",
    "=": "equals",
}
"""Template file stems (``plus.png``…): symbol characters make poor file names."""
TAUGHT_DIR = "symbols"
"""The folder in the calibration where ``assistd calibrate symbols`` stores taught faces."""


_VISIBLE_FLOOR, _VISIBLE_FULL = 0.75, 0.85
"""Share of its footprint the visible top covers: whole tops cover 0.84–1.0; under 0.75
something hides part of the face, and a glyph read from part of itself is a guess."""
_AMBIGUOUS_P = 0.3
"""A second turn reading another symbol at this probability makes the block ambiguous."""
PLAUSIBLE_P = 0.02
"""A symbol the network gives less than this at every turn is not what the face shows: an
abstention still rules it out (a pale "=" it will not read is not the "6" a sum needs)."""


@dataclass(frozen=True, slots=True)
class Reading:
    symbol: str | None
    """None: abstained."""
    confidence: float
    best: str
    """The best-read symbol, even when abstaining (for logs); empty for a blank face."""
    score: float
    """The best symbol's probability (network) or correlation (taught templates)."""
    runner_up: str
    runner_up_score: float
    quarter_turns: int
    """How far the glyph is turned clockwise from upright in the rectified crop, in 90° steps."""
    source: str = "model"
    """What read it: ``model`` (the default network) or ``taught`` (the user's templates)."""
    could_be: tuple[str, ...] | None = None
    """The symbols the network does not rule out (at least :data:`PLAUSIBLE_P` at some turn),
    best first; None where it cannot say (taught templates, a blank or unread face)."""


_BLANK = Reading(None, 0.0, "", 0.0, "", 0.0, 0)
NOT_READ = Reading(None, 0.0, "", 0.0, "", 0.0, 0, source="none")
"""What the parser gives an object it does not read (one lower than any block)."""


# --- the network ----------------------------------------------------------------------------


class SymbolModel:
    """A one-hidden-layer network over :func:`turn_features`, from a weights file."""

    def __init__(self, path: Path) -> None:
        try:
            with np.load(path) as data:
                version = int(data["feature_version"])
                self.classes: tuple[str, ...] = tuple(str(c) for c in data["classes"])
                self._mean = data["mean"].astype(np.float32)
                self._scale = data["scale"].astype(np.float32)
                self._w1 = data["w1"].astype(np.float32)
                self._b1 = data["b1"].astype(np.float32)
                self._w2 = data["w2"].astype(np.float32)
                self._b2 = data["b2"].astype(np.float32)
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"symbol reader weights {path}: cannot load ({exc})") from exc
        if version != FEATURE_VERSION:
            raise ConfigError(
                f"symbol reader weights {path}: trained on features v{version}, "
                f"this reader computes v{FEATURE_VERSION}; "
                "retrain with tools/train_symbol_reader.py"
            )

    def probabilities(self, features: F32) -> F32:
        """Class probabilities, one row per feature row."""
        x = (features - self._mean) * self._scale
        # cv2.gemm, not numpy: BLAS worker threads woken for a 4-row product cost more than
        # the product itself.
        hidden = cv2.gemm(x, self._w1, 1.0, None, 0.0) + self._b1  # type: ignore[call-overload]
        np.maximum(hidden, 0.0, out=hidden)
        logits = cv2.gemm(hidden, self._w2, 1.0, None, 0.0) + self._b2  # type: ignore[call-overload]
        logits -= logits.max(axis=1, keepdims=True)
        e = np.exp(logits)
        return cast(F32, e / e.sum(axis=1, keepdims=True))


def default_model() -> SymbolModel:
    """The shipped network (trained on font families the simulator does not print with)."""
    return SymbolModel(data_dir("symbols") / "reader.npz")


# --- taught faces ---------------------------------------------------------------------------


class TemplateMatcher:
    """Normalised cross-correlation with photographed faces of a user's own blocks, in all
    four quarter turns, over a few pixels of shift."""

    _SHIFT_PX = 3
    SCORE_FLOOR, SCORE_FULL = 0.6, 0.85
    """Correlation that gives no / full confidence."""
    _MARGIN_FULL = 0.025
    """A best score this far above the best *other* symbol gives full confidence."""

    def __init__(self, templates: Mapping[str, U8]) -> None:
        if not templates:
            raise ValueError("no symbol templates")
        self.symbols = frozenset(templates)
        size = CROP_PX - 2 * (MARGIN_PX + self._SHIFT_PX)
        m = MARGIN_PX + self._SHIFT_PX
        names: list[str] = []
        turns: list[int] = []
        rows: list[F32] = []
        for symbol, image in templates.items():
            face = cv2.resize(to_gray(image), (CROP_PX, CROP_PX), interpolation=cv2.INTER_AREA)
            patch = face[m : m + size, m : m + size].astype(np.float32)
            for quarter in range(4):
                names.append(symbol)
                turns.append(quarter)
                rows.append(_normalised(np.rot90(patch, -quarter).ravel()))
        self._names, self._turns = names, turns
        self._bank = np.stack(rows)  # templates × pixels, zero mean, unit norm
        self._size = size

    def match(self, crop: U8, visible: float, prefer_upright: bool) -> Reading:
        gray = to_gray(crop)
        if gray.shape != (CROP_PX, CROP_PX):
            gray = cast(U8, cv2.resize(gray, (CROP_PX, CROP_PX), interpolation=cv2.INTER_AREA))
        m = MARGIN_PX
        search = gray[m : CROP_PX - m, m : CROP_PX - m].astype(np.float32)
        windows = np.lib.stride_tricks.sliding_window_view(search, (self._size, self._size))
        flat = windows.reshape(-1, self._size * self._size)
        flat = flat - flat.mean(axis=1, keepdims=True)
        flat /= np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-6)
        product = cv2.gemm(flat, self._bank, 1.0, None, 0.0, flags=cv2.GEMM_2_T)  # type: ignore[call-overload]
        scores = np.asarray(product).max(axis=0)
        if prefer_upright:  # settles a 6 against its turned 9 when they are close
            scores = scores + np.where(np.array(self._turns) == 0, 0.015, 0.0)
        best: dict[str, tuple[float, int]] = {}
        for name, quarter, score in zip(self._names, self._turns, scores.tolist(), strict=True):
            if name not in best or score > best[name][0]:
                best[name] = (score, quarter)
        ranked = sorted(best.items(), key=lambda item: -item[1][0])
        top, (s1, quarter) = ranked[0]
        second, (s2, _) = ranked[1] if len(ranked) > 1 else ("", (-1.0, 0))
        quality = np.clip((s1 - self.SCORE_FLOOR) / (self.SCORE_FULL - self.SCORE_FLOOR), 0, 1)
        margin = np.clip((s1 - s2) / self._MARGIN_FULL, 0.0, 1.0)
        confidence = float(quality * margin * _seen(visible))
        return Reading(
            top, round(confidence, 3), top, round(s1, 3), second, round(s2, 3), quarter, "taught"
        )


# --- the reader -----------------------------------------------------------------------------


class SymbolReader:
    """The default network, with a user's taught faces (if any) consulted first."""

    def __init__(
        self,
        model: SymbolModel | None = None,
        templates: Mapping[str, U8] | None = None,
        min_confidence: float = 0.8,
        prefer_upright: bool = True,
    ) -> None:
        """``prefer_upright``: where blocks are put down to read upright in the image (the
        simulator; a camera facing the person), a face whose turns read as two symbols (an
        un-underlined 6 is a 9 upside down) is read as it lies rather than abstained on."""
        self.model = model or default_model()
        self.taught = TemplateMatcher(templates) if templates else None
        self.min_confidence = min_confidence
        self.prefer_upright = prefer_upright

    @classmethod
    def from_folder(
        cls, folder: Path, min_confidence: float = 0.8, prefer_upright: bool = True
    ) -> SymbolReader:
        return cls(None, load_glyph_images(folder), min_confidence, prefer_upright)

    def read(self, crop: U8, visible: float = 1.0) -> Reading:
        """Read a rectified top face (``CROP_PX`` square, BGR or grey); ``visible`` is the
        share of the face that is in view (see :attr:`MeasuredObject.top_fill`)."""
        glyph = glyph_image(crop)
        if glyph is None:
            return _BLANK
        reading = self._read_model(glyph, crop, visible)
        if self.taught is None:
            return reading
        # The user's faces know their print; the network knows symbols the user did not
        # teach. Where they disagree (the network reads an untaught symbol, a taught face
        # matches too), only a close match to the user's own face (correlation at the full
        # mark) wins; otherwise the block is abstained on.
        taught = self.taught.match(crop, visible, self.prefer_upright)
        untaught = reading.symbol is not None and reading.symbol not in self.taught.symbols
        if taught.confidence >= self.min_confidence:
            close = taught.score >= TemplateMatcher.SCORE_FULL
            return taught if not untaught or close else _abstained(taught)
        if untaught:
            return reading
        return _abstained(taught)  # with the best taught match, for the logs

    def _read_model(self, glyph: Glyph, crop: U8, visible: float) -> Reading:
        probs = self.model.probabilities(turn_features(glyph))
        classes = self.model.classes
        symbol_cols = [i for i, c in enumerate(classes) if c != REJECT]
        sub = probs[:, symbol_cols]
        turn_best = sub.argmax(axis=1)
        turn_p = sub.max(axis=1)
        order = np.argsort(-turn_p)
        t1 = int(order[0])
        best, p1 = classes[symbol_cols[turn_best[t1]]], float(turn_p[t1])
        # The strongest reading of a *different* symbol, at any turn.
        others = sub.copy()
        others[:, turn_best[t1]] = 0.0
        t2, j2 = (int(i) for i in np.unravel_index(int(others.argmax()), others.shape))
        runner, p2 = classes[symbol_cols[j2]], float(others[t2, j2])
        confidence = p1 * _seen(visible)
        bar = underline_offset(crop) if {best, runner} == {"6", "9"} and t2 != t1 else None
        if bar is not None:
            # An underlined 6 or 9: the network is sure it is one of the two (as strongly as
            # its better turn says); the turn that puts the bar underneath tells which.
            sure = max(p1, p2)
            t1 = _turn_putting_below(bar)
            six, nine = probs[t1, classes.index("6")], probs[t1, classes.index("9")]
            best, p1 = ("6", sure) if six >= nine else ("9", sure)
            confidence = sure * _seen(visible)
        elif p2 >= _AMBIGUOUS_P and t2 != t1:
            # Two turns read as two symbols. Upright in the image wins where that is the rule.
            upright = classes[symbol_cols[turn_best[0]]]
            if self.prefer_upright and float(turn_p[0]) >= _AMBIGUOUS_P:
                best, p1, t1 = upright, float(turn_p[0]), 0
                confidence = p1 * _seen(visible)
            else:
                confidence = 0.0
        peak = sub.max(axis=0)
        could_be = tuple(
            classes[symbol_cols[j]] for j in np.argsort(-peak) if peak[j] >= PLAUSIBLE_P
        )
        reading = Reading(
            best,
            round(confidence, 3),
            best,
            round(p1, 3),
            runner,
            round(p2, 3),
            t1,
            could_be=could_be,
        )
        return _accepted(reading, self.min_confidence)


def _turn_putting_below(offset: tuple[float, float]) -> int:
    """The quarter turn (as :func:`turn_features` numbers them) after which ``offset`` points
    down the image: ``np.rot90`` once maps an offset (rows, columns) to (−columns, rows)."""
    dr, dc = offset
    for turn in range(4):
        if dr > 0 and abs(dr) >= abs(dc):
            return turn
        dr, dc = -dc, dr
    return 0


def _accepted(reading: Reading, floor: float) -> Reading:
    return reading if reading.confidence >= floor else _abstained(reading)


def _abstained(reading: Reading) -> Reading:
    """The same reading with no symbol: what was best stays for the logs."""
    return replace(reading, symbol=None)


def _seen(visible: float) -> float:
    return float(np.clip((visible - _VISIBLE_FLOOR) / (_VISIBLE_FULL - _VISIBLE_FLOOR), 0.0, 1.0))


def _normalised(values: F32) -> F32:
    centred = values - values.mean()
    result: F32 = centred / max(float(np.linalg.norm(centred)), 1e-6)
    return result


def load_glyph_images(folder: Path) -> dict[str, U8]:
    """One image per symbol, ``<name>.png`` (or .jpg) with names from :data:`FILE_NAMES`."""
    if not folder.is_dir():
        raise ConfigError(f"perception.symbol_templates: {folder} is not a folder")
    templates: dict[str, U8] = {}
    for symbol, stem in FILE_NAMES.items():
        path = next((folder / f"{stem}{ext}" for ext in (".png", ".jpg", ".jpeg")
                     if (folder / f"{stem}{ext}").is_file()), None)  # fmt: skip
        if path is None:
            continue
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise ConfigError(f"perception.symbol_templates: cannot read {path}")
        templates[symbol] = cast(U8, image)
    if not templates:
        raise ConfigError(
            f"perception.symbol_templates: {folder} holds none of the glyph images "
            f"({', '.join(f'{n}.png' for n in FILE_NAMES.values())})"
        )
    return templates
