"""Object IDs: small, in reading order, and kept by objects that stayed put."""

from __future__ import annotations

import math

import numpy as np
import pytest

from assistd.bench.parse_scenes import block_labels, match_masks
from assistd.geometry.calibration import Calibration
from assistd.perception.object_map import match_previous, reading_order
from assistd.perception.parser import Parser
from assistd.sim.render import Renderer
from assistd.sim.world import Pose2D, World
from assistd.types import Intrinsics, ObjectMap


@pytest.fixture(scope="module")
def renderer(cal: Calibration) -> Renderer:
    return Renderer(cal, seed=11)


def _grid(cal: Calibration) -> World:
    """Two rows of blocks, 5 mm apart, on the work area and the tray (image-upright)."""
    world = World.from_calibration(cal)
    right = np.array(world.reading_dir)
    up = np.array([-right[1], right[0]])
    yaw = math.atan2(right[1], right[0])
    centre = np.array(cal.workspace.regions.work_area.centre) + up * 0.06
    for row, symbols in enumerate(("1234", "5678")):
        for col, symbol in enumerate(symbols):
            p = centre + right * (col - 1.5) * 0.036 - up * row * 0.05
            world.add_block(symbol, Pose2D(float(p[0]), float(p[1]), yaw))
    return world


def _block_ids(
    object_map: ObjectMap, cal: Calibration, world: World, k: Intrinsics
) -> dict[int, int]:
    """Object ID → world block id (by mask overlap)."""
    ids = object_map.ids()
    found = match_masks([object_map[i].mask for i in ids], block_labels(cal, k, world))
    return {ids[index]: block for index, (block, _) in found.items()}


def test_ids_run_in_reading_order(cal: Calibration, parser: Parser, renderer: Renderer) -> None:
    world = _grid(cal)
    frame = renderer.render(world)
    object_map = parser.parse(frame)
    assert object_map.ids() == list(range(1, 9))
    # The far row (top of the image) is read first, each row left to right: 1234 then 5678.
    assert "".join(object_map[i].symbol or "?" for i in object_map.ids()) == "12345678"


def test_reading_order_groups_rows() -> None:
    centres = [(50.0, 12.0), (10.0, 10.0), (30.0, 9.0), (10.0, 40.0), (35.0, 43.0)]
    assert reading_order(centres, row_px=8.0) == [1, 2, 0, 3, 4]


def test_objects_that_stayed_put_keep_their_ids(
    cal: Calibration, parser: Parser, renderer: Renderer
) -> None:
    before = _grid(cal)
    first = parser.parse(renderer.render(before, frame_number=1))
    first_blocks = _block_ids(first, cal, before, renderer.intrinsics)
    assert len(first_blocks) == 8

    # The person moves "1" (the first ID) to the near side and adds a new block; "5" goes.
    after = before.copy()
    moved = next(b for b in after if b.symbol == "1")
    gone = next(b for b in after if b.symbol == "5")
    del after.blocks[gone.id]
    p = np.array(cal.workspace.regions.work_area.centre) - np.array([0.03, 0.0])
    after.move_block(moved.id, Pose2D(float(p[0]), float(p[1]), moved.yaw))
    new = after.add_block("9", Pose2D(float(p[0]), float(p[1]) + 0.05, moved.yaw))
    second = parser.parse(renderer.render(after, frame_number=2), previous=first)
    second_blocks = _block_ids(second, cal, after, renderer.intrinsics)
    assert len(second_blocks) == 8

    old_id = {block: object_id for object_id, block in first_blocks.items()}
    new_id = {block: object_id for object_id, block in second_blocks.items()}
    stayed = [b.id for b in after if b.id not in (moved.id, new.id)]
    for block in stayed:
        assert new_id[block] == old_id[block], block
    # The IDs freed by the moved and the removed block are reused, smallest first, in
    # reading order: no ID grows past the number of objects.
    assert sorted(second.ids()) == list(range(1, 9))
    assert {new_id[moved.id], new_id[new.id]} == {old_id[moved.id], old_id[gone.id]}


def test_a_different_block_in_the_same_place_is_not_matched(
    cal: Calibration, parser: Parser, renderer: Renderer
) -> None:
    world = _grid(cal)
    first = parser.parse(renderer.render(world, frame_number=3))
    swapped = world.copy()
    block = next(b for b in swapped if b.symbol == "3")
    block.symbol = "8"
    second = parser.parse(renderer.render(swapped, frame_number=4), previous=first)
    ids = second.ids()
    matched = match_previous(
        [second[i].centroid_cam for i in ids], [second[i].symbol for i in ids], first, 0.008
    )
    swapped_id = next(i for i in ids if second[i].symbol == "8" and first[i].symbol != "8")
    assert ids.index(swapped_id) not in matched  # same place, other symbol: another block
    assert len(matched) == 7 and all(matched[ids.index(i)] == i for i in ids if i != swapped_id)


def test_without_a_previous_map_ids_are_consecutive(
    cal: Calibration, parser: Parser, renderer: Renderer
) -> None:
    from assistd.sim.scenarios import suite

    for scenario in suite("sim40", cal)[:5]:
        object_map = parser.parse(renderer.render(scenario.final_world()))
        assert object_map.ids() == list(range(1, len(object_map) + 1))
