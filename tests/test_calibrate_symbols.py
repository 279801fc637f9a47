"""``assistd calibrate symbols``: teaching the reader a user's own blocks, in the simulator.

The blocks are printed in a handwriting face the default reader was never trained on
(``block_font``); the command takes its frame from the configured (simulated) camera, as on
the robot. Labels come from the simulator's ground truth: the table's blocks are matched by
position to the world's.
"""

from __future__ import annotations

import asyncio
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from assistd.calibrate import symbol_faces as teach
from assistd.calibrate import symbol_labels, symbol_survey
from assistd.cli import app
from assistd.config import Config, load_config
from assistd.geometry.calibration import Calibration, load_calibration, load_from_config
from assistd.package_data import CALIBRATION_DIR
from assistd.perception.parser import Parser
from assistd.perception.symbols import FILE_NAMES
from assistd.sim.render import Renderer
from assistd.sim.scenarios import get_scenario
from assistd.sim.world import World

FONT = "DkgHandwriting Regular"
TAUGHT_ON = "demo"
"""Eight blocks: 2 + 3 = in the row, 5 7 1 8 and two more in the tray."""
SAME_PRINT = "sim40-21-add-unsolvable"
"""Another scenario, in the same face, whose symbols are all among demo's."""
SMALLER_PRINT = "sim40-01-add-solvable"
"""The same face and symbols, printed 17% smaller (each scenario seeds its own height)."""
MATCH_M = 0.012

runner = CliRunner()


def write_config(tmp_path: Path, *, scenario: str = TAUGHT_ON, cal: Path | None = None,
                 extra: str = "") -> Path:  # fmt: skip
    if cal is None:
        cal = tmp_path / "cal"
        if not cal.exists():
            shutil.copytree(CALIBRATION_DIR, cal)
    path = tmp_path / "sim.toml"
    path.write_text(
        f"""
[camera]
kind = "sim"
scenario = "{scenario}"
speed = 1000.0
render_process = false
block_font = "{FONT}"

[calibration]
dir = "{cal}"

[logging]
level = "warning"
{extra}
"""
    )
    return path


def sim_calibration(config: Config) -> Calibration:
    """The calibration the simulated camera renders with (nominal D435i intrinsics)."""
    c = config.calibration
    return load_calibration(c.dir, c.camera_to_base, c.workspace, "intrinsics.json")


def truth_at(world: World, x_m: float, y_m: float) -> str | None:
    near = [b for b in world if math.hypot(b.x - x_m, b.y - y_m) < MATCH_M]
    return near[0].symbol if len(near) == 1 else None


def survey(path: Path) -> tuple[list[symbol_survey.SeenBlock], list[str | None]]:
    """The table the command prints (same camera, same frame) and the true symbol of each
    row, from the simulated world."""
    config = load_config(path)
    calibration = load_from_config(config.calibration)
    parser = Parser.from_config(config, calibration)
    frame = asyncio.run(symbol_survey.capture(config))
    parsed = parser.parse_detailed(frame)
    blocks = symbol_survey.survey(frame, parsed.objects, parsed.readings, calibration)
    camera = config.camera
    assert camera.kind == "sim"
    world = get_scenario(camera.scenario, sim_calibration(config)).initial_world(
        camera.seed, typeface=FONT
    )
    truths = [truth_at(world, x / 1000.0, y / 1000.0) for x, y in (b.position_mm for b in blocks)]
    return blocks, truths


def read_scene(config: Config, scenario: str, seed: int) -> tuple[int, int, int]:
    """(blocks, read right, misread) by the config's reader on another scene, same face."""
    calibration = load_from_config(config.calibration)
    parser = Parser.from_config(config, calibration)
    world = get_scenario(scenario, sim_calibration(config)).final_world(seed, typeface=FONT)
    frame = Renderer(sim_calibration(config), seed=seed).render(world, frame_number=seed)
    parsed = parser.parse_detailed(frame)
    right = misread = 0
    for obj, reading in zip(parsed.objects, parsed.readings, strict=True):
        x, y, _ = calibration.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
        truth = truth_at(world, float(x), float(y))
        assert truth is not None
        right += reading.symbol == truth
        misread += reading.symbol not in (None, truth)
    assert len(parsed.objects) == len(world)
    return len(world), right, misread


def table_rows(output: str) -> dict[int, tuple[float, float, str]]:
    rows = re.findall(r"^\s+(\d+)\s+(-?\d+\.\d)\s+(-?\d+\.\d)\s+(\S+)\s+\d\.\d\d$", output, re.M)
    return {int(n): (float(x), float(y), s) for n, x, y, s in rows}


@pytest.fixture
def demo(tmp_path: Path) -> tuple[Path, list[symbol_survey.SeenBlock], list[str | None]]:
    path = write_config(tmp_path)
    blocks, truths = survey(path)
    assert len(blocks) == 8 and None not in truths
    return path, blocks, truths


# --- teaching, then reading another scene -----------------------------------------------


def test_taught_faces_read_the_handwriting_the_default_reader_does_not(
    demo: tuple[Path, list[symbol_survey.SeenBlock], list[str | None]], tmp_path: Path
) -> None:
    path, blocks, truths = demo
    config = load_config(path)
    # The default reader on this face: 2 of the 8 blocks read (the 5 and the +), the rest
    # abstained on (measured with the shipped weights).
    default_right = sum(b.reading.symbol == t for b, t in zip(blocks, truths, strict=True))
    assert default_right < len(blocks)
    other_before = read_scene(config, SAME_PRINT, seed=1)
    assert other_before[1] < other_before[0]  # 2 of 6 measured

    labels = ",".join(f"{b.number}={t}" for b, t in zip(blocks, truths, strict=True))
    image = tmp_path / "marked.png"
    result = runner.invoke(
        app,
        ["calibrate", "symbols", "--config", str(path), "--labels", labels, "--image", str(image)],
    )
    assert result.exit_code == 0, result.output
    assert image.is_file()
    # The printed table is the one the labels were given for: positions match the world's.
    rows = table_rows(result.output)
    assert sorted(rows) == list(range(1, 9))
    for b in blocks:
        x, y, _ = rows[b.number]
        assert math.hypot(x - b.position_mm[0], y - b.position_mm[1]) < 0.2
    assert "read again with the taught faces: 8 of 8 labelled blocks read as labelled" in (
        result.output
    )
    folder = config.calibration.dir / "symbols"
    assert f"the daemon reads these faces from {folder}" in result.output
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        f"{FILE_NAMES[s]}.png" for s in set(truths) if s is not None
    )

    # The daemon's parser, from the same config, now reads another scene in this face.
    blocks_n, right, misread = read_scene(config, SAME_PRINT, seed=1)
    assert (right, misread) == (blocks_n, 0) == (6, 0)
    # Printed smaller, the same symbols: abstentions (2 of 7 measured), no misread.
    blocks_n, right, misread = read_scene(config, SMALLER_PRINT, seed=1)
    assert misread == 0 and right >= 5


def test_interactive_answers_accept_correct_and_skip(
    demo: tuple[Path, list[symbol_survey.SeenBlock], list[str | None]], tmp_path: Path
) -> None:
    path, blocks, truths = demo
    words = {"=": "equals", "+": "plus", "*": "×", "/": "÷", "-": "−"}
    answers: list[str] = []
    skipped = blocks[-1] if blocks[-1].reading.symbol is None else blocks[0]
    for b, t in zip(blocks, truths, strict=True):
        assert t is not None
        if b is skipped:
            answers.append(".")
        elif b.reading.symbol == t:
            answers.append("")  # Enter: the reading is right
        else:
            answers += ["seven?", words.get(t, t)]  # a bad answer is asked again
    image = tmp_path / "marked.png"
    result = runner.invoke(
        app,
        ["calibrate", "symbols", "--config", str(path), "--image", str(image)],
        input="".join(a + "\n" for a in answers),
    )
    assert result.exit_code == 0, result.output
    assert "'seven?' is not a symbol" in result.output
    assert f"#{skipped.number} skipped" in result.output
    folder = load_config(path).calibration.dir / "symbols"
    taught = {s for b, s in zip(blocks, truths, strict=True) if b is not skipped}
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        f"{FILE_NAMES[s]}.png" for s in taught if s is not None
    )
    n = len(blocks) - 1
    assert f"{n} of {n} labelled blocks read as labelled" in result.output

    # Input that ends before every block is answered: one line, exit 2.
    result = runner.invoke(
        app, ["calibrate", "symbols", "--config", str(path), "--image", str(image)], input="\n"
    )
    assert result.exit_code == 2
    assert "error: input ended before every block had its answer" in result.output


def test_yes_keeps_faces_not_retaught_and_the_clearer_of_two(tmp_path: Path) -> None:
    path = write_config(tmp_path)
    folder = tmp_path / "cal" / "symbols"
    folder.mkdir()
    earlier = np.full((64, 64, 3), 200, np.uint8)  # taught before: symbols demo has not
    for stem in ("9", "minus"):
        teach.write_png_atomic(folder / f"{stem}.png", earlier)
    image = tmp_path / "marked.png"
    result = runner.invoke(
        app, ["calibrate", "symbols", "--config", str(path), "--yes", "--image", str(image)]
    )
    assert result.exit_code == 0, result.output
    # --yes: the two blocks read (5 and +) are taught, the rest skipped; - and 9 stay.
    assert re.search(r"taught 2 faces to .*: \+\(#\d\) 5\(#\d\)", result.output)
    assert "kept the faces taught before of: - 9" in result.output
    assert sorted(p.name for p in folder.iterdir()) == ["5.png", "9.png", "minus.png", "plus.png"]
    assert not [p for p in folder.iterdir() if p.suffix == ".tmp"]


def test_two_blocks_with_one_label_keep_the_face_with_more_contrast() -> None:
    def block(number: int, contrast: float) -> symbol_survey.SeenBlock:
        from types import SimpleNamespace
        from typing import Any, cast

        obj = cast(Any, SimpleNamespace(top_fill=1.0))
        reading = cast(Any, SimpleNamespace(symbol=None))
        face = np.zeros((4, 4, 3), np.uint8)
        return symbol_survey.SeenBlock(number, obj, reading, (0.0, 0.0), face, face, contrast)

    a, b, c = block(1, 80.0), block(2, 95.0), block(3, 95.0)
    chosen = teach.choose_faces([symbol_labels.Decision(x, "3", "labelled") for x in (a, b, c)])
    assert chosen.faces["3"] is b  # more contrast than #1; #3 only ties with it
    assert chosen.notes == [
        "#1 and #2 are both 3: keeping #2's face (more contrast)",
        "#2 and #3 are both 3: keeping #2's face",
    ]


# --- refusals and bad input ---------------------------------------------------------------


def test_the_shipped_calibration_is_refused_unless_out_is_given(tmp_path: Path) -> None:
    path = write_config(tmp_path, cal=CALIBRATION_DIR)
    image = tmp_path / "marked.png"
    args = ["calibrate", "symbols", "--config", str(path), "--yes", "--image", str(image)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert result.output.count("\n") == 1
    assert "nominal calibration shipped inside assistd" in result.output
    assert "set calibration.dir to the robot's own folder" in result.output
    assert not (CALIBRATION_DIR / "symbols").exists() and not image.exists()

    out = tmp_path / "faces"
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["5.png", "plus.png"]
    assert 'set perception.symbol_templates = "' in result.output
    assert not (CALIBRATION_DIR / "symbols").exists()


@pytest.mark.parametrize(
    ("labels", "message"),
    [
        ("1=q", "--labels '1=q': 'q' is not a symbol"),
        ("1:5", "--labels '1:5': expected BLOCK=SYMBOL"),
        ("2=", "--labels '2=': no symbol for block 2"),
        ("1=5,1=6", "--labels: block 1 is labelled twice"),
        ("3=5,99=+", "--labels: no block #99 in the table (it has #1-#8)"),
    ],
)
def test_bad_labels_are_one_line(tmp_path: Path, labels: str, message: str) -> None:
    path = write_config(tmp_path)
    image = tmp_path / "marked.png"
    result = runner.invoke(
        app,
        ["calibrate", "symbols", "--config", str(path), "--labels", labels, "--image", str(image)],
    )
    assert result.exit_code == 2
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(f"error: {message}")
    assert "Traceback" not in result.output
    assert not (tmp_path / "cal" / "symbols").exists()


def test_names_and_signs_are_symbols() -> None:
    assert symbol_labels.parse_labels("1=×, 2=÷,3=−,#4=times,5=Equals,6==,7=.,8=0") == {
        1: "*", 2: "/", 3: "-", 4: "*", 5: "=", 6: "=", 7: None, 8: "0"
    }  # fmt: skip


def test_no_blocks_in_view_and_a_camera_that_does_not_open(tmp_path: Path) -> None:
    # Nothing as tall as a block counts as an object: the frame holds no blocks.
    path = write_config(tmp_path, extra="[perception]\nmax_object_height_mm = 5.0\n")
    image = tmp_path / "marked.png"
    args = ["calibrate", "symbols", "--config", str(path), "--yes", "--image", str(image)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert result.output.startswith("error: no blocks found in the frame (see ")
    assert result.output.count("\n") == 1
    assert image.is_file()  # what the camera saw, to look at

    path.write_text(
        f'[camera]\nkind = "recording"\npath = "{tmp_path / "gone.db3"}"\n'
        f'[calibration]\ndir = "{tmp_path / "cal"}"\n'
    )
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and result.output.startswith("error: ")
    assert "gone.db3" in result.output or "pyrealsense2" in result.output


def test_calibrate_lists_both_and_without_a_subcommand_is_hand_eye(tmp_path: Path) -> None:
    result = runner.invoke(app, ["calibrate", "--help"])
    assert result.exit_code == 0
    assert re.search(r"^\s+handeye\s", result.output, re.M)
    assert re.search(r"^\s+symbols\s", result.output, re.M)
    config = tmp_path / "none.toml"
    config.write_text(f"[arm]\nkind = 'none'\n[calibration]\ndir = '{CALIBRATION_DIR}'\n")
    for args in (
        ["calibrate", "--config", str(config)],
        ["calibrate", "handeye", "-c", str(config)],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2
        assert "needs an arm that moves" in result.output
    result = runner.invoke(
        app, ["calibrate", "--config", str(config), "symbols", "-c", str(config)]
    )
    assert result.exit_code == 2
    assert "options go after the subcommand" in result.output
