"""The simulator's renderer in a child process gives the very frames of a local one."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from assistd.config import SimCamera
from assistd.errors import SourceError
from assistd.geometry.calibration import load_default
from assistd.sim.primitives import Cylinder
from assistd.sim.render import Renderer
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenarios import get_scenario
from assistd.sim.world import World
from assistd.sources.sim import SimSource

ARM = [Cylinder((0.0, 0.0, 0.1), (0.2, 0.0, 0.15), 0.03, (60, 60, 60))]


@pytest.fixture
def renderers() -> Iterator[tuple[World, Renderer, RenderProcess]]:
    """The demo's world, a local renderer and a render process with the same settings."""
    calibration = load_default()
    remote = RenderProcess(calibration, seed=4)
    try:
        yield get_scenario("demo").initial_world(0), Renderer(calibration, seed=4), remote
    finally:
        remote.close()


def test_frames_match_a_local_renderer_bit_for_bit(
    renderers: tuple[World, Renderer, RenderProcess],
) -> None:
    world, local, remote = renderers
    for number, prims in ((0, []), (7, ARM)):
        a = local.render(world, prims, frame_number=number, timestamp=number / 30)
        b = remote.render(world, prims, frame_number=number, timestamp=number / 30)
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
        assert (b.frame_number, b.timestamp, b.intrinsics) == (number, number / 30, a.intrinsics)
    assert remote.intrinsics == local.intrinsics and remote.noise == local.noise
    remote.close()
    remote.close()  # idempotent
    with pytest.raises(SourceError, match="closed"):
        remote.render(world)


def test_frames_come_from_a_pool_and_a_held_frame_is_never_drawn_over(
    renderers: tuple[World, Renderer, RenderProcess],
) -> None:
    world, local, remote = renderers
    held = remote.render(world, frame_number=0)
    for number in range(1, 6):  # each dropped at once: its buffers come back
        remote.render(world, ARM, frame_number=number)
    expected = local.render(world, frame_number=0)
    assert np.array_equal(held.color, expected.color)
    assert np.array_equal(held.depth, expected.depth)
    stats = remote.frame_pool.stats()
    assert [s.allocated for s in stats.values()] == [2, 2]  # the held one and one more
    assert [s.taken for s in stats.values()] == [6, 6]


def test_a_dead_render_process_is_a_source_error() -> None:
    remote = RenderProcess(load_default())
    world = get_scenario("demo").initial_world(0)
    remote.render(world)
    remote._process.kill()
    remote._process.join(5)
    with pytest.raises(SourceError, match="render process died"):
        remote.render(world)
    remote.close()


async def test_the_sim_source_renders_in_a_child_and_closes_it() -> None:
    source = SimSource(SimCamera(scenario="demo", speed=1000.0))
    await source.start()
    frame = await source.read()
    assert frame.color.shape == (480, 640, 3) and frame.depth.any()
    renderer = source.scene.renderer
    assert isinstance(renderer, RenderProcess) and renderer._process.is_alive()
    await source.stop()
    source.close()
    assert not renderer._process.is_alive()
