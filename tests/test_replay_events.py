"""Events from recorded and live simulated footage, through the real pipeline and CLI:
an exported .db3 replayed through pyrealsense2, and the simulated camera run live."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config, SimCamera
from assistd.loop.pipeline import build_pipeline
from assistd.sim.export import export_scenario, truth_path
from assistd.sim.scene_truth import SceneTruth

runner = CliRunner()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SceneTruth]:
    """The demo scenario (two moves) at 160×120, about 25 MB of .db3."""
    out = tmp_path_factory.mktemp("export") / "demo.db3"
    truth = export_scenario("demo", out, fps=30, scale=0.25, seed=2)
    return out, truth


def check(records: list[dict[str, int]], truth: SceneTruth) -> None:
    moves = [a for a in truth.actions if a.world_changed]
    assert len(records) == len(moves)
    for record, action in zip(records, moves, strict=True):
        assert action.first_visible_frame is not None and action.last_visible_frame is not None
        assert record["pre_frame"] < action.first_visible_frame
        assert record["post_frame"] > action.last_visible_frame
        assert action.first_visible_frame <= record["onset_frame"] <= action.last_visible_frame


def test_replay_writes_events_jsonl_and_plot(
    exported: tuple[Path, SceneTruth], tmp_path: Path
) -> None:
    recording, truth = exported
    assert truth_path(recording).is_file()
    events, plot = tmp_path / "events.jsonl", tmp_path / "rho.png"
    result = runner.invoke(
        app,
        [
            "replay",
            str(recording),
            "--speed",
            "max",
            "--events-jsonl",
            str(events),
            "--plot",
            str(plot),
        ],
    )
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in events.read_text().splitlines()]
    assert set(records[0]) == {
        "event_id",
        "trigger",
        "onset_frame",
        "offset_frame",
        "pre_frame",
        "post_frame",
        "onset_t",
        "offset_t",
    }
    check(records, truth)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 10_000
    assert f"{len(records)} events" in result.stdout


def test_paced_and_unpaced_replays_find_the_same_events(
    exported: tuple[Path, SceneTruth], tmp_path: Path
) -> None:
    recording, _ = exported
    runs = []
    for speed in ("max", "1"):
        out = tmp_path / f"events-{speed}.jsonl"
        result = runner.invoke(
            app, ["replay", str(recording), "--speed", speed, "--events-jsonl", str(out)]
        )
        assert result.exit_code == 0, result.output
        runs.append([json.loads(line) for line in out.read_text().splitlines()])
    # Recorded timestamps drive the monitor, so pacing changes nothing.
    assert runs[0] == runs[1]


async def test_live_sim_source_through_the_pipeline(tmp_path: Path) -> None:
    config = Config(camera=SimCamera(scenario="demo", speed=1000.0, seed=4))
    records: list[dict[str, object]] = []

    # The continuing person goes on to new expressions: stop after the first scenario.
    def stop_after_first_scenario(record: dict[str, object]) -> None:
        records.append(record)
        if len(records) == 2:
            pipeline.supervisor.request_stop("two events seen")

    pipeline = build_pipeline(config, None, duration_s=None, on_event=stop_after_first_scenario)
    source = pipeline.source
    code = await asyncio.wait_for(pipeline.run(), 120)
    assert code == 0
    scene = source.scene  # type: ignore[attr-defined]
    moves = [a for a in scene.actions() if a.world_changed][:2]
    check(pipeline.event_records[:2], SceneTruth(30, 4, 640, 480, [], [], moves, []))


def test_replay_re_plans_the_recorded_events_with_the_rules_planner(tmp_path: Path) -> None:
    # Full resolution (the symbol reader needs it) at 10 FPS keeps the file near 40 MB.
    recording = tmp_path / "wait.db3"
    export_scenario("demo-wait", recording, fps=10, seed=1)
    session = tmp_path / "session"
    config = Path(__file__).resolve().parents[1] / "configs" / "sim.toml"
    argv = ["--planner", "rules", "--config", str(config), "--session-dir", str(session)]
    result = runner.invoke(app, ["replay", str(recording), *argv])
    assert result.exit_code == 0, result.output
    assert "decision ev0001 [proposed/rules]: WAITED" in result.output, result.output
    assert "no valid completion" in result.output


async def test_with_arm_none_a_plan_is_grounded_and_logged_but_nothing_moves() -> None:
    from assistd.config import ArmConfig, PlannerConfig
    from assistd.types import DecisionStatus

    config = Config(
        camera=SimCamera(scenario="demo", speed=4.0, seed=0, person_wait_s=30.0),
        planner=PlannerConfig(kind="rules"),
        arm=ArmConfig(kind="none"),
    )
    pipeline = build_pipeline(config, None, max_events=2)
    assert await pipeline.run() == 0
    first, second = pipeline.decisions
    assert first.status is DecisionStatus.WAITED
    assert second.status is DecisionStatus.DRY_RUN
    assert [a.type for a in second.actions] == ["pick", "place"]
    assert second.verification is not None and "dry run: pick" in second.verification.detail
