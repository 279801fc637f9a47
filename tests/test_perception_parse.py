"""The depth backend on the seeded simulator scene set: instances, grasps and symbols.

One module fixture renders the set (70 frames at 640×480) and parses every frame once; the
tests score those parses against the simulator's ground truth.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable

import numpy as np
import pytest

from assistd.bench.parse_scenes import (
    Scene,
    SceneScore,
    block_labels,
    match_masks,
    scene_set,
    score_map,
    summarise,
)
from assistd.config import Config
from assistd.geometry.calibration import Calibration
from assistd.perception.object_measure import measure_height
from assistd.perception.parser import Parser, ParseResult
from assistd.perception.segmenter import Instance, Segmenter
from assistd.perception.table_plane import SceneGeometry
from assistd.sim.primitives import Box
from assistd.sim.render import Renderer
from assistd.sim.scenarios import suite
from assistd.sim.world import Block, World
from assistd.types import Frame, Mask, ObjectMap

Cut = Callable[[Instance, SceneGeometry], tuple[Mask, Mask]]


@pytest.fixture(scope="module")
def scenes(cal: Calibration) -> list[Scene]:
    return scene_set(cal, seed=0)


@pytest.fixture(scope="module")
def parses(scenes: list[Scene], parser: Parser) -> dict[str, ParseResult]:
    return {scene.name: parser.parse_detailed(scene.frame) for scene in scenes}


@pytest.fixture(scope="module")
def scores(
    scenes: list[Scene], parses: dict[str, ParseResult], cal: Calibration
) -> list[SceneScore]:
    return [score_map(s, parses[s.name].object_map, cal) for s in scenes if s.kind != "occluded"]


def _gap_m(a: Block, b: Block) -> float:
    """Distance between two blocks' footprints along the line joining their centres."""
    return math.hypot(a.x - b.x, a.y - b.y) - a.size


def test_the_scene_set_holds_the_hard_cases(scenes: list[Scene]) -> None:
    scored = [s for s in scenes if s.kind != "occluded"]
    assert len(scored) >= 50
    by_kind: dict[str, list[Scene]] = defaultdict(list)
    for scene in scenes:
        by_kind[scene.kind].append(scene)
    assert set(by_kind) == {"expression", "touching", "rotated", "clutter", "dropout", "occluded"}
    # Touching: neighbours in a row with (almost) no gap, and 2–3 mm apart.
    gaps = [
        _gap_m(a, b)
        for s in by_kind["touching"]
        for a in s.world
        for b in s.world
        if a.id < b.id and abs(_gap_m(a, b)) < 0.004
    ]
    assert min(gaps) < 0.0007 and any(0.002 <= g <= 0.0032 for g in gaps)
    # Rotated: yaws far from upright.
    assert any(
        abs(math.remainder(b.yaw - math.atan2(*s.world.reading_dir[::-1]), math.pi / 2)) > 0.5
        for s in by_kind["rotated"]
        for b in s.world
    )
    assert all(len(s.world) >= 12 for s in by_kind["clutter"])
    for scene in by_kind["dropout"]:
        assert float(np.mean(scene.frame.depth == 0)) >= 0.3


def test_depth_backend_finds_every_block_once(scores: list[SceneScore]) -> None:
    total = summarise(scores)
    assert total.recall >= 0.98, total
    assert total.precision >= 0.98, total
    assert total.mean_iou >= 0.75, total
    for kind in ("expression", "touching", "rotated", "clutter", "dropout"):
        part = summarise(s for s in scores if s.kind == kind)
        # Dropout frames (30–50 % of the depth gone in blobs) lean on colour: with blocks
        # printed in TrueType faces, 3 of their ~60 blocks go wrong (a side sliver kept, two
        # touching blocks merged where their depth is lost): precision 0.949.
        floor = 0.94 if kind == "dropout" else 0.95
        assert part.recall >= floor and part.precision >= floor, (kind, part)


def test_grasp_point_is_within_3_mm_of_the_top_centre(scores: list[SceneScore]) -> None:
    errors_mm = np.array([e * 1000 for s in scores for e in s.grasp_errors_m])
    assert errors_mm.size >= 500
    assert float(errors_mm.max()) <= 3.0, sorted(errors_mm)[-5:]
    assert float(errors_mm.mean()) <= 1.0


def _image_angle(cal: Calibration, frame: Frame, block: Block, axis: np.ndarray) -> float:
    top = np.array(block.top_centre())
    tip = top + 0.01 * np.array([axis[0], axis[1], 0.0])
    (u0, v0), (u1, v1) = cal.base_to_pixel(np.stack([top, tip]), frame.intrinsics)[0]
    return math.atan2(v1 - v0, u1 - u0)


def test_grasp_yaw_opening_and_size_follow_the_block(
    scenes: list[Scene], parses: dict[str, ParseResult], scores: list[SceneScore], cal: Calibration
) -> None:
    clearance = Config().perception.grasp_clearance_mm / 1000.0
    by_name = {s.name: s for s in scenes}
    sides: list[float] = []
    for score in scores:
        scene = by_name[score.name]
        object_map = parses[score.name].object_map
        for object_id, block_id in score.matches.items():
            obj = object_map[object_id]
            block = scene.world.block(block_id)
            # The footprint's sides are good to a few millimetres (its outline is a pixel
            # band), the height to one; the opening follows the short side.
            assert obj.size_m[0] == pytest.approx(block.size, abs=0.004)
            assert obj.size_m[1] == pytest.approx(block.size, abs=0.004)
            assert obj.size_m[2] == pytest.approx(block.height, abs=0.0015)
            assert obj.grasp.opening_m == pytest.approx(obj.size_m[1] + clearance)
            sides.extend(obj.size_m[:2])
            # The gripper closes along one of the block's axes, as the image shows it.
            right, up = block.axes()
            angles = [_image_angle(cal, scene.frame, block, a) for a in (right, up)]
            errors = [abs(math.remainder(obj.grasp.yaw - a, math.pi)) for a in angles]
            assert min(errors) < math.radians(6), (score.name, object_id, errors)
    assert len(sides) >= 1000
    assert float(np.mean(sides)) == pytest.approx(0.030, abs=0.001)


def test_symbols_are_read_on_legible_blocks(
    scenes: list[Scene], parses: dict[str, ParseResult], cal: Calibration
) -> None:
    legible = correct = wrong = 0
    for scene in scenes:
        object_map = parses[scene.name].object_map
        ids = object_map.ids()
        labels = block_labels(cal, scene.frame.intrinsics, scene.world)
        for index, (block_id, _) in match_masks([object_map[i].mask for i in ids], labels).items():
            if block_id in scene.occluded or block_id in scene.partly_hidden:
                continue
            obj = object_map[ids[index]]
            truth = scene.world.block(block_id).symbol
            legible += 1
            correct += obj.symbol == truth
            wrong += obj.symbol is not None and obj.symbol != truth
            if obj.symbol is not None:
                assert obj.symbol_confidence >= Config().perception.symbol_min_confidence
    assert legible >= 500
    assert correct / legible >= 0.98
    assert wrong <= 0.005 * legible  # abstaining is allowed; guessing wrong almost never


def _object_at(result: ParseResult, scene: Scene, cal: Calibration, block: Block) -> int | None:
    (u, v), _ = cal.base_to_pixel(np.array(block.top_centre()), scene.frame.intrinsics)
    for object_id in result.object_map.ids():
        if result.object_map[object_id].mask[round(v), round(u)]:
            return object_id
    return None


def test_the_reader_abstains_on_hidden_glyphs(
    scenes: list[Scene], parses: dict[str, ParseResult], cal: Calibration
) -> None:
    hidden = [s for s in scenes if s.kind == "occluded"]
    assert hidden and all(s.occluded for s in hidden)
    seen = read = 0
    for scene in hidden:
        result = parses[scene.name]
        for block in scene.world:
            object_id = _object_at(result, scene, cal, block)
            if object_id is None:
                continue  # a card hides the top centre: nothing there to read at all
            symbol = result.object_map[object_id].symbol
            if block.id in scene.occluded:  # a quarter or more of the glyph hidden
                seen += 1
                assert symbol is None, (scene.name, block.id, symbol)
            elif block.id in scene.partly_hidden:
                assert symbol in (None, block.symbol), (scene.name, block.id, symbol)
            else:
                read += symbol == block.symbol
                assert symbol in (None, block.symbol)
        # The three cards (evaluation.scene_set) stand 12 mm above the blocks: each is an
        # object at its own height, alone or with the block it covers.
        top = max(block.top_z for block in scene.world)
        objects = result.object_map
        assert sum(objects[i].size_m[2] > top + 0.008 for i in objects.ids()) == 3
    assert seen >= 8 and read >= 15


def test_every_instance_is_well_formed(scenes: list[Scene], parses: dict[str, ParseResult]) -> None:
    for scene in scenes[::7]:
        object_map = parses[scene.name].object_map
        k = scene.frame.intrinsics
        assert object_map.ids() == sorted(object_map.objects)
        for object_id in object_map.ids():
            obj = object_map[object_id]
            assert obj.id == object_id >= 1
            assert obj.mask.shape == (k.height, k.width) and obj.mask.dtype == np.bool_
            ys, xs = np.nonzero(obj.mask)
            assert obj.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
            assert 0.0 < obj.score <= 1.0
            assert 0 <= obj.anchor[0] < k.width and 0 <= obj.anchor[1] < k.height
            assert obj.centroid_cam == obj.grasp.point_cam and obj.centroid_cam[2] > 0.2
            assert -math.pi / 2 < obj.grasp.yaw <= math.pi / 2


def test_an_empty_table_parses_to_an_empty_map(parser: Parser, cal: Calibration) -> None:

    frame = Renderer(cal, seed=4).render(World.from_calibration(cal))
    assert len(parser.parse(frame)) == 0


def test_a_block_without_any_depth_is_still_found(
    scenes: list[Scene], parser: Parser, cal: Calibration
) -> None:
    """Colour stands in for depth: blank one block's depth completely."""
    scene = next(s for s in scenes if s.kind == "rotated")
    block = next(iter(scene.world))
    labels = block_labels(cal, scene.frame.intrinsics, scene.world)
    depth = scene.frame.depth.copy()
    grown = np.zeros(depth.shape, np.uint8)
    grown[labels == block.id + 1] = 1
    import cv2

    depth[cv2.dilate(grown, np.ones((9, 9), np.uint8)) > 0] = 0
    from dataclasses import replace

    frame = replace(scene.frame, depth=depth)
    object_map = parser.parse(frame)
    found = match_masks([object_map[i].mask for i in object_map.ids()], labels)
    assert block.id in {b for b, _ in found.values()}
    obj = object_map[object_map.ids()[next(i for i, (b, _) in found.items() if b == block.id)]]
    grasp = cal.camera_to_base(np.array(obj.grasp.point_cam))
    assert float(np.linalg.norm(grasp - np.array(block.top_centre()))) < 0.004
    assert obj.score < 0.75  # colour alone: less confident than a measured block


def test_the_scores_can_fail(
    scenes: list[Scene], parses: dict[str, ParseResult], cal: Calibration
) -> None:
    """Merging two detections into one must cost recall: the scoring is not a tautology."""
    scene = next(s for s in scenes if s.kind == "touching")
    object_map = parses[scene.name].object_map
    ids = object_map.ids()
    merged = [object_map[ids[0]].mask | object_map[ids[1]].mask] + [
        object_map[i].mask for i in ids[2:]
    ]
    labels = block_labels(cal, scene.frame.intrinsics, scene.world)
    separate = match_masks([object_map[i].mask for i in ids], labels)
    assert len(match_masks(merged, labels)) < len(separate)


class CutsASideFace:
    """The depth segmenter with part of one block's mask cut off as an instance of its own:
    what cuts across side faces did to "=" blocks in the closed loop.

    ``cut(block, geometry)`` returns the piece's pixels and what the block keeps."""

    def __init__(self, inner: Segmenter, cut: Cut, block: int) -> None:
        self.inner, self.cut, self.block, self.name = inner, cut, block, inner.name

    def segment(self, frame: Frame, geometry: SceneGeometry | None = None) -> list[Instance]:
        instances = self.inner.segment(frame, geometry)
        assert geometry is not None
        block = instances.pop(self.block)
        piece, rest = self.cut(block, geometry)
        return [Instance.of(rest, block.score), Instance.of(piece, block.score), *instances]


def bottom_rows(rows: int, gap: int = 0) -> Cut:
    """The block's last ``rows`` rows (its front face), ``gap`` rows of it dropped above them."""

    def cut(block: Instance, _: SceneGeometry) -> tuple[Mask, Mask]:
        y1 = block.box[3]
        piece, rest = block.mask.copy(), block.mask.copy()
        piece[: y1 - rows] = False
        rest[y1 - rows - gap :] = False
        return piece, rest

    return cut


def low_half(side: str) -> Cut:
    """The block's pixels 4 mm or more below its top on one side of its box: its side faces'
    corner, a wedge as wide as a small object (the closed loop's 18 x 15 mm piece)."""

    def cut(block: Instance, geometry: SceneGeometry) -> tuple[Mask, Mask]:
        top = measure_height(geometry, block)
        assert top is not None
        piece = block.mask & geometry.valid & (geometry.height_m < top - 0.004)
        middle = (block.box[0] + block.box[2]) // 2
        if side == "right":
            piece[:, :middle] = False
        else:
            piece[:, middle:] = False
        return piece, block.mask & ~piece

    return cut


def _cut_parser(parser: Parser, cut: Cut, block: int = 0) -> Parser:
    cutting = CutsASideFace(parser.segmenter, cut, block)
    return Parser(parser.config, cutting, parser.prior, parser.reader, parser.workspace)


def _same_objects(cut: ObjectMap, whole: ObjectMap) -> None:
    assert len(cut) == len(whole)
    for i in whole.ids():  # the same objects, measured the same
        match = min(cut.ids(), key=lambda j: np.hypot(*np.subtract(cut[j].anchor, whole[i].anchor)))
        assert np.allclose(cut[match].grasp.point_cam, whole[i].grasp.point_cam, atol=0.001)
        assert np.allclose(cut[match].size_m, whole[i].size_m, atol=0.002)


def test_a_side_face_cut_off_its_block_joins_it_again(scenes: list[Scene], parser: Parser) -> None:
    scene = next(s for s in scenes if s.kind == "rotated")
    _same_objects(_cut_parser(parser, bottom_rows(6)).parse(scene.frame), parser.parse(scene.frame))


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("kind", ["rotated", "expression"])
def test_a_wedge_of_side_faces_as_wide_as_an_object_joins_its_block(
    scenes: list[Scene], parser: Parser, kind: str, side: str
) -> None:
    """Wider than the smallest object (12 mm), so only where it lies tells it is the block's:
    inside the block's silhouette, between its top and its footprint on the table."""
    scene = next(s for s in scenes if s.kind == kind)
    whole = parser.parse(scene.frame)
    widths = []
    for block in range(3):
        cutting = _cut_parser(parser, low_half(side), block)
        geo = cutting.measure(scene.frame)
        instances = cutting.segmenter.segment(scene.frame, geo)
        rest, piece = cutting._measure(scene.frame, geo, instances[:2])
        assert rest is not None and piece is not None
        assert piece.size_m[2] < rest.size_m[2] - 0.004  # lower than its block
        widths.append(1000.0 * piece.size_m[1])
        _same_objects(cutting.parse(scene.frame), whole)
    assert max(widths) > 12.0  # the old rule (narrower than the smallest object) missed these


def _with_a_pen(scene: Scene, cal: Calibration, length_m: float) -> Frame:
    """``scene`` rendered again with a pen (8 x 10 mm, ``length_m`` long) lying against its
    first block, on the side that faces the camera, half a millimetre off."""
    block = scene.world.block(sorted(scene.world.blocks)[0])
    centre = np.array([block.x, block.y])
    camera = cal.T_base_camera[:2, 3]
    right, up = block.axes()
    out = max((right, -right, up, -up), key=lambda a: float(np.dot(a, camera - centre)))
    at = centre + out * (block.size / 2 + 0.004 + 0.0005)
    pen = Box(
        centre=(float(at[0]), float(at[1]), block.z + 0.005),
        size=(0.008, length_m, 0.010),
        color=(120, 50, 30),
        yaw=math.atan2(out[1], out[0]),
    )
    return Renderer(cal, seed=0).render(scene.world, [pen], frame_number=1)


def test_a_pen_lying_against_a_block_stays_an_object(
    scenes: list[Scene], parser: Parser, cal: Calibration
) -> None:
    """Lower than the block, touching it and narrower than any block, as the old rule (narrow
    and lower) wanted a side face; but it stands beside the block's footprint, not under its
    top, so it stays an object (an obstacle for grounding): one, whatever number of pieces the
    segmenter made of it (perception/non_blocks.py)."""
    scene = next(s for s in scenes if s.kind == "rotated")
    frame = _with_a_pen(scene, cal, 0.03)
    geo = parser.measure(frame)
    measured = parser._measure(frame, geo, parser.segmenter.segment(frame, geo))
    pen_pieces = sum(m is not None and m.size_m[2] < 0.02 for m in measured)
    assert pen_pieces >= 1
    parsed = parser.parse(frame)
    assert sum(parsed[i].size_m[2] < 0.02 for i in parsed.ids()) == 1
    assert len(parsed) == len(scene.world) + 1


def test_a_narrow_piece_that_touches_nothing_is_still_an_object(
    scenes: list[Scene], parser: Parser
) -> None:
    """Only a sliver touching a taller object joins it: set 3 rows apart, it stays (a pen on
    its own is an object, and an obstacle for grounding)."""
    scene = next(s for s in scenes if s.kind == "rotated")
    whole = parser.parse(scene.frame)
    apart = _cut_parser(parser, bottom_rows(6, gap=3)).parse(scene.frame)
    assert len(apart) == len(whole) + 1
    assert min(1000.0 * apart[i].size_m[1] for i in apart.ids()) < 12.0


def test_a_top_counts_its_print_in_the_share_that_is_seen(cal: Calibration, parser: Parser) -> None:
    """sim40-02's "6" is printed large and dark: leaving its ink out of the visible top made
    the face look 67 % seen (under the reader's 75 % floor), and the block was not read. The
    print is at the top's height, so it is part of the face; a hidden part is not."""
    world = suite("sim40", cal)[1].final_world()
    for k in range(4):  # the ink split the top differently in each frame's noise
        frame = Renderer(cal, seed=k).render(world, frame_number=k)
        result = parser.parse_detailed(frame)
        by_best = {r.best: (o, r) for o, r in zip(result.objects, result.readings, strict=True)}
        six, reading = by_best["6"]
        assert six.top_fill >= 0.85 and reading.symbol == "6", (k, six.top_fill)
        read = sorted(r.symbol or "?" for r in result.readings)
        assert read == sorted(b.symbol for b in world.blocks.values()), k
