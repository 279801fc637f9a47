"""The event payload E = (I⁻, I⁺) encoded for the planner: JPEG images and the ID list.

* ``post_marked``: I⁺ with every object's ID drawn at its anchor (:mod:`marks`).
* ``pre``: I⁻, unmarked by default (``perception.pre_marks = "none"``), or with the marks of
  the I⁺ objects that are found where they were (``"matched"``): the README's "Local
  parsing" section measures both and explains the default.
* ``clip_NN``: the always-on baseline's sampled frames, unmarked, oldest first.
* the ID list: every object's ID and anchor, in the marked image's pixels.

Images are resized to ``perception.payload_width`` (aspect kept; default: as captured) and
encoded at ``perception.jpeg_quality``. Marks are drawn at full resolution and the image
resized afterwards, so labels shrink with it: below ~480 px wide two-digit labels get hard
to read. The payload's size in bytes is logged with every build.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.config import PerceptionConfig
from assistd.logs import get_logger
from assistd.perception.marks import draw_marks
from assistd.perception.object_map import match_previous
from assistd.planning.base import CLIP_PREFIX, POST_MARKED, PRE, PayloadObject, PlannerPayload
from assistd.types import Frame, ObjectMap

U8 = npt.NDArray[np.uint8]

_log = get_logger("assistd.perception.payload")


def payload_size(payload: PlannerPayload) -> int:
    """Bytes of image data plus the JSON of the ID list, as it goes to the planner."""
    ids = sum(len(str(o.as_json())) for o in payload.objects)
    return sum(len(data) for _, data in payload.images) + ids


def encode_jpeg(image: U8, config: PerceptionConfig) -> tuple[bytes, float]:
    """JPEG bytes of ``image`` at the payload's width and quality, and the scale applied."""
    scale = 1.0
    width = image.shape[1]
    if config.payload_width is not None and config.payload_width != width:
        scale = config.payload_width / width
        height = max(1, round(image.shape[0] * scale))
        interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        image = cast(
            U8, cv2.resize(image, (config.payload_width, height), interpolation=interpolation)
        )
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise ValueError("JPEG encoding failed")
    return buffer.tobytes(), scale


def matched_marks(
    pre_map: ObjectMap, post_map: ObjectMap, match_m: float
) -> dict[int, tuple[float, float]]:
    """Post-map IDs drawn at the anchors of the I⁻ objects found where they are in I⁺."""
    pre_ids = pre_map.ids()
    matched = match_previous(
        [pre_map[i].centroid_cam for i in pre_ids],
        [pre_map[i].symbol for i in pre_ids],
        post_map,
        match_m,
    )
    return {post_id: pre_map[pre_ids[index]].anchor for index, post_id in matched.items()}


def build_payload(
    post: Frame,
    object_map: ObjectMap,
    config: PerceptionConfig,
    *,
    pre: Frame | None = None,
    pre_map: ObjectMap | None = None,
    clip: Sequence[Frame] = (),
    crop: tuple[int, int, int, int] | None = None,
) -> PlannerPayload:
    """Encode the payload; ``pre_map`` (a parse of ``pre``) is used for matched I⁻ marks.

    ``crop`` (x0, y0, x1, y1 in pixels: the workspace, by default) cuts every image to it
    before encoding, so the person and the room beyond the table stay on the robot; the
    anchors sent are in the cropped image's pixels."""
    x0, y0, x1, y1 = crop or (0, 0, post.color.shape[1], post.color.shape[0])

    def cut(image: U8) -> U8:
        return np.ascontiguousarray(image[y0:y1, x0:x1])

    anchors = {i: object_map[i].anchor for i in object_map.ids()}
    post_jpeg, scale = encode_jpeg(cut(draw_marks(post.color, anchors)), config)
    images: list[tuple[str, bytes]] = []
    if pre is not None:
        pre_image = pre.color
        if config.pre_marks == "matched" and pre_map is not None:
            pre_image = draw_marks(
                pre.color, matched_marks(pre_map, object_map, config.id_match_mm / 1000.0)
            )
        images.append((PRE, encode_jpeg(cut(pre_image), config)[0]))
    for index, frame in enumerate(clip):
        images.append((f"{CLIP_PREFIX}{index:02d}", encode_jpeg(cut(frame.color), config)[0]))
    images.append((POST_MARKED, post_jpeg))
    objects = tuple(
        PayloadObject(i, ((anchors[i][0] - x0) * scale, (anchors[i][1] - y0) * scale))
        for i in sorted(anchors)
    )
    payload = PlannerPayload(tuple(images), objects)
    _log.info(
        "payload",
        bytes=payload_size(payload),
        images={label: len(data) for label, data in images},
        objects=len(objects),
        width=round(post.color.shape[1] * scale),
        quality=config.jpeg_quality,
    )
    return payload
