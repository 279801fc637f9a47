"""The symbol reader on faces printed in fonts it was not trained on, and when it abstains.

The faces are drawn here with Pillow from the font files the simulator ships
(``assistd/data/fonts``: families held out of the reader's training), not by the simulator's
printing code, and not by anything the reader was built from.
"""

from __future__ import annotations

import json
import shutil
import zlib
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from PIL import Image, ImageDraw, ImageFont

from assistd.errors import ConfigError
from assistd.package_data import data_dir
from assistd.perception.glyph_features import CROP_PX, glyph_image
from assistd.perception.symbols import FILE_NAMES, SYMBOLS, SymbolModel, SymbolReader

U8 = npt.NDArray[np.uint8]
FONTS = data_dir("fonts")
FACES = {f["file"]: f for f in json.loads((FONTS / "faces.json").read_text())}
PRINTED = {"*": "\u00d7", "/": "\u00f7", "-": "\u2212"}
BIG = 4 * CROP_PX


def face(text: str, font_file: str, *, underline: bool = False, height: float = 0.6) -> U8:
    """A rectified block top: ``text`` dark on a light face, as a 30 mm block at 0.6 m comes
    out of the camera (about 30 px), blurred and noisy; drawn with Pillow."""
    path = FONTS / font_file
    probe = ImageFont.truetype(str(path), 100)
    box = probe.getbbox("0")
    font = ImageFont.truetype(str(path), round(100 * height * BIG / (box[3] - box[1])))
    canvas = Image.new("L", (BIG, BIG), 0)
    draw = ImageDraw.Draw(canvas)
    draw.text((BIG / 2, BIG / 2), text, font=font, fill=255, anchor="mm")
    ink = np.asarray(canvas, np.float32) / 255.0
    if underline:
        ys, xs = np.nonzero(ink > 0.5)
        height = ys.max() - ys.min()
        y = int(ys.max() + 0.12 * height)
        ink[y : y + int(0.08 * height), int(xs.min()) : int(xs.max())] = 1.0
        ys, _ = np.nonzero(ink > 0.5)  # the glyph and its underline centred as one
        ink = np.roll(ink, BIG // 2 - (int(ys.min()) + int(ys.max())) // 2, axis=0)
    img = 215.0 - 170.0 * ink
    img = cv2.resize(img, (30, 30), interpolation=cv2.INTER_AREA)
    img = cv2.resize(img, (CROP_PX, CROP_PX), interpolation=cv2.INTER_LINEAR)
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    noise = np.random.default_rng(zlib.crc32(f"{text}{font_file}".encode())).normal(
        0, 2.5, img.shape
    )
    return np.clip(img + noise, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def reader() -> SymbolReader:
    return SymbolReader(prefer_upright=False)


@pytest.mark.parametrize(
    "font_file", ["LiberationSans-Regular.ttf", "LiberationSerif-Bold.ttf", "Roboto-Regular.ttf"]
)
def test_held_out_fonts_are_read_at_every_quarter_turn(
    reader: SymbolReader, font_file: str
) -> None:
    read = abstained = 0
    for symbol in SYMBOLS:
        text = PRINTED.get(symbol, symbol)
        crop = face(text, font_file, underline=symbol in "69")
        for turns in range(4):
            reading = reader.read(np.ascontiguousarray(np.rot90(crop, -turns)))  # clockwise
            assert reading.symbol in (symbol, None), (symbol, turns, reading)
            if reading.symbol is None:
                abstained += 1
                continue
            read += 1
            if symbol in "1234579":  # no symmetry: the turn is known
                assert reading.quarter_turns == turns, (symbol, reading)
    assert read >= 0.9 * 4 * len(SYMBOLS), (read, abstained)


def test_ascii_forms_of_the_operators_are_read(reader: SymbolReader) -> None:
    for symbol, text in (("*", "*"), ("/", "/"), ("-", "-")):
        crop = face(text, "LiberationSans-Bold.ttf", height=0.6 if text != "*" else 1.0)
        assert reader.read(crop).symbol in (symbol, None)
    assert reader.read(face("/", "LiberationSans-Bold.ttf")).symbol == "/"


def test_a_blank_face_is_not_read(reader: SymbolReader) -> None:
    blank = np.full((CROP_PX, CROP_PX, 3), 190, np.uint8)
    reading = reader.read(blank)
    assert reading.symbol is None and reading.best == ""
    assert glyph_image(blank) is None


def test_letters_are_not_read_as_symbols(reader: SymbolReader) -> None:
    read_as_symbol = [
        (c, r.symbol)
        for c in "AKMRW?&#"
        if (r := reader.read(face(c, "LiberationSans-Regular.ttf"))).symbol is not None
    ]
    assert len(read_as_symbol) <= 1, read_as_symbol


def test_a_half_hidden_face_is_not_read(reader: SymbolReader) -> None:
    crop = face("7", "Carlito-Regular.ttf")
    assert reader.read(crop).symbol == "7"
    assert reader.read(crop, visible=0.6).symbol is None


def test_a_plain_six_upside_down_is_ambiguous_unless_upright_is_the_rule() -> None:
    crop = np.ascontiguousarray(np.rot90(face("6", "LiberationSans-Regular.ttf"), 2))
    assert SymbolReader(prefer_upright=False).read(crop).symbol is None
    assert SymbolReader(prefer_upright=True).read(crop).symbol == "9"  # as it lies
    underlined = np.ascontiguousarray(
        np.rot90(face("6", "LiberationSans-Regular.ttf", underline=True), 2)
    )
    assert SymbolReader(prefer_upright=True).read(underlined).symbol == "6"


def test_taught_faces_are_matched_first(tmp_path: Path) -> None:
    """A handwriting face the default reader was not built for: taught, it is read."""
    taught = {s: face(PRINTED.get(s, s), "dkg.ttf", underline=s in "69") for s in "3478+"}
    for symbol, image in taught.items():
        cv2.imwrite(str(tmp_path / f"{FILE_NAMES[symbol]}.png"), image)
    reader = SymbolReader.from_folder(tmp_path)
    for symbol, image in taught.items():
        reading = reader.read(image)
        assert (reading.symbol, reading.source) == (symbol, "taught"), reading
    # A symbol not taught still goes to the default reader.
    assert reader.read(face("2", "LiberationSans-Regular.ttf")).symbol == "2"


def test_taught_folder_errors_name_the_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is not a folder"):
        SymbolReader.from_folder(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="holds none of the glyph images"):
        SymbolReader.from_folder(tmp_path)
    (tmp_path / "plus.png").write_bytes(b"not an image")
    with pytest.raises(ConfigError, match="cannot read"):
        SymbolReader.from_folder(tmp_path)


def test_weights_of_another_feature_version_are_refused(tmp_path: Path) -> None:
    source = data_dir("symbols") / "reader.npz"
    with np.load(source) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["feature_version"] = np.array(int(arrays["feature_version"]) + 1)
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(ConfigError, match="retrain"):
        SymbolModel(tmp_path / "old.npz")
    shutil.copyfile(source, tmp_path / "broken.npz")
    (tmp_path / "broken.npz").write_bytes(b"\x00" * 10)
    with pytest.raises(ConfigError, match="cannot load"):
        SymbolModel(tmp_path / "broken.npz")


def test_turn_features_equal_each_turn_computed_on_its_own() -> None:
    """The turns are derived from one set of gradients: a quarter turn of the cells and a
    shift of the bins must equal the features of the turned image itself."""
    from assistd.perception.glyph_features import _blocks, _cell_histograms, turn_features

    glyph = glyph_image(face("7", "LiberationSans-Regular.ttf"))
    assert glyph is not None
    rows = turn_features(glyph)
    for turn in range(4):
        image = np.ascontiguousarray(np.rot90(glyph.image, turn))
        coarse = cv2.resize(image, (12, 12), interpolation=cv2.INTER_AREA).ravel()
        direct = np.concatenate([_blocks(_cell_histograms(image)), coarse])
        np.testing.assert_allclose(rows[turn][: direct.size], direct, atol=1e-5)


def test_an_untaught_symbol_is_not_read_as_a_taught_one(tmp_path: Path) -> None:
    """With only the handwriting '+' taught, a printed minus is the network's to read: it
    must not become the only face the matcher knows."""
    cv2.imwrite(str(tmp_path / "plus.png"), face("+", "dkg.ttf"))
    reader = SymbolReader.from_folder(tmp_path)
    for font_file in ("LiberationSans-Regular.ttf", "Roboto-Bold.ttf", "dkg.ttf"):
        reading = reader.read(face("\u2212" if font_file != "dkg.ttf" else "-", font_file))
        assert reading.symbol in ("-", None), (font_file, reading)
    assert reader.read(face("+", "dkg.ttf")).symbol == "+"


@pytest.mark.parametrize("font_file", ["LiberationSerif-Bold.ttf", "Roboto-Regular.ttf"])
def test_an_abstention_still_says_what_the_face_may_be(
    reader: SymbolReader, font_file: str
) -> None:
    """Read from a face a third hidden, every symbol in held-out faces is abstained on; what
    the network does not rule out keeps the true symbol and drops most of the others (the
    rules planner uses it to rule a missing symbol out)."""
    sizes = []
    for symbol in SYMBOLS:
        crop = face(PRINTED.get(symbol, symbol), font_file, underline=symbol in "69")
        reading = reader.read(crop, visible=0.6)
        assert reading.symbol is None and reading.could_be is not None
        assert symbol in reading.could_be, (symbol, reading)
        sizes.append(len(reading.could_be))
    assert float(np.mean(sizes)) <= 2.0, sizes
    assert reader.read(np.full((CROP_PX, CROP_PX, 3), 190, np.uint8)).could_be is None
