"""The pre-motion re-check on rendered frames: still blocks pass, moved or removed ones do not.

The frames are the simulator's (depth noise and all); the object map is the real parser's.
"""

from __future__ import annotations

import numpy as np
import pytest

from assistd.config import Config
from assistd.geometry.calibration import Calibration
from assistd.perception.parser import Parser
from assistd.perception.premotion_check import moved_since
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.world import Pose2D, World
from assistd.types import Frame, ObjectMap


@pytest.fixture(scope="module")
def scene() -> SimScene:
    return SimScene(get_scenario("demo"), seed=0)


@pytest.fixture(scope="module")
def before(scene: SimScene) -> Frame:
    return scene.render(0)


@pytest.fixture(scope="module")
def objects(before: Frame, cal: Calibration) -> ObjectMap:
    parsed = Parser.from_config(Config(), cal).parse(before)
    assert len(parsed) >= 5
    return parsed


def block_of(object_id: int, objects: ObjectMap, world: World, cal: Calibration) -> int:
    """The world block under a parsed object's top centroid."""
    x, y, _ = cal.camera_to_base(np.array(objects[object_id].centroid_cam))
    block = world.block_under(float(x), float(y))
    assert block is not None, f"no block under object {object_id}"
    return block.id


def test_a_still_scene_passes_for_every_object(
    scene: SimScene, before: Frame, objects: ObjectMap
) -> None:
    # Fresh sensor noise on every frame (and a few frames later): nothing moved.
    for n in (1, 2, 5):
        after = scene.renderer.render(scene.world, frame_number=n)
        assert moved_since(before, after, objects, objects.ids()) == ""


@pytest.mark.parametrize("shift_mm", [8.0, 20.0])
def test_a_block_moved_by_a_few_millimetres_is_named(
    shift_mm: float, scene: SimScene, before: Frame, objects: ObjectMap, cal: Calibration
) -> None:
    world = scene.world.copy()
    target = objects.ids()[len(objects) // 2]
    block = world.block(block_of(target, objects, world, cal))
    world.move_block(block.id, Pose2D(block.x + shift_mm / 1000.0, block.y, block.yaw))
    after = scene.renderer.render(world, frame_number=1)
    why = moved_since(before, after, objects, [target])
    assert why.startswith(f"object {target} has moved"), why
    # The others stayed where they were (unless the shifted block now covers part of one).
    others = [i for i in objects.ids() if i != target]
    untouched = [i for i in others if block_of(i, objects, world, cal) != block.id]
    assert all(moved_since(before, after, objects, [i]) == "" for i in untouched[:3])


def test_a_block_taken_away_is_named(
    scene: SimScene, before: Frame, objects: ObjectMap, cal: Calibration
) -> None:
    world = scene.world.copy()
    target = objects.ids()[0]
    block = world.block(block_of(target, objects, world, cal))
    world.move_block(block.id, Pose2D(block.x, block.y + 0.6, block.yaw))  # far off the view
    after = scene.renderer.render(world, frame_number=1)
    why = moved_since(before, after, objects, [target])
    assert f"object {target}" in why and ("moved" in why or "sight" in why), why


def test_depth_gone_over_an_object_is_out_of_sight(before: Frame, objects: ObjectMap) -> None:
    # A hand over the block, or the sensor losing it: no depth where I+ had it.
    target = objects.ids()[1]
    depth = before.depth.copy()
    depth[objects[target].mask] = 0
    after = Frame(
        before.color, depth, before.depth_scale, before.intrinsics, before.timestamp + 0.1, 1
    )
    assert "out of the camera's sight" in moved_since(before, after, objects, [target])


def test_an_unknown_id_or_another_resolution_is_refused(before: Frame, objects: ObjectMap) -> None:
    assert "not in the map" in moved_since(before, before, objects, [999])
    small = Frame(
        before.color[::2, ::2].copy(),
        before.depth[::2, ::2].copy(),
        before.depth_scale,
        before.intrinsics,
        before.timestamp,
        1,
    )
    assert "resolution changed" in moved_since(before, small, objects, objects.ids())
