"""The simulator's block print: real fonts, seeded per scenario, forced by the config."""

from __future__ import annotations

import json
import pickle

import numpy as np
import numpy.typing as npt
import pytest

from assistd.config import SimCamera, parse_config
from assistd.errors import ConfigError
from assistd.fonts import Typeface, names, rotation, typeface, typefaces
from assistd.geometry.calibration import Calibration
from assistd.package_data import data_dir
from assistd.sim.render import Renderer
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenarios import get_scenario, suite
from assistd.sim.scene import SimScene
from assistd.sim.typefaces import HEIGHT_RANGE, BlockPrint, choose_print, print_top
from assistd.sim.world import BLOCK_COLOR, SYMBOLS
from assistd.sources.sim import SimSource

SIZE = 64
HANDWRITING = "DkgHandwriting Regular"


def _ink_box(texture: npt.NDArray[np.uint8], symbol: str) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 (exclusive) of the pixels at least half inked, inside the rim."""
    ink = (70, 38, 22) if symbol.isdigit() else (38, 32, 160)
    full = np.abs(np.array(ink, float) - np.array(BLOCK_COLOR, float)).sum()
    covered = np.abs(texture.astype(float) - np.array(BLOCK_COLOR, float)).sum(axis=2) / full
    m = 3  # the rim
    inner = np.zeros_like(covered, dtype=bool)
    inner[m:-m, m:-m] = covered[m:-m, m:-m] >= 0.5
    ys, xs = np.nonzero(inner)
    assert xs.size > 0, f"no ink for {symbol!r}"
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _prints(face: Typeface) -> list[BlockPrint]:
    heights = (*HEIGHT_RANGE, 0.6) if face.rotation else (0.6,)
    return [
        BlockPrint(face.name, h, multiply=mul, divide=div, minus=minus)
        for h in heights
        for mul, div, minus in (("×", "÷", "−"), ("*", "/", "-"))
    ]


def test_faces_json_lists_every_font_file() -> None:
    folder = data_dir("fonts")
    entries = json.loads((folder / "faces.json").read_text(encoding="utf-8"))
    assert [f.path.name for f in typefaces()] == [e["file"] for e in entries]
    assert all(f.path.is_file() for f in typefaces())
    assert len(names()) == len(set(names())) == len(entries)
    assert typeface("Liberation Serif Bold").name == "Liberation Serif Bold"
    assert HANDWRITING in names() and HANDWRITING not in {f.name for f in rotation()}
    assert len({f.family for f in rotation()}) >= 8


@pytest.mark.parametrize("face", typefaces(), ids=lambda f: f.name)
def test_every_face_prints_every_symbol_centred_at_its_height(face: Typeface) -> None:
    for block_print in _prints(face):
        heights = []
        for symbol in SYMBOLS:
            texture = print_top(symbol, BLOCK_COLOR, block_print, SIZE)
            assert texture.shape == (SIZE, SIZE, 3) and texture.dtype == np.uint8
            x0, y0, x1, y1 = _ink_box(texture, symbol)
            where = (block_print, symbol)
            # Centred on its ink (6 and 9 with their underline), inside the rim.
            assert abs((x0 + x1) / 2 - SIZE / 2) <= 1.0, where
            assert abs((y0 + y1) / 2 - SIZE / 2) <= 1.0, where
            assert x0 >= 3 and y0 >= 3 and x1 <= SIZE - 3 and y1 <= SIZE - 3, where
            if symbol.isdigit() and symbol not in "69":
                heights.append(y1 - y0)
        # The digits' height is the print's fraction of the face, within a couple of pixels.
        assert abs(float(np.median(heights)) - block_print.height * SIZE) <= 2.0, block_print
        if face.rotation:  # lining figures: every digit, not only the median
            assert max(abs(h - block_print.height * SIZE) for h in heights) <= 3.5, heights


def test_six_and_nine_are_underlined() -> None:
    for face in typefaces():
        block_print = BlockPrint(face.name, 0.6)
        for symbol in "69":
            texture = print_top(symbol, BLOCK_COLOR, block_print, SIZE)
            _, y0, _, y1 = _ink_box(texture, symbol)
            assert y1 - y0 > 0.6 * SIZE + 2, (face.name, symbol)  # taller than the digit
        six = print_top("6", BLOCK_COLOR, block_print, SIZE).astype(int)
        nine = print_top("9", BLOCK_COLOR, block_print, SIZE).astype(int)
        assert np.abs(np.rot90(six, 2) - nine).mean() > 3, face.name


def test_operator_forms_and_the_ascii_fallback() -> None:
    fancy = BlockPrint("Liberation Sans Regular", 0.6, multiply="×", divide="÷", minus="−")
    plain = BlockPrint("Liberation Sans Regular", 0.6, multiply="*", divide="/", minus="-")
    assert [fancy.printed(s) for s in "*/-+=7"] == ["×", "÷", "−", "+", "=", "7"]
    assert [plain.printed(s) for s in "*/-"] == ["*", "/", "-"]
    for symbol in "*/-":
        a = print_top(symbol, BLOCK_COLOR, fancy, SIZE)
        b = print_top(symbol, BLOCK_COLOR, plain, SIZE)
        assert not np.array_equal(a, b), symbol
    # The handwriting face has no U+2212: its minus falls back to the hyphen-minus.
    assert not typeface(HANDWRITING).has("−")
    hand = BlockPrint(HANDWRITING, 0.6, minus="−")
    assert hand.printed("-") == "-" and hand.printed("*") == "×"
    assert np.array_equal(
        print_top("-", BLOCK_COLOR, hand, SIZE),
        print_top("-", BLOCK_COLOR, BlockPrint(HANDWRITING, 0.6, minus="-"), SIZE),
    )


def test_unknown_names_and_bad_prints_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown typeface 'Comic Sans'") as info:
        typeface("Comic Sans")
    assert all(name in str(info.value) for name in names())
    with pytest.raises(ValueError, match="unknown typeface"):
        BlockPrint("Comic Sans")
    with pytest.raises(ValueError, match="outside"):
        BlockPrint(height=0.95)
    with pytest.raises(ValueError, match="operator form 'x'"):
        BlockPrint(multiply="x")
    with pytest.raises(ValueError, match="no glyph"):
        print_top("a", BLOCK_COLOR)


def test_the_seeded_print_is_deterministic_and_varied() -> None:
    prints = [choose_print(seed) for seed in range(40)]
    assert prints == [choose_print(seed) for seed in range(40)]
    assert all(p.face.rotation for p in prints)
    assert len({p.face.family for p in prints}) >= 6
    assert len({p.typeface for p in prints}) >= 10
    lo, hi = HEIGHT_RANGE
    assert all(lo <= p.height <= hi for p in prints)
    assert max(p.height for p in prints) - min(p.height for p in prints) > 0.1
    assert {p.multiply for p in prints} == {"×", "*"}
    assert {p.divide for p in prints} == {"÷", "/"}
    assert {p.minus for p in prints} == {"−", "-"}
    # A forced face keeps the seed's size and forms.
    forced = choose_print(7, HANDWRITING)
    assert forced.typeface == HANDWRITING
    assert (forced.height, forced.multiply) == (prints[7].height, prints[7].multiply)
    assert pickle.loads(pickle.dumps(prints[3])) == prints[3]


def test_each_scenario_has_one_print_whatever_the_scene_seed(cal: Calibration) -> None:
    scenarios = suite("sim40", cal)
    for sc in scenarios[:5]:
        expected = choose_print(sc.seed)
        assert sc.block_print() == expected
        assert sc.initial_world(0).block_print == expected
        assert sc.initial_world(99).block_print == expected
        assert sc.final_world().block_print == expected
        assert sc.initial_world(typeface=HANDWRITING).block_print.typeface == HANDWRITING
    assert len({sc.block_print().face.family for sc in scenarios}) >= 6


def test_the_config_override_forces_the_face(cal: Calibration) -> None:
    assert SimCamera().block_font is None
    assert SimCamera(block_font=HANDWRITING).block_font == HANDWRITING
    data = {"camera": {"kind": "sim", "block_font": "Comic Sans"}}
    with pytest.raises(ConfigError) as info:
        parse_config(data, "assistd.toml")
    message = str(info.value)
    assert "\n" not in message
    assert "assistd.toml: camera.block_font:" in message and "unknown typeface" in message
    assert HANDWRITING in message and "Liberation Sans Regular" in message
    config = SimCamera(scenario="demo", block_font=HANDWRITING, render_process=False)
    scene = SimSource(config, calibration=cal).ensure_scene()
    assert scene.block_font == HANDWRITING
    assert scene.world.block_print.typeface == HANDWRITING
    # It holds across a scene cut, for the next scenario too.
    scene = SimScene(
        get_scenario("demo", cal),
        calibration=cal,
        scale=0.25,
        then=[get_scenario("demo-wait", cal)],
        block_font=HANDWRITING,
    )
    end = scene._episodes[0].end_frame
    scene.render(end)
    assert scene.scenario.id == "demo-wait"
    assert scene.world.block_print == get_scenario("demo-wait", cal).block_print(HANDWRITING)
    with pytest.raises(ValueError, match="unknown typeface"):
        SimScene(get_scenario("demo", cal), calibration=cal, scale=0.25, block_font="nope")


def test_the_render_process_prints_as_in_process(cal: Calibration) -> None:
    world = get_scenario("demo", cal).final_world(typeface=HANDWRITING)
    other = world.copy()
    other.block_print = BlockPrint("League Spartan Bold", 0.55, multiply="*", minus="-")
    local = Renderer(cal, seed=3)
    remote = RenderProcess(cal, seed=3)
    try:
        for number, w in enumerate((world, other)):
            a = local.render(w, frame_number=number)
            b = remote.render(w, frame_number=number)
            assert np.array_equal(a.color, b.color)
        assert not np.array_equal(
            local.render(world, frame_number=0).color, local.render(other, frame_number=0).color
        )
    finally:
        remote.close()
