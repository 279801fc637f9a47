"""Set-of-Mark labels: each object's ID drawn where it can be read and hides no symbol.

A label is white digits on a near-black box with a yellow border: legible on the light
block faces, the dark side faces, wood and the tray mat alike. Where to put it is decided
once, when the object map is built (:func:`place_labels`), and kept as the object's
*anchor*: the planner is told the anchor of each ID, and the marks are drawn there.

Placement. Every block's symbol sits in the middle of its top face; a label must not cover
that of *any* block. Candidate places are tried around the object in order of preference —
on its front face just below the top (the face the camera sees, which carries no symbol),
then left, right, above and the diagonals, just outside its top — and the first that covers
no glyph zone, no other label, stays inside the image and is nearer its own object than any
other wins; when none is, the least bad one is taken. Labels are placed in ID order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.perception.arrays import F64, U8

FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.45
THICKNESS = 1
PAD_PX = 2
BOX_COLOUR = (20, 20, 20)
TEXT_COLOUR = (255, 255, 255)
BORDER_COLOUR = (0, 215, 255)
_AMBIGUOUS = 10_000.0
"""Cost of a place nearer another object than the labelled one: worse than covering a
glyph zone with a whole label."""
GLYPH_ZONE = 0.7
"""The middle 70 % (by side) of every top face is kept free: the glyph and a margin."""
_DIRECTIONS: tuple[tuple[float, float], ...] = (
    (0.0, 1.0),  # below: the front face
    (-1.0, 0.0),
    (1.0, 0.0),
    (0.0, -1.0),
    (-1.0, 1.0),
    (1.0, 1.0),
    (-1.0, -1.0),
    (1.0, -1.0),
)


@dataclass(frozen=True, slots=True)
class MarkTarget:
    """What the placement needs of one object: its ID and its top face in the image."""

    id: int
    top_corners_px: F64
    """4×2 corners of the top face."""


def label_size(text: str) -> tuple[int, int]:
    """Width and height in pixels of a label box for ``text``."""
    (w, h), baseline = cv2.getTextSize(text, FONT, FONT_SCALE, THICKNESS)
    return w + 2 * PAD_PX + 2, h + baseline + 2 * PAD_PX


def label_rect(text: str, anchor: tuple[float, float]) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 (exclusive) of the label box centred on ``anchor``."""
    w, h = label_size(text)
    x0 = round(anchor[0] - w / 2)
    y0 = round(anchor[1] - h / 2)
    return x0, y0, x0 + w, y0 + h


def glyph_zone(corners: F64, fraction: float = GLYPH_ZONE) -> F64:
    """The top face shrunk about its centre to ``fraction`` of its size."""
    centre = corners.mean(axis=0)
    result: F64 = centre + (corners - centre) * fraction
    return result


def place_labels(
    targets: Sequence[MarkTarget], image_size: tuple[int, int]
) -> dict[int, tuple[float, float]]:
    """An anchor (label centre, pixels) per ID; ``image_size`` is (width, height)."""
    width, height = image_size
    covered = np.zeros((height, width), np.uint8)
    for target in targets:
        zone = np.rint(glyph_zone(target.top_corners_px)).astype(np.int32)
        cv2.fillConvexPoly(covered, zone, 1)
    # (h+1)×(w+1) running sums: the covered pixels under any rectangle in O(1).
    blocked = cast(npt.NDArray[np.int32], cv2.integral(covered))
    centres = np.array([t.top_corners_px.mean(axis=0) for t in targets]).reshape(-1, 2)
    anchors: dict[int, tuple[float, float]] = {}
    placed: list[tuple[int, int, int, int]] = []
    for index, target in sorted(enumerate(targets), key=lambda it: it[1].id):
        text = str(target.id)
        w, h = label_size(text)
        best: tuple[float, tuple[float, float]] | None = None
        for candidate in _candidates(target.top_corners_px, w, h):
            rect = label_rect(text, candidate)
            cost = _cost(blocked, rect, width, height) + sum(_overlap(rect, p) for p in placed)
            # A label nearer another object's top than its own would be read as that one's.
            distances = np.linalg.norm(centres - np.array(candidate), axis=1)
            if len(distances) > 1 and float(np.delete(distances, index).min()) <= distances[index]:
                cost += _AMBIGUOUS
            if best is None or cost < best[0]:
                best = (cost, candidate)
            if cost == 0:
                break
        assert best is not None
        anchors[target.id] = best[1]
        x0, y0, x1, y1 = label_rect(text, best[1])
        placed.append((x0 - 1, y0 - 1, x1 + 1, y1 + 1))  # a pixel apart from the next one
    return anchors


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return float(w * h) if w > 0 and h > 0 else 0.0


def _candidates(corners: F64, w: int, h: int) -> list[tuple[float, float]]:
    """Label centres just outside the top face in each direction (below first)."""
    centre = corners.mean(axis=0)
    out: list[tuple[float, float]] = []
    for dx, dy in _DIRECTIONS:
        direction = np.array([dx, dy]) / np.hypot(dx, dy)
        # How far the face extends along the direction, plus half the label's extent.
        reach = float(((corners - centre) @ direction).max())
        half = 0.5 * (abs(direction[0]) * w + abs(direction[1]) * h)
        for gap in (1.0, 4.0):
            p = centre + direction * (reach + half + gap)
            out.append((float(p[0]), float(p[1])))
    return out


def _cost(
    blocked: npt.NDArray[np.int32], rect: tuple[int, int, int, int], width: int, height: int
) -> float:
    """Covered pixels under the rectangle, plus a heavy price for each pixel off the image."""
    x0, y0, x1, y1 = rect
    outside = (x1 - x0) * (y1 - y0)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if cx1 <= cx0 or cy1 <= cy0:
        return float(10 * outside)
    inside = (cx1 - cx0) * (cy1 - cy0)
    covered = int(blocked[cy1, cx1] - blocked[cy0, cx1] - blocked[cy1, cx0] + blocked[cy0, cx0])
    return float(covered + 10 * (outside - inside))


def draw_marks(image: U8, anchors: dict[int, tuple[float, float]], scale: float = 1.0) -> U8:
    """A copy of ``image`` with every ID drawn at its anchor (anchors scaled by ``scale``)."""
    out: U8 = image.copy()
    for object_id, (u, v) in sorted(anchors.items()):
        draw_label(out, str(object_id), (u * scale, v * scale))
    return out


def draw_label(image: U8, text: str, anchor: tuple[float, float]) -> None:
    """Draw one label box centred on ``anchor``, in place."""
    x0, y0, x1, y1 = label_rect(text, anchor)
    cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), BOX_COLOUR, thickness=-1)
    cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), BORDER_COLOUR, thickness=1)
    _, baseline = cv2.getTextSize(text, FONT, FONT_SCALE, THICKNESS)
    org = (x0 + PAD_PX + 1, y1 - PAD_PX - baseline)
    cv2.putText(image, text, org, FONT, FONT_SCALE, TEXT_COLOUR, THICKNESS, cv2.LINE_AA)
