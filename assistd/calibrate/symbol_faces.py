"""``assistd calibrate symbols``: teach the symbol reader a user's own blocks in one step.

A frame is surveyed (:mod:`~assistd.calibrate.symbol_survey`) and each block labelled
(:mod:`~assistd.calibrate.symbol_labels`); this keeps one face per label, stores the faces where
the daemon finds them (``symbols/`` in ``calibration.dir``; never the nominal calibration
shipped inside the package) and reads the frame again with them. The steps and what is kept:
``docs/symbols.md`` (*A user's own blocks*).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from assistd.calibrate.symbol_labels import Decision, ask_each, decide_from_labels
from assistd.calibrate.symbol_survey import U8, SeenBlock, capture, marked_image, survey, table
from assistd.config import Config
from assistd.errors import ConfigError, StorageError
from assistd.perception.symbols import FILE_NAMES, TAUGHT_DIR, Reading, SymbolReader
from assistd.storage import replace_atomically

MIN_FILL = 0.75
"""A face covered below this share of its footprint (something hides part of it) is not
taught: the reader does not read such faces either."""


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
