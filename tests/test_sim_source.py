"""The simulated camera as a FrameSource (clock, pacing, a person who goes on), the camera's
disturbances, and exported footage played back through the real RealSense pipeline."""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from assistd.config import RecordingCamera, SimCamera
from assistd.errors import ConfigError, EndOfStream, RecordingError, SourceError
from assistd.geometry.calibration import Calibration
from assistd.sim.export import export_scenario, load_truth, truth_path
from assistd.sim.render import DEPTH_SCALE
from assistd.sim.scenario import Scenario
from assistd.sim.scenarios import get_scenario, scenario_stream, suite
from assistd.sim.scene import SimScene
from assistd.sim.scene_events import Dropout, ExposureStep, Flicker, SceneEvent
from assistd.sim.scene_truth import SceneTruth
from assistd.sim.world import World
from assistd.sources.base import FrameSource
from assistd.sources.realsense import RealSenseSource
from assistd.sources.sim import SimSource
from assistd.types import Frame
from tests.rs_helpers import read_all

FAST = 1e9  # simulated seconds per wall second: as fast as rendering goes


@pytest.fixture(scope="module")
def demo() -> Scenario:
    return get_scenario("demo")


async def _read(source: SimSource, n: int) -> list[Frame]:
    return [await source.read() for _ in range(n)]


# --- the source -------------------------------------------------------------------------------


async def test_frames_carry_the_sim_tick_and_the_simulated_clock(cal: Calibration) -> None:
    source = SimSource(SimCamera(scenario="demo", seed=3, fps=30, speed=FAST))
    assert isinstance(source, FrameSource)
    assert str(source) == "Sim(demo)"
    with pytest.raises(SourceError, match="before start"):
        await source.read()
    await source.start()
    try:
        frames = await _read(source, 4)
        await source.stop()
        await source.start()  # a restarted capture stage: the clock goes on, never back
        frames += await _read(source, 2)
    finally:
        await source.stop()
    assert [f.frame_number for f in frames] == list(range(6))
    assert [f.timestamp for f in frames] == [k / 30 for k in range(6)]
    assert [f.device_time_ms for f in frames] == pytest.approx([k * 1000 / 30 for k in range(6)])
    for f in frames:
        assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
        assert f.depth.shape == (480, 640) and f.depth.dtype == np.uint16
        assert f.depth_scale == DEPTH_SCALE and f.intrinsics == cal.resolve_intrinsics()
    # The footage is the scene's, deterministic: the same frame rendered directly is equal.
    again = SimSource(SimCamera(scenario="demo", seed=3, fps=30, speed=FAST))
    await again.start()
    try:
        first = await again.read()
    finally:
        await again.stop()
    assert np.array_equal(first.color, frames[0].color)
    assert np.array_equal(first.depth, frames[0].depth)


@pytest.mark.parametrize("speed", [1.0, 2.0])
async def test_pacing_follows_the_simulated_clock(speed: float) -> None:
    # Small frames, so rendering never holds the clock back even on a busy machine: what is
    # tested is the pacing, not the renderer's speed (that is `assistd bench sim`).
    scene = SimScene(get_scenario("demo"), fps=30, scale=0.25)
    source = SimSource(SimCamera(scenario="demo", fps=30, speed=speed), scene=scene)
    await source.start()
    try:
        # The schedule is anchored as the first frame is asked for: the clock starts before it
        # (after it, the first frame's render time would count as running ahead).
        t0 = time.monotonic()
        first = await source.read()
        frames = await _read(source, 15)
        wall = time.monotonic() - t0
    finally:
        await source.stop()
    simulated = frames[-1].timestamp - first.timestamp
    assert simulated == pytest.approx(0.5)
    # Never ahead of the simulated clock; behind it only by scheduling delays.
    assert wall >= simulated / speed, f"{wall:.3f} s at speed {speed}: ran ahead"
    assert wall < simulated / speed + 0.25, f"{wall:.3f} s at speed {speed}: not paced"


async def test_the_person_goes_on_with_new_scenarios(cal: Calibration) -> None:
    stream = scenario_stream("demo-wait", seed=1, calibration=cal)
    scene = SimScene(next(stream), fps=5, seed=1, scale=0.25, calibration=cal, then=stream)
    source = SimSource(SimCamera(scenario="demo-wait", fps=5, seed=1, speed=FAST), scene=scene)
    assert scene.n_frames is None
    worlds: list[World] = []
    scene.add_on_new_world(worlds.append)
    await source.start()
    finished_demo = False
    try:
        frames: list[Frame] = []
        truths = []
        while len(frames) < 400:
            frames.append(await source.read())
            truths.append(scene.truth(frames[-1].frame_number))
            if truths[-1].episode == 2:
                break
            if truths[-1].episode == 1 and scene.truth(frames[-1].frame_number + 1).episode == 2:
                assert scene.world.read() == "2+3="  # the second scenario, done by the hand
                finished_demo = True
    finally:
        await source.stop()
    assert finished_demo
    assert [f.frame_number for f in frames] == list(range(len(frames)))
    assert [t.scenario_id for t in truths if t.scene_cut] == ["demo", "demo-wait"]
    # A fresh table at each cut: the next scenario's initial world, no hand involved.
    assert scene.world.read() == get_scenario("demo-wait").initial_world().read()
    assert len(worlds) == 2 and worlds[-1] is scene.world
    for episode in (0, 1):
        shown = [t for t in truths if t.episode == episode and t.hand_visible]
        assert shown, f"no hand in episode {episode}"
    assert truths[-1].changes_done == 3  # 1 move in demo-wait, then 2 in demo
    moves = [a for a in scene.actions() if a.world_changed]
    assert [a.scenario_id for a in moves][:3] == ["demo-wait", "demo", "demo"]
    assert [a.index for a in scene.actions()] == list(range(len(scene.actions())))


async def test_the_daemons_source_plans_scenario_after_scenario() -> None:
    source = SimSource(SimCamera(scenario="smoke", seed=7, fps=30, speed=FAST))
    await source.start()
    try:
        scene = source.scene
        assert scene.n_frames is None
        late = scene.truth(90 * 30)  # no frame rendered: the truth plans ahead
        assert late.episode >= 3
        ids = {a.scenario_id for a in scene.actions()}
        assert len(ids) >= 3 and all(i.startswith("smoke-") for i in ids)
        assert late.changes_done >= 4
    finally:
        await source.stop()


async def test_a_single_scenario_ends_the_stream(demo: Scenario) -> None:
    scene = SimScene(get_scenario("demo-wait"), fps=5, scale=0.25)
    source = SimSource(SimCamera(scenario="demo-wait", fps=5, speed=FAST), scene=scene)
    n = scene.n_frames
    assert n is not None
    await source.start()
    try:
        frames = await _read(source, n)
        with pytest.raises(EndOfStream):
            await source.read()
    finally:
        await source.stop()
    assert frames[-1].frame_number == n - 1
    assert not scene.truth(n - 1).hand_visible


async def test_an_unknown_scenario_is_a_config_error() -> None:
    source = SimSource(SimCamera(scenario="sim40-99-nope"))
    with pytest.raises(ConfigError, match=r"camera\.scenario = 'sim40-99-nope'"):
        await source.start()
    with pytest.raises(SourceError, match="before start"):
        await source.read()


def test_suite_names_pick_a_seeded_first_scenario(cal: Calibration) -> None:
    def first(name: str, seed: int, count: int = 1) -> list[str]:
        stream = scenario_stream(name, seed, cal)
        return [next(stream).id for _ in range(count)]

    assert first("demo", 0) == first("demo", 9) == ["demo"]  # an id: that scenario first
    assert first("sim40", 0) == first("sim40", 0)
    assert first("sim40", 0, 3) != first("sim40", 1, 3)
    run = first("demo", 3, 12)
    assert all(a != b for a, b in itertools.pairwise(run)), run
    assert set(first("sim40-07-sub-solvable", 0, 50)[1:]) <= {sc.id for sc in suite("sim40", cal)}


# --- the camera's own disturbances -------------------------------------------------------------


def test_exposure_step_flicker_and_dropout(demo: Scenario) -> None:
    events: list[SceneEvent] = [
        Flicker(at_s=0.2, frames=2, gain=1.6),
        Dropout(at_s=0.3, frames=1, fraction=0.5),
        ExposureStep(at_s=0.5, gain=1.2),
    ]
    scene = SimScene(demo, fps=10, scale=0.25, events=events)
    frames = [scene.render(k) for k in range(9)]  # the lead-in: nobody at the table
    truth = [scene.truth(k) for k in range(9)]
    brightness = np.array([f.color.astype(float).mean() for f in frames])
    ratio = brightness / brightness[0]
    assert [t.flicker for t in truth] == [k in (2, 3) for k in range(9)]
    assert [t.dropout for t in truth] == [k == 3 for k in range(9)]
    assert [t.gain for t in truth] == pytest.approx([1, 1, 1.6, 1.6, 1, 1.2, 1.2, 1.2, 1.2])
    assert ratio[1] == pytest.approx(1.0, abs=0.01) and ratio[4] == pytest.approx(1.0, abs=0.01)
    assert 1.4 < ratio[2] < 1.61 and 1.4 < ratio[3] < 1.61  # a few pixels clip at 255
    assert np.all((ratio[5:] > 1.15) & (ratio[5:] < 1.21))
    holes = np.array([(f.depth == 0).mean() for f in frames])
    assert 0.45 < holes[3] < 0.6
    assert np.all(np.delete(holes, 3) < 0.05)
    assert not any(t.hand_visible or t.world_changed for t in truth)


# --- export -------------------------------------------------------------------------------------


async def test_export_plays_back_through_the_realsense_source(tmp_path: Path) -> None:
    """The whole demo scenario at 160×120 and 10 FPS: every frame and its truth."""
    out = tmp_path / "demo.db3"
    events: list[SceneEvent] = [Flicker(at_s=0.5, frames=2), Dropout(at_s=0.8)]
    truth = export_scenario("demo", out, fps=10, seed=2, scale=0.25, events=events)
    got = await read_all(RealSenseSource(RecordingCamera(path=out, real_time=False)))
    expected = SimScene(get_scenario("demo"), fps=10, seed=2, scale=0.25, events=events)
    assert expected.n_frames is not None
    assert len(got) == len(truth.frames) == expected.n_frames
    for f in got:
        e = expected.render(f.frame_number)
        assert np.array_equal(f.color, e.color) and np.array_equal(f.depth, e.depth)
        assert f.intrinsics == e.intrinsics and f.depth_scale == e.depth_scale
        assert f.device_time_ms == pytest.approx(e.device_time_ms, abs=1e-3)
    assert [f.frame_number for f in got] == [t.frame for t in truth.frames]
    assert truth.frames == [expected.truth(k) for k in range(expected.n_frames)]
    # The truth file beside the recording says the same, and reads back to equal objects.
    path = truth_path(out)
    assert path == tmp_path / "demo.truth.json"
    assert json.loads(path.read_text()) == truth.to_json()
    assert load_truth(out) == truth == SceneTruth.from_json(truth.to_json())
    moves = [a for a in truth.actions if a.kind == "move"]
    assert len(moves) == 2 and all(a.first_visible_frame is not None for a in moves)
    assert (truth.width, truth.height, truth.fps) == (160, 120, 10)
    assert [e["kind"] for e in truth.events] == ["Flicker", "Dropout"]


async def test_a_short_full_size_clip(tmp_path: Path) -> None:
    out = tmp_path / "short.db3"
    truth = export_scenario("demo-wait", out, fps=30, seconds=0.5)
    assert len(truth.frames) == 15
    got = await read_all(RealSenseSource(RecordingCamera(path=out, real_time=False)))
    assert len(got) == 15 and got[0].color.shape == (480, 640, 3)
    per_frame_mb = out.stat().st_size / 15 / 1e6
    assert 0.3 < per_frame_mb < 1.0  # noisy RGB-D frames hardly compress: keep clips short


def test_export_refuses_a_bad_path(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"\.db3"):
        export_scenario("demo", tmp_path / "x.bag", seconds=0.1)
    with pytest.raises(RecordingError, match="does not exist"):
        export_scenario("demo", tmp_path / "missing" / "x.db3", seconds=0.1)
    assert not list(tmp_path.iterdir())


def test_scale_renders_the_same_geometry_smaller(demo: Scenario, cal: Calibration) -> None:
    big = SimScene(demo, scale=1.0)
    small = SimScene(demo, scale=0.25)
    assert (small.intrinsics.width, small.intrinsics.height) == (160, 120)
    block = next(iter(demo.initial_world()))
    (u1, v1), _ = cal.base_to_pixel(block.top_centre(), big.intrinsics)
    (u4, v4), _ = cal.base_to_pixel(block.top_centre(), small.intrinsics)
    assert (u4 + 0.5) * 4 == pytest.approx(u1 + 0.5) and (v4 + 0.5) * 4 == pytest.approx(v1 + 0.5)
    assert math.isclose(big.actions()[0].start_t, small.actions()[0].start_t)
