"""``assistd bench segment`` runs and reports; the parser entry point as the pipeline uses it."""

from __future__ import annotations

import asyncio
import json

from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config
from assistd.geometry.calibration import load_default
from assistd.perception.depth_segment import DepthSegmenter
from assistd.perception.parser import Parser
from assistd.sim.render import Renderer
from assistd.sim.scenarios import get_scenario

runner = CliRunner()


def test_bench_segment_reports_speed_and_accuracy() -> None:
    result = runner.invoke(app, ["bench", "segment", "--json", "--frames", "3"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output.strip().splitlines()[-1])
    assert figures["backend"] == "depth" and figures["frames"] == 3
    assert figures["resolution"] == "640x480"
    assert 0 < figures["segment_ms_mean"] <= figures["segment_ms_max"]
    assert figures["recall"] >= 0.95 and figures["precision"] >= 0.95
    assert figures["grasp_error_mm_max"] < 3.0


def test_bench_segment_text_and_a_missing_fastsam_weights_file() -> None:
    text = runner.invoke(app, ["bench", "segment", "--frames", "1"])
    assert text.exit_code == 0, text.output
    assert "ms/frame" in text.output and "recall" in text.output
    missing = runner.invoke(
        app, ["bench", "segment", "--backend", "fastsam", "--weights", "/nonexistent/w.pt"]
    )
    assert missing.exit_code == 2
    assert "does not exist" in missing.output


async def test_the_parser_runs_in_a_worker_thread() -> None:
    """The pipeline calls ``parse`` through asyncio.to_thread, the previous map alongside."""
    calibration = load_default()
    parser = Parser.from_config(Config(), calibration)
    assert isinstance(parser.segmenter, DepthSegmenter)
    frame = Renderer(calibration, seed=1).render(get_scenario("demo", calibration).final_world())
    first = await asyncio.to_thread(parser.parse, frame)
    second = await asyncio.to_thread(parser.parse, frame, first)
    assert len(first) == len(get_scenario("demo", calibration).final_world()) == 8
    assert second.ids() == first.ids()
    assert [second[i].symbol for i in second.ids()] == [first[i].symbol for i in first.ids()]
    # The demo's expression reads "2+3=" along its row.
    row = sorted(
        (first[i] for i in first.ids() if first[i].symbol in {"2", "+", "3", "="}),
        key=lambda o: o.anchor[0],
    )
    assert "".join(o.symbol or "?" for o in row).startswith("2+3=")
