"""``assistd calibrate symbols``: teach the symbol reader a user's own blocks in one step.

The person lays the blocks out in view; one frame is taken from the configured camera (after
a short warm-up, so auto-exposure has settled), parsed as the daemon parses, and the blocks
are numbered in image order (rows top to bottom, each left to right). A marked image (each
top outlined and labelled ``#3 5`` or ``#4 ?``) and a table (number, position on the table
in the base frame, reading, confidence) show what the reader read. Each block then gets a
label: the reading accepted, a correction, or *skip* (not one of the symbol blocks). Every
labelled block's rectified top face is stored as ``<folder>/<stem>.png`` (stems from
:data:`~assistd.perception.symbols.FILE_NAMES`), written atomically; faces of symbols not
taught this time are kept. Two blocks with the same label: the face with more contrast
(ink against face) is kept, the first in the table on a tie. The frame is then read again
with the taught faces to say how many blocks now read as labelled.

The folder defaults to ``symbols/`` in ``calibration.dir`` (where
:func:`~assistd.perception.parser.symbol_templates_dir` finds it for the daemon); the
nominal calibration shipped inside the package is refused: it is not the robot's own.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.config import Config
from assistd.errors import ConfigError, EndOfStream, SourceError, StorageError
from assistd.geometry.calibration import Calibration
from assistd.perception.object_measure import MeasuredObject
from assistd.perception.symbols import (
    FILE_NAMES,
    SYMBOLS,
    TAUGHT_DIR,
    Reading,
    SymbolReader,
    rectify_top,
)
from assistd.storage import replace_atomically
from assistd.types import Frame

U8 = npt.NDArray[np.uint8]

FACE_PX = 64
"""Stored face size (the matcher resizes it to the crop it reads; 64 px is for people)."""
WARMUP_FRAMES = 10
"""Frames read and dropped before the one taught from (auto-exposure, the first frames)."""
MIN_FILL = 0.75
"""A face covered below this share of its footprint (something hides part of it) is not
taught: the reader does not read such faces either."""
SKIP = "."

_WORDS: dict[str, str] = {
    "plus": "+",
    "minus": "-",
    "times": "*",
    "divide": "/",
    "equals": "=",
    "×": "*",
    "÷": "/",
    "−": "-",
    "–": "-",
}
SYMBOL_HELP = "0-9 + - * / =, or × ÷ −, or plus minus times divide equals; . skips"


def parse_symbol(text: str) -> str | None:
    """A typed label as an internal symbol; None for :data:`SKIP`. ValueError otherwise."""
    value = text.strip()
    if value == SKIP:
        return None
    symbol = _WORDS.get(value.lower(), value)
    if symbol not in SYMBOLS:
        raise ValueError(f"{value!r} is not a symbol ({SYMBOL_HELP})")
    return symbol


def parse_labels(text: str) -> dict[int, str | None]:
    """``"1=5,2=+,3=."`` → ``{1: "5", 2: "+", 3: None}`` (ConfigError naming the bad entry)."""
    labels: dict[int, str | None] = {}
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        number, sep, value = entry.partition("=")
        number = number.strip().lstrip("#")
        if not sep or not number.isdigit():
            raise ConfigError(f"--labels {entry!r}: expected BLOCK=SYMBOL, e.g. 3=5 or 4=.")
        if not value.strip():
            raise ConfigError(f"--labels {entry!r}: no symbol for block {number}")
        try:
            symbol = parse_symbol(value)
        except ValueError as exc:
            raise ConfigError(f"--labels {entry!r}: {exc}") from None
        if int(number) in labels:
            raise ConfigError(f"--labels: block {number} is labelled twice")
        labels[int(number)] = symbol
    return labels


# --- what the camera sees ----------------------------------------------------------------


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


# --- deciding and storing ------------------------------------------------------------------


@dataclass(frozen=True)
class Decision:
    block: SeenBlock
    label: str | None
    """None: skipped."""
    how: str
    """``read`` (reading accepted), ``labelled`` (given or corrected), ``skipped``."""

    def describe(self) -> str:
        b = self.block
        if self.label is None:
            why = "" if self.how == "skipped" else f" ({self.how})"
            return f"#{b.number} skipped{why}"
        if self.how == "labelled" and b.reading.symbol not in (None, self.label):
            return f"#{b.number} {self.label} (labelled; read {b.read})"
        return f"#{b.number} {self.label} ({self.how})"


def decide_from_labels(blocks: list[SeenBlock], labels: Mapping[int, str | None]) -> list[Decision]:
    """Blocks named in ``labels`` take their label; the others keep their reading, or are
    skipped when it abstained. A number not in the table is a ConfigError."""
    numbers = {b.number for b in blocks}
    unknown = sorted(set(labels) - numbers)
    if unknown:
        listed = ", ".join(f"#{n}" for n in unknown)
        raise ConfigError(f"--labels: no block {listed} in the table (it has #1-#{len(blocks)})")
    decisions = []
    for b in blocks:
        if b.number in labels:
            label = labels[b.number]
            decisions.append(Decision(b, label, "labelled" if label is not None else "skipped"))
        elif b.reading.symbol is not None:
            decisions.append(Decision(b, b.reading.symbol, "read"))
        else:
            decisions.append(Decision(b, None, "not read, no label"))
    return decisions


def ask_each(
    blocks: list[SeenBlock], ask: Callable[[str], str], say: Callable[[str], None]
) -> list[Decision]:
    """Ask for every block: Enter accepts the reading (skips an unread block), a symbol
    corrects it, ``.`` skips it; anything else is asked again."""
    say(f"for each block: Enter accepts its reading, a symbol corrects it ({SYMBOL_HELP})")
    decisions = []
    for b in blocks:
        if b.reading.symbol is not None:
            prompt = f"#{b.number} reads {b.reading.symbol} ({b.reading.confidence:.2f})"
        else:
            prompt = f"#{b.number} not read (Enter skips it)"
        while True:
            answer = ask(prompt).strip()
            if not answer:
                label, how = b.reading.symbol, "read" if b.reading.symbol else "skipped"
                break
            try:
                label = parse_symbol(answer)
            except ValueError as exc:
                say(f"  {exc}")
                continue
            how = (
                "skipped" if label is None else "read" if label == b.reading.symbol else "labelled"
            )
            break
        decisions.append(Decision(b, label, how))
    return decisions


@dataclass
class Chosen:
    """The face stored per symbol, and the notes on what was left out."""

    faces: dict[str, SeenBlock] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def choose_faces(decisions: list[Decision]) -> Chosen:
    """One block per label: the face with more contrast, the first on a tie; faces partly
    hidden are not taught."""
    chosen = Chosen()
    for d in decisions:
        if d.label is None:
            continue
        b = d.block
        if b.obj.top_fill < MIN_FILL:
            chosen.notes.append(
                f"#{b.number}: its face is partly hidden ({b.obj.top_fill:.0%} in view): not taught"
            )
            continue
        kept = chosen.faces.get(d.label)
        if kept is None:
            chosen.faces[d.label] = b
        elif b.contrast > kept.contrast:
            chosen.notes.append(
                f"#{kept.number} and #{b.number} are both {d.label}: "
                f"keeping #{b.number}'s face (more contrast)"
            )
            chosen.faces[d.label] = b
        else:
            chosen.notes.append(
                f"#{kept.number} and #{b.number} are both {d.label}: keeping #{kept.number}'s face"
            )
    return chosen


def teach_folder(config: Config, out: Path | None) -> Path:
    """``out``, else ``symbols/`` in ``calibration.dir``; the package's own nominal
    calibration is refused (ConfigError)."""
    if out is not None:
        return out
    from assistd.package_data import CALIBRATION_DIR

    cal_dir = config.calibration.dir
    if cal_dir.resolve() == CALIBRATION_DIR.resolve():
        raise ConfigError(
            f"calibration.dir is the nominal calibration shipped inside assistd ({cal_dir}): "
            "set calibration.dir to the robot's own folder (a copy of it), or give --out DIR"
        )
    return cal_dir / TAUGHT_DIR


def write_faces(folder: Path, faces: Mapping[str, SeenBlock]) -> list[Path]:
    """``<folder>/<stem>.png`` per symbol, each replaced atomically; other files stay."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(f"cannot create {folder}: {exc.strerror or exc}") from exc
    written = []
    for symbol, block in faces.items():
        path = folder / f"{FILE_NAMES[symbol]}.png"
        write_png_atomic(path, block.face)
        written.append(path)
    return written


def write_png_atomic(path: Path, image: U8) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise StorageError(f"{path}: cannot encode the image")
    try:
        replace_atomically(path, data.tobytes(), fsync=True)
    except OSError as exc:
        raise StorageError(f"{path}: not written ({exc.strerror or exc})") from exc


@dataclass(frozen=True)
class Reread:
    decision: Decision
    reading: Reading

    @property
    def ok(self) -> bool:
        return self.reading.symbol == self.decision.label


def reread(
    folder: Path, decisions: list[Decision], min_confidence: float, prefer_upright: bool
) -> list[Reread]:
    """Every block of the frame read again, with the faces now in ``folder``."""
    reader = SymbolReader.from_folder(folder, min_confidence, prefer_upright)
    return [Reread(d, reader.read(d.block.crop, visible=d.block.obj.top_fill)) for d in decisions]


# --- the whole step ------------------------------------------------------------------------


def teach_symbols(
    config: Config,
    *,
    labels: Mapping[int, str | None] | None,
    accept_all: bool,
    out: Path | None,
    image: Path,
    warmup: int,
    ask: Callable[[str], str],
    say: Callable[[str], None],
) -> bool:
    """Capture, show, label, store, read again. True when every labelled block reads as
    labelled with the taught faces. Bad input raises ConfigError; the camera, SourceError;
    a write, StorageError."""
    from assistd.geometry.calibration import load_from_config
    from assistd.perception.parser import Parser, symbol_templates_dir
    from assistd.storage import write_image

    folder = teach_folder(config, out)
    calibration = load_from_config(config.calibration)
    parser = Parser.from_config(config, calibration)
    frame = asyncio.run(capture(config, warmup))
    parsed = parser.parse_detailed(frame)
    blocks = survey(frame, parsed.objects, parsed.readings, calibration)

    try:
        image.parent.mkdir(parents=True, exist_ok=True)
        write_image(image, marked_image(frame, blocks))
    except (OSError, StorageError) as exc:
        raise StorageError(f"--image {image}: not written ({exc})") from exc
    if not blocks:
        raise ConfigError(
            f"no blocks found in the frame (see {image}): lay the blocks out on the table, "
            "in view and apart, and run it again"
        )
    read = sum(1 for b in blocks if b.reading.symbol is not None)
    say(f"{len(blocks)} blocks, {read} read; marked image: {image}")
    for line in table(blocks):
        say(line)

    if labels is not None or accept_all:
        decisions = decide_from_labels(blocks, labels or {})
    else:
        decisions = ask_each(blocks, ask, say)
    for d in decisions:
        say(f"decided: {d.describe()}")

    chosen = choose_faces(decisions)
    for note in chosen.notes:
        say(f"note: {note}")
    if not chosen.faces:
        raise ConfigError("nothing to teach: every block was skipped")
    before = {s for s, stem in FILE_NAMES.items() if (folder / f"{stem}.png").is_file()}
    write_faces(folder, chosen.faces)
    taught = " ".join(f"{s}(#{b.number})" for s, b in sorted(chosen.faces.items()))
    say(f"taught {len(chosen.faces)} faces to {folder}: {taught}")
    kept = sorted(before - set(chosen.faces))
    if kept:
        say(f"kept the faces taught before of: {' '.join(kept)}")

    perception = config.perception
    again = reread(
        folder, decisions, perception.symbol_min_confidence, perception.symbol_prefer_upright
    )
    labelled = [r for r in again if r.decision.label is not None]
    right = sum(1 for r in labelled if r.ok)
    say(
        f"read again with the taught faces: {right} of {len(labelled)} labelled blocks "
        "read as labelled"
    )
    for r in labelled:
        if not r.ok:
            say(
                f"  #{r.decision.block.number} labelled {r.decision.label}, "
                f"reads {r.reading.symbol or '?'}"
            )
    for r in again:
        if r.decision.label is None and r.reading.symbol is not None:
            say(f"  #{r.decision.block.number} (skipped) now reads {r.reading.symbol}")

    daemon = symbol_templates_dir(config)
    if daemon is not None and daemon.resolve() == folder.resolve():
        say(f"the daemon reads these faces from {folder} from its next start")
    elif perception.symbol_templates is not None:
        say(
            f"note: the config's perception.symbol_templates ({perception.symbol_templates}) "
            f"wins: the daemon will not use {folder} until it points there"
        )
    else:
        say(
            f"the daemon reads taught faces from {config.calibration.dir / TAUGHT_DIR}: set "
            f'perception.symbol_templates = "{folder}" to use these'
        )
    return right == len(labelled)
