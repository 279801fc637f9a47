"""Set-of-Mark labels are legible, unambiguous and hide no block's symbol; the payload."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from structlog.testing import capture_logs

from assistd.bench.parse_scenes import (
    Scene,
    block_labels,
    match_masks,
    scene_set,
    top_face_polygon,
)
from assistd.bench.segment import compare_pre_marks
from assistd.config import Config, PerceptionConfig
from assistd.errors import ConfigError
from assistd.geometry.calibration import Calibration
from assistd.logs import configure_logging
from assistd.perception.glyph_features import rectify_top
from assistd.perception.marks import draw_label, draw_marks, label_rect
from assistd.perception.parser import Parser, ParseResult
from assistd.planning.base import JPEG_MAGIC, POST_MARKED, PRE
from assistd.planning.payload import build_payload, payload_size
from assistd.types import ObjectMap

U8 = npt.NDArray[np.uint8]


@pytest.fixture(scope="module")
def scenes(cal: Calibration) -> list[Scene]:
    """Every fourth scene of the set: expressions, touching rows, rotations, clutter."""
    return [s for s in scene_set(cal, seed=3) if s.kind != "occluded"][::4]


@pytest.fixture(scope="module")
def parses(scenes: list[Scene], parser: Parser) -> list[ParseResult]:
    return [parser.parse_detailed(s.frame) for s in scenes]


def _rect_mask(shape: tuple[int, int], rect: tuple[int, int, int, int]) -> npt.NDArray[np.bool_]:
    out = np.zeros(shape, np.bool_)
    x0, y0, x1, y1 = rect
    out[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
    return out


def test_labels_cover_no_glyph_and_no_other_label(
    scenes: list[Scene], parses: list[ParseResult], cal: Calibration
) -> None:
    checked = 0
    for scene, result in zip(scenes, parses, strict=True):
        k = scene.frame.intrinsics
        shape = (k.height, k.width)
        glyphs = np.zeros(shape, np.uint8)
        for block in scene.world:  # the glyph and its margin: the middle 60 % of each top
            poly = top_face_polygon(cal, k, block, shrink=0.6)
            cv2.fillConvexPoly(glyphs, np.rint(poly).astype(np.int32), 1)
        object_map = result.object_map
        rects = {i: label_rect(str(i), object_map[i].anchor) for i in object_map.ids()}
        for object_id, rect in rects.items():
            x0, y0, x1, y1 = rect
            assert x0 >= 0 and y0 >= 0 and x1 <= k.width and y1 <= k.height, rect
            assert not glyphs[_rect_mask(shape, rect)].any(), (scene.name, object_id)
            for other, other_rect in rects.items():
                if other != object_id:
                    assert not (_rect_mask(shape, rect) & _rect_mask(shape, other_rect)).any()
            checked += 1
    assert checked >= 100


def test_each_label_is_nearest_its_own_object(
    scenes: list[Scene], parses: list[ParseResult], cal: Calibration
) -> None:
    """A reader pairs a mark with the block nearest to it: that must be the right block."""
    for scene, result in zip(scenes, parses, strict=True):
        object_map = result.object_map
        ids = object_map.ids()
        labels = block_labels(cal, scene.frame.intrinsics, scene.world)
        found = match_masks([object_map[i].mask for i in ids], labels)
        centres = {
            block.id: cal.base_to_pixel(np.array(block.top_centre()), scene.frame.intrinsics)[0]
            for block in scene.world
        }
        for index, (block_id, _) in found.items():
            anchor = np.array(object_map[ids[index]].anchor)
            nearest = min(centres, key=lambda b: float(np.linalg.norm(centres[b] - anchor)))
            assert nearest == block_id, (scene.name, ids[index])


def _read_label(marked: U8, rect: tuple[int, int, int, int], candidates: list[int]) -> int:
    """Which ID a label box shows: correlate it with every candidate drawn the same way."""
    x0, y0, x1, y1 = rect
    crop = cv2.cvtColor(marked[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32)
    best, best_score = -1, -2.0
    for candidate in candidates:
        canvas = np.zeros_like(marked)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        draw_label(canvas, str(candidate), (cx, cy))
        cr = label_rect(str(candidate), (cx, cy))
        if (cr[2] - cr[0], cr[3] - cr[1]) != (x1 - x0, y1 - y0):
            continue  # another number of digits: another box
        ref = cv2.cvtColor(canvas[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32)
        score = float(cv2.matchTemplate(crop, ref, cv2.TM_CCOEFF_NORMED).max())
        if score > best_score:
            best, best_score = candidate, score
    return best


def test_marks_read_back_and_leave_the_symbols_readable(
    scenes: list[Scene], parses: list[ParseResult], parser: Parser
) -> None:
    for scene, result in zip(scenes[:6], parses[:6], strict=True):
        object_map = result.object_map
        anchors = {i: object_map[i].anchor for i in object_map.ids()}
        marked = draw_marks(scene.frame.color, anchors)
        candidates = list(range(1, 16))
        for object_id, anchor in anchors.items():
            assert _read_label(marked, label_rect(str(object_id), anchor), candidates) == object_id
        # The same tops read off the marked image give the same symbols.
        for obj, reading in zip(result.objects, result.readings, strict=True):
            again = parser.reader.read(rectify_top(marked, obj.top_corners_px), obj.top_fill)
            assert again.symbol == reading.symbol


def test_labels_are_high_contrast() -> None:
    image = np.full((60, 80, 3), 128, np.uint8)
    draw_label(image, "12", (40.0, 30.0))
    x0, y0, x1, y1 = label_rect("12", (40.0, 30.0))
    gray = cv2.cvtColor(image[y0 + 1 : y1 - 1, x0 + 1 : x1 - 1], cv2.COLOR_BGR2GRAY)
    assert int(gray.max()) - int(gray.min()) >= 200  # white text on a near-black box


# --- the payload ------------------------------------------------------------------------


def _decode(data: bytes) -> U8:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def test_payload_carries_pre_post_and_the_id_list(
    scenes: list[Scene], parses: list[ParseResult]
) -> None:
    scene, result = scenes[0], parses[0]
    config = PerceptionConfig()
    configure_logging("info")  # another test may have left the level at warning
    with capture_logs() as logs:
        payload = build_payload(scene.frame, result.object_map, config, pre=scenes[1].frame)
    assert payload.labels() == [PRE, POST_MARKED]
    for _, data in payload.images:
        assert data.startswith(JPEG_MAGIC)
    assert [o.id for o in payload.objects] == result.object_map.ids()
    for obj in payload.objects:
        assert obj.anchor == result.object_map[obj.id].anchor
    post = _decode(payload.image(POST_MARKED) or b"")
    pre = _decode(payload.image(PRE) or b"")
    assert post.shape == scene.frame.color.shape
    # I⁻ goes unmarked: it is the frame itself, up to JPEG loss.
    assert float(np.abs(pre.astype(int) - scenes[1].frame.color.astype(int)).mean()) < 3.0
    # I⁺ is marked: its label boxes are where the anchors say.
    first = payload.objects[0]
    x0, y0, x1, y1 = label_rect(str(first.id), first.anchor)
    assert float(post[y0 + 2 : y1 - 2, x0 + 2 : x1 - 2].mean()) < 110  # the dark box
    size = payload_size(payload)
    assert size == sum(len(d) for _, d in payload.images) + sum(
        len(str(o.as_json())) for o in payload.objects
    )
    (entry,) = [e for e in logs if e["event"] == "payload"]
    assert entry["bytes"] == size
    # Images travel as base64 data URLs: a valid JPEG in, a valid JPEG out.
    assert base64.b64decode(base64.b64encode(payload.images[0][1])).startswith(JPEG_MAGIC)


def test_payload_resolution_and_quality_come_from_the_config(
    scenes: list[Scene], parses: list[ParseResult]
) -> None:
    scene, result = scenes[2], parses[2]
    full = build_payload(scene.frame, result.object_map, PerceptionConfig(jpeg_quality=90))
    small = build_payload(
        scene.frame, result.object_map, PerceptionConfig(jpeg_quality=60, payload_width=320)
    )
    assert _decode(small.images[-1][1]).shape[:2] == (240, 320)
    assert payload_size(small) < payload_size(full) / 2
    for a, b in zip(full.objects, small.objects, strict=True):
        assert b.anchor == pytest.approx((a.anchor[0] / 2, a.anchor[1] / 2))
    low = build_payload(scene.frame, result.object_map, PerceptionConfig(jpeg_quality=40))
    assert payload_size(low) < payload_size(full)


def test_payload_with_clip_frames_and_matched_pre_marks(
    scenes: list[Scene], parses: list[ParseResult], parser: Parser
) -> None:
    scene, result = scenes[0], parses[0]
    clip = [s.frame for s in scenes[1:4]]
    payload = build_payload(scene.frame, result.object_map, PerceptionConfig(), clip=clip)
    assert payload.labels() == ["clip_00", "clip_01", "clip_02", POST_MARKED]
    # The same frame as I⁻ with matched marks: every object is where it is, so all are marked.
    config = PerceptionConfig(pre_marks="matched")
    marked = build_payload(
        scene.frame, result.object_map, config, pre=scene.frame, pre_map=result.object_map
    )
    pre = _decode(marked.image(PRE) or b"")
    post = _decode(marked.image(POST_MARKED) or b"")
    assert float(np.abs(pre.astype(int) - post.astype(int)).mean()) < 1.0


def test_marking_the_pre_image_would_label_no_moved_block() -> None:
    """The README's measurement, on 8 events: matched marks never reach a moved block."""
    figures = compare_pre_marks(events=8)
    assert figures["moved_blocks"] >= 8
    assert figures["moved_blocks_marked"] == 0
    assert 0 < figures["pre_objects_marked"] < figures["pre_objects"]
    assert figures["pre_jpeg_bytes_marked"] > figures["pre_jpeg_bytes_unmarked"]


def test_perception_config_rejects_bad_payload_settings() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        PerceptionConfig(jpeg_quality=0)
    with pytest.raises(ValidationError):
        PerceptionConfig(payload_width=10)
    with pytest.raises(ValidationError):
        PerceptionConfig.model_validate({"pre_marks": "all"})
    assert PerceptionConfig().pre_marks == "none"


def test_missing_symbol_templates_is_a_config_error(cal: Calibration, tmp_path: object) -> None:
    from pathlib import Path

    assert isinstance(tmp_path, Path)
    config = Config(perception=PerceptionConfig(symbol_templates=tmp_path / "nowhere"))
    with pytest.raises(ConfigError, match="symbol_templates"):
        Parser.from_config(config, cal)


def test_an_empty_map_still_makes_a_payload(scenes: list[Scene]) -> None:
    payload = build_payload(scenes[0].frame, ObjectMap(), PerceptionConfig())
    assert payload.objects == () and payload.labels() == [POST_MARKED]
